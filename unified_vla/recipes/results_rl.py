"""``uvla demo --results-rl``: the RL stage's learning result, from its start to the curves, in one command.

Two starts:

- ``--sft-from RESULTS_OUT`` (``make results-rl``): the SFT checkpoints ``make results`` left in RESULTS_OUT, those
  of the first training seed of ``RESULTS_BUDGET.seeds`` (``sft-mobilenav-seed0``, ``sft-tabletoppickplace-seed0``:
  ``recipes.results.run_dirs``), the policies users bring to RL.
  The headline rows train on the **sparse success reward**; the progress term (``progress_row_reward``) gets a
  row of its own, in the envs that report a goal distance (MobileNav; the tabletop reports none). Each env's runs
  go in ``OUT/<env name>/``; nothing is written in RESULTS_OUT.
- ``--sft-from TRANSFER_OUT`` (``make results-rl-transfer``): a ``uvla transfer`` --out folder (it holds
  ``transfer.json``); the start is the SFT it trained on its held-out robot from its fewest demos after the budget's
  ``transfer_init`` pretraining, training seed 0 (``check_transfer_from``): a new robot after few-shot SFT, the
  regime RL is brought to. Same rows as above, in ``OUT/<held-out env name>/``.
- without it, on MobileNav: demonstrations and the supervised chain of ``make results`` (start-frame stage, then
  SFT teleop), the SFT stopped early (``RL_RESULTS_BUDGET.sft_steps``) so that its policy is in the 20-70% band
  where RL has room to show a gain; RL on the budget's own reward (``rl_overrides``). Its runs go in ``OUT/``.

Then, per env:

1. the SFT start on ``eval_episodes`` episodes (seeds ``EVAL_SEED_BASE + i``, each episode's flow noise seeded by
   its own seed: every row below is scored on the very same episodes);
2. ``uvla stage rl --init SFT`` for each of ``seeds``, the seeds side by side (one per core), each evaluated at its end;
3. the equal-wall-clock control: the same SFT checkpoint trained further with SFT (its mixture, batch and lr,
   constant after a warm-up) for as many training seconds as the mean RL run spent (``max_seconds``; RL's
   rollouts + updates, neither side's evaluations counted). RL's row counts only as far as it beats this one. The
   RL seeds and the controls alike run at most one per core (``train_chains``, one thread each), so each second
   of either is one core's;
4. stable-baselines3 PPO on privileged state on the same env, reward and episodes (``uvla baseline sb3``);
5. ``summary.json``, a table per env, and ``rl_curve.png``: per env success vs RL iteration and vs training time
   (two panels), the RL seeds, the SFT start, the control (its start and end) and SB3 (its final point) together.

Re-running continues where it stopped (complete runs are kept, interrupted ones resume).
"""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import asdict, dataclass
from pathlib import Path

from unified_vla.errors import ConfigError
from unified_vla.recipes.budgets import (
    RESULTS_BUDGET,
    RESULTS_DEMOS,
    RL_ENV,
    RL_RESULTS_BUDGET,
    RL_TRANSFER_BUDGET,
    RLResultsBudget,
)
from unified_vla.recipes.chain import (
    TrainJob,
    chosen_envs,
    collect_demos,
    results_mixtures,
    short_env_name,
    train_chains,
)
from unified_vla.recipes.results import env_run_name, run_dirs, stage_command
from unified_vla.recipes.transfer import FINGERPRINT_FILE, RESULTS_FILE, cell_dir, data_dir, sft_mixture_path

ENV = RL_ENV  # the env of the early-SFT start
CONTROL_MAX_STEPS = 1_000_000  # the control's step bound: its max_seconds ends it long before
CONTROL_SAVE_EVERY = 500  # where an interrupted control resumes from
SCORE_KEYS = ("episodes", "successes", "success_rate", "ci95")


@dataclass(frozen=True)
class RLStart:
    """One env's start: the SFT checkpoint its RL runs and its control continue, the mixture that SFT trained on
    (the control's), and the folder of its runs and evaluations."""

    env: str
    checkpoint: Path
    mixture: Path
    folder: Path


# The budget fields that build the early SFT start; a run from --sft-from records the budget without them.
EARLY_SFT_FIELDS = ("episodes", "start_steps", "sft_steps", "batch_size", "start_lr", "sft_lr", "warmup_steps",
                    "sft_min_lr_ratio")


def rl_envs(budget: RLResultsBudget, envs=None) -> tuple[str, ...]:
    """The envs an RL run from ``--sft-from`` trains (``--env``, repeatable; none: every one of the budget's
    ``sft_from_envs``), in that order; an env it has no start for is refused by name."""
    return chosen_envs(envs, budget.sft_from_envs, "make results-rl --sft-from")


def run_results_rl(budget: RLResultsBudget, preset: str, out: Path, num_envs: int = 2,
                   sft_from: Path | None = None, envs=None) -> dict:
    """The recipe (module docstring); ``sft_from``: a ``make results`` --out folder whose SFT checkpoints RL starts
    from (None: its own early SFT on MobileNav, the summary's keys at its top level as before); ``envs``: with
    ``sft_from``, the envs to train (``rl_envs``; default all of ``budget.sft_from_envs``)."""
    from unified_vla.envs.registration import suite_spec

    out = Path(out)
    if envs and sft_from is None:
        raise ConfigError("--env", " ".join(envs), "only with --sft-from (the early-SFT start is MobileNav's)")
    if sft_from is None:
        start = _early_sft(budget, preset, out, num_envs)
        envs = rl_from_starts(budget, preset, [start], {ENV: dict(budget.rl_overrides)}, {}, num_envs)
        summary = {"budget": asdict(budget), "preset": preset, **envs[ENV]}
    else:
        found = find_starts(budget, Path(sft_from), out, envs, preset)
        starts = [RLStart(env, checkpoint, mixture, out / env_run_name(env)) for env, (checkpoint, mixture) in found.items()]
        headline = {s.env: {**budget.rl_overrides, **budget.env_overrides.get(s.env, {}), "progress_reward": 0.0}
                    for s in starts}  # the sparse success reward alone
        progress = {env: {**overrides, "progress_reward": budget.progress_row_reward} for env, overrides in headline.items()
                    if budget.progress_row_reward and suite_spec(env).goal_distance}
        envs = rl_from_starts(budget, preset, starts, headline, progress, num_envs)
        used = {k: v for k, v in asdict(budget).items() if k not in EARLY_SFT_FIELDS}  # the start was kept, not built
        summary = {"budget": used, "preset": preset, "sft_from": str(sft_from), "envs": envs}
    summary["curve_panels"] = plot_rl_curves(list(envs.values()), out / "rl_curve.png")
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    return summary


def _early_sft(budget: RLResultsBudget, preset: str, out: Path, num_envs: int) -> RLStart:
    """MobileNav demonstrations, the start-frame stage and the SFT stopped at ``sft_steps``: the default start."""
    from unified_vla.training.checkpoint import list_checkpoints

    demos = RESULTS_DEMOS[ENV]
    data = out / "data" / "mobilenav"
    collect_demos(ENV, data, budget.episodes, num_envs, noise=demos["noise"], seed=demos["seed"])
    start_mixture, mixture = results_mixtures(out, "mobilenav", data)
    stage = stage_command()
    shared = ["--preset", preset, "--set", f"batch_size={budget.batch_size}", "--set", f"warmup_steps={budget.warmup_steps}"]
    start_dir, sft_dir = out / "start", out / "sft"
    train_chains({"sft": [
        TrainJob("start MobileNav", start_dir, budget.start_steps,
                 [*stage, "cpt", "--mixture", str(start_mixture), "--out", str(start_dir), *shared,
                  "--set", f"steps={budget.start_steps}", "--set", f"lr={budget.start_lr}",
                  "--set", f"save_every={budget.start_steps}"]),
        TrainJob("sft MobileNav", sft_dir, budget.sft_steps,
                 [*stage, "sft", "--branch", "teleop", "--mixture", str(mixture), "--init", str(start_dir),
                  "--out", str(sft_dir), *shared, "--set", f"steps={budget.sft_steps}", "--set", f"lr={budget.sft_lr}",
                  "--set", f"min_lr_ratio={budget.sft_min_lr_ratio}", "--set", f"save_every={budget.sft_steps}"]),
    ]})
    return RLStart(ENV, list_checkpoints(sft_dir)[-1], mixture, out)


def check_sft_from(sft_from: Path, out: Path, envs, preset: str) -> dict[str, tuple[Path, Path]]:
    """Each env's finished SFT checkpoint and its mixture in a ``make results`` --out folder, checked before anything
    runs: a missing or unfinished SFT would otherwise surface minutes in as a failed RL run, and writing into that
    folder (or --fresh clearing it) would damage the results it holds. The SFT is that of the first training seed of
    ``RESULTS_BUDGET.seeds`` (``sft-<env name>-seed0``): one start per env, the seed every make results trains first."""
    sft_from, out = Path(sft_from), Path(out)
    hint = "run `make results` (uvla demo --results --out DIR) first and pass its DIR"
    if not sft_from.is_dir():
        raise ConfigError("--sft-from", str(sft_from), f"no such folder; {hint}")
    _refuse_overlap(sft_from, out)
    found, seed = {}, RESULTS_BUDGET.seeds[0]
    for env in envs:
        name = env_run_name(env)
        run, mixture = run_dirs(sft_from, env, seed)[1], sft_from / f"{name}.yaml"
        if not run.is_dir():
            older = sft_from / f"sft-{name}"  # the one-seed make results named its runs so (its seed: 0)
            was = (f" ({older} is a one-seed make results' seed 0: rename it and start-{name} to {run.name} and "
                   f"start-{name}-seed0)") if older.is_dir() and seed == 0 else ""
            raise ConfigError("--sft-from", str(run), f"no such folder: make results writes the SFT of {env}, seed "
                              f"{seed} there{was}; {hint}")
        found[env] = (_finished_sft(run, env, preset, hint, "make results"), _mixture(mixture, run, hint))
    return found


def rl_budget(sft_from: Path | None) -> RLResultsBudget:
    """The budget of an RL recipe run: ``RL_TRANSFER_BUDGET`` from a ``uvla transfer`` folder, else
    ``RL_RESULTS_BUDGET`` (make results' SFT, or the early SFT of its own)."""
    return RL_TRANSFER_BUDGET if sft_from is not None and is_transfer_folder(Path(sft_from)) else RL_RESULTS_BUDGET


def is_transfer_folder(folder: Path) -> bool:
    return (Path(folder) / FINGERPRINT_FILE).is_file()


def find_starts(budget: RLResultsBudget, sft_from: Path, out: Path, envs, preset: str) -> dict[str, tuple[Path, Path]]:
    """``--sft-from``'s starts, env -> (SFT checkpoint, its mixture): those of a ``uvla transfer`` folder (it holds
    ``FINGERPRINT_FILE``: ``check_transfer_from``), else of a ``make results`` folder (``check_sft_from``)."""
    if is_transfer_folder(sft_from):
        return check_transfer_from(budget, Path(sft_from), Path(out), envs, preset)
    return check_sft_from(Path(sft_from), Path(out), rl_envs(budget, envs), preset)


def check_transfer_from(budget: RLResultsBudget, transfer: Path, out: Path, envs, preset: str) -> dict[str, tuple[Path, Path]]:
    """The few-shot start of a ``uvla transfer`` --out folder, checked before anything runs: the SFT of its held-out
    robot on its fewest demos after ``budget.transfer_init``'s pretraining, training seed 0 (``cell_dir``), and the
    mixture of those demos (what the SFT control trains on further). ``envs``: none, or the transfer's env alone."""
    hint = "run `make transfer` (uvla transfer --out DIR) to its end first and pass its DIR"
    _refuse_overlap(transfer, out)
    results_path = transfer / RESULTS_FILE
    if not results_path.is_file():
        raise ConfigError("--sft-from", str(results_path), f"no such file: uvla transfer writes it once every cell is "
                          f"trained and scored; {hint} (it resumes)")
    results = json.loads(results_path.read_text())
    env, inits, counts = results["env"], results["budget"]["inits"], results["budget"]["demo_counts"]
    if envs and list(envs) != [env]:
        raise ConfigError("--env", " ".join(envs), f"the transfer in {transfer} trained {env} alone (leave --env out)")
    if budget.transfer_init not in inits:
        raise ConfigError("--sft-from", str(transfer), f"its transfer trained the inits {', '.join(inits)}; RL starts "
                          f"from the '{budget.transfer_init}' init's cell")
    n = min(counts)
    run = cell_dir(transfer, budget.transfer_init, n, 0)
    if not run.is_dir():
        raise ConfigError("--sft-from", str(run), f"no such folder: the transfer's {budget.transfer_init} SFT on {n} "
                          f"demos, seed 0; {hint}")
    return {env: (_finished_sft(run, env, preset, hint, "uvla transfer"),
                  _mixture(sft_mixture_path(data_dir(transfer), n), run, hint))}


def _refuse_overlap(sft_from: Path, out: Path) -> None:
    """Writing into the start's folder (or --fresh clearing it) would damage the results it holds."""
    source, target = Path(sft_from).resolve(), Path(out).resolve()
    if source == target or target in source.parents:
        raise ConfigError("--sft-from", str(sft_from), f"is --out ({out}) or inside it: results-rl writes its own "
                          "summary there and --fresh would clear it; pass another --out")


def _finished_sft(run: Path, env: str, preset: str, hint: str, recipe: str) -> Path:
    """The final checkpoint of a finished SFT run of ``preset`` (else a ConfigError naming the run)."""
    from unified_vla.training.checkpoint import checkpoint_step, list_checkpoints

    checkpoints = list_checkpoints(run)
    if not checkpoints:
        raise ConfigError("--sft-from", str(run), f"holds no complete SFT checkpoint of {env}; {hint}")
    lineage = json.loads((checkpoints[-1] / "lineage.json").read_text())
    step, steps = checkpoint_step(checkpoints[-1]), lineage["config"]["steps"]
    if lineage["stage"] != "sft":
        raise ConfigError("--sft-from", str(run), f"holds a '{lineage['stage']}' run, not the SFT of {env}")
    if lineage["preset"] != preset:
        raise ConfigError("--sft-from", str(run), f"was trained with preset '{lineage['preset']}', but this run "
                          f"uses '{preset}' (pass --preset {lineage['preset']})")
    if step != steps:
        raise ConfigError("--sft-from", str(run), f"its SFT stopped at step {step} of {steps}: re-run "
                          f"`{recipe}` to finish it (it resumes)")
    return checkpoints[-1]


def _mixture(mixture: Path, run: Path, hint: str) -> Path:
    if not mixture.is_file():
        raise ConfigError("--sft-from", str(mixture), f"no such file: the mixture {run.name} trained on, which "
                          f"the SFT control trains on further; {hint}")
    return mixture


def rl_from_starts(budget: RLResultsBudget, preset: str, starts: list[RLStart], headline: dict, progress: dict,
                   num_envs: int) -> dict[str, dict]:
    """Per start: its evaluation, RL x seeds on ``headline[env]`` (then on ``progress[env]`` where given), the
    equal-wall-clock SFT control and SB3; each env's summary, keyed by env id.

    One env's RL seeds run side by side (at most one per core: ``train_chains``), the envs one after another (so
    one env's seeds share the machine only with each other, as the RL rows' seconds assume); the envs' controls
    then run side by side, one core each."""
    summaries: dict[str, dict] = {}
    for start in starts:  # 1. the starts, on the evaluation episodes
        scored = _evaluate(start.checkpoint, start.env, budget.eval_episodes, num_envs, start.folder / "eval" / "sft.json")
        summaries[start.env] = {"env": start.env, "preset": preset, "sft": {"checkpoint": str(start.checkpoint), **scored}}
    for start in starts:  # 2. RL, headline reward
        summaries[start.env]["rl"] = _rl_rows(budget, preset, start, headline[start.env], "rl", num_envs)
    for start in (s for s in starts if s.env in progress):  # ... and the progress term's row
        reward = progress[start.env]["progress_reward"]
        rows = _rl_rows(budget, preset, start, progress[start.env], f"rl-progress{reward:g}", num_envs)
        summaries[start.env]["rl_progress"] = {"progress_reward": reward, "rows": rows}
    # 3. the control: as many training seconds as the mean headline RL run
    seconds = {s.env: max(0.1, round(_mean([r["train_s"] for r in summaries[s.env]["rl"]]), 1)) for s in starts}
    jobs = {s.env: _control_job(budget, preset, s, seconds[s.env]) for s in starts}
    train_chains({env: [job] for env, job in jobs.items() if job is not None})
    for start in starts:
        summary = summaries[start.env]
        summary["control"] = _control_row(budget, start, seconds[start.env], summary["sft"], num_envs)
        mean, gains = _gains(summary["rl"], summary)
        summary.update({"rl_mean_success": mean, **gains})
        if "rl_progress" in summary:
            mean, gains = _gains(summary["rl_progress"]["rows"], summary)
            summary["rl_progress"].update({"mean_success": mean, **gains})
        # 4. SB3 on privileged state, on the headline rows' reward (sb3_timesteps 0: no SB3 row)
        reward = float(headline[start.env].get("progress_reward", 0.0))
        summary["sb3"] = _sb3(budget, start, reward) if budget.sb3_timesteps else None
    return summaries


def _rl_rows(budget: RLResultsBudget, preset: str, start: RLStart, overrides: dict, prefix: str,
             num_envs: int) -> list[dict]:
    """``uvla stage rl`` from ``start`` for each of the budget's seeds (side by side) in ``FOLDER/<prefix>-seed<s>``,
    each final checkpoint on the evaluation episodes, its periodic evaluations as its curve."""
    from unified_vla.rl.config import shipped_rl_config
    from unified_vla.training.checkpoint import list_checkpoints, load_checkpoint

    rl_config = shipped_rl_config(preset, {**overrides, "env": start.env})  # all seeds but seed
    sets = [arg for key, value in overrides.items() for arg in ("--set", f"{key}={value}")]
    runs = {s: start.folder / f"{prefix}-seed{s}" for s in budget.seeds}
    for s, run in runs.items():
        check_kept_run(run, {**rl_config.model_dump(), "seed": s})
    short = short_env_name(start.env)
    train_chains({f"{short} {prefix} seed {s}": [TrainJob(
        f"{short} {prefix} seed {s}", run, rl_config.iterations,
        [*stage_command(), "rl", "--preset", preset, "--init", str(start.checkpoint), "--env", start.env,
         "--out", str(run), *sets, "--set", f"seed={s}"])] for s, run in runs.items()})
    rows = []
    for s, run in runs.items():
        final = list_checkpoints(run)[-1]
        scored = _evaluate(final, start.env, budget.eval_episodes, num_envs, start.folder / "eval" / f"{prefix}-seed{s}.json")
        history = load_checkpoint(final)[0].trainer_state["history"]
        evaluations = json.loads((run / "evaluations.json").read_text())
        rows.append({"seed": s, **scored, "wall_s": history[-1]["wall_s"], "train_s": _train_seconds(history),
                     "curve": [{**e, "train_s": _train_seconds(history, e["iteration"])} for e in evaluations]})
    return rows


def _train_seconds(history: list[dict], iteration: float = float("inf")) -> float:
    """An RL run's training seconds up to ``iteration``: its rollouts and updates, its evaluations not counted (as a
    supervised run's max_seconds does not count any)."""
    return sum(h["rollout_s"] + h["update_s"] for h in history if h["iteration"] <= iteration)


def _control_job(budget: RLResultsBudget, preset: str, start: RLStart, seconds: float) -> TrainJob | None:
    """The SFT run that trains ``start``'s checkpoint further for ``seconds`` (its SFT's mixture, batch, lr and
    warm-up; the lr constant after it, the length set by time); None where a kept one has trained them."""
    import yaml

    from unified_vla.training.checkpoint import list_checkpoints, load_checkpoint
    from unified_vla.training.run import CONFIG_FILE, TIME_LIMIT_KEY

    run = start.folder / "control"
    if list_checkpoints(run):
        saved = yaml.safe_load((run / CONFIG_FILE).read_text()).get("max_seconds")
        if saved is not None and saved > seconds:
            raise ConfigError("--out", str(run), f"holds an SFT control trained toward {saved:g} s where the RL runs "
                              f"took {seconds:g} s; move it aside (a kept run is never replaced)")
        if saved == seconds and load_checkpoint(list_checkpoints(run)[-1])[0].trainer_state.get(TIME_LIMIT_KEY):
            return None
    sft = json.loads((start.checkpoint / "lineage.json").read_text())["config"]
    sets = {"batch_size": sft["batch_size"], "grad_accum": sft["grad_accum"], "warmup_steps": sft["warmup_steps"],
            "lr": _control_lr(budget, sft), "min_lr_ratio": 1.0, "weight_decay": sft["weight_decay"],
            "grad_clip": sft["grad_clip"], "steps": CONTROL_MAX_STEPS, "save_every": CONTROL_SAVE_EVERY,
            "max_seconds": seconds}
    return TrainJob(f"control {short_env_name(start.env)}", run, CONTROL_MAX_STEPS, [
        *stage_command(), "sft", *(["--branch", sft["branch"]] if sft.get("branch") else []),
        "--mixture", str(start.mixture), "--init", str(start.checkpoint), "--out", str(run), "--preset", preset,
        *(arg for key, value in sets.items() for arg in ("--set", f"{key}={value}"))])


def _control_lr(budget: RLResultsBudget, sft: dict) -> float:
    """The control's constant lr: the budget's, else the lr its SFT ended at (its cosine's floor, ``lr x
    min_lr_ratio``: make results' 1e-3 SFT ended at 1e-4; the early SFT, constant, at its 1e-3) — more SFT as a
    user would continue it, not a restart at the peak that first undoes part of what the cosine settled."""
    if budget.control_lr is not None:
        return budget.control_lr
    return sft["lr"] * sft.get("min_lr_ratio", 1.0)


def _control_row(budget: RLResultsBudget, start: RLStart, seconds: float, sft_row: dict, num_envs: int) -> dict:
    """The control's final checkpoint on the evaluation episodes; its curve: the SFT start and its end."""
    from unified_vla.training.checkpoint import checkpoint_step, list_checkpoints, load_checkpoint
    from unified_vla.training.run import TRAIN_SECONDS_KEY

    final = list_checkpoints(start.folder / "control")[-1]
    trained = float(load_checkpoint(final)[0].trainer_state.get(TRAIN_SECONDS_KEY, float("nan")))
    scored = _evaluate(final, start.env, budget.eval_episodes, num_envs, start.folder / "eval" / "control.json")
    steps = checkpoint_step(final)
    sft = json.loads((start.checkpoint / "lineage.json").read_text())["config"]
    return {"checkpoint": str(final), "init": str(start.checkpoint), "lr": _control_lr(budget, sft), "seconds": seconds,
            "train_s": trained, "steps": steps, **scored,
            "curve": [{"step": 0, "train_s": 0.0, **{k: sft_row[k] for k in SCORE_KEYS}},
                      {"step": steps, "train_s": trained, **scored}]}


def _sb3(budget: RLResultsBudget, start: RLStart, progress_reward: float) -> dict:
    """SB3 PPO on privileged state, on ``start``'s env, the RL rows' reward and the evaluation episodes (kept)."""
    sb3_dir = start.folder / ("sb3" if not progress_reward else f"sb3-progress{progress_reward:g}")
    if not (sb3_dir / "results.json").exists():
        code = subprocess.call([sys.executable, "-m", "unified_vla.cli.main", "baseline", "sb3", "--env", start.env,
                                "--timesteps", str(budget.sb3_timesteps), "--episodes", str(budget.eval_episodes),
                                "--progress-reward", str(progress_reward), "--out", str(sb3_dir)])
        if code != 0:
            raise ConfigError("--results-rl", "sb3", f"the baseline run on {start.env} failed (exit {code})")
    sb3 = json.loads((sb3_dir / "results.json").read_text())
    curve = _read_json(sb3_dir / "curve.json")
    return {**{k: sb3[k] for k in (*SCORE_KEYS, "timesteps", "wall_clock_s")},
            "curve": curve.get("points") if isinstance(curve, dict) else None}


def _gains(rows: list[dict], summary: dict) -> tuple[float, dict]:
    """The seeds' mean success and its gain in points over the SFT start and over the equal-time SFT control."""
    mean = _mean([r["success_rate"] for r in rows])
    return mean, {"gain_points": 100 * (mean - summary["sft"]["success_rate"]),
                  "gain_over_control_points": 100 * (mean - summary["control"]["success_rate"])}


def _mean(values: list[float]) -> float:
    return sum(values) / len(values)


def _evaluate(checkpoint: Path, env: str, episodes: int, num_envs: int, path: Path) -> dict:
    """Success of one checkpoint on the first ``episodes`` evaluation seeds (kept if already measured)."""
    if path.exists():
        saved = json.loads(path.read_text())
        if saved.get("checkpoint") == str(checkpoint) and saved["episodes"] == episodes:
            return {k: saved[k] for k in SCORE_KEYS}
    import torch

    from unified_vla.envs.registration import suite_spec
    from unified_vla.evaluation.runner import evaluate, save_results
    from unified_vla.policy import dataset_for_embodiment, load_policy

    torch.set_num_threads(1)
    policy, _, stats = load_policy(checkpoint)
    dataset = dataset_for_embodiment(stats, suite_spec(env).embodiment, None)
    summary = evaluate(policy, env, episodes, dataset=dataset, num_envs=num_envs)
    save_results({**summary, "checkpoint": str(checkpoint)}, path)
    return {k: summary[k] for k in SCORE_KEYS}


def check_kept_run(run: Path, settings: dict) -> None:
    """A run folder left by an earlier budget is refused, not reused under this one (nor overwritten).

    ``settings``: the full RL config the budget asks for; ``iterations`` may differ (a kept run is extended)."""
    config_path = run / "config.yaml"
    if not config_path.exists():
        return
    import yaml

    from unified_vla.rl.config import validate_rl_config

    saved = validate_rl_config(yaml.safe_load(config_path.read_text()), str(config_path)).model_dump()  # + new defaults
    changed = {k: (saved.get(k), v) for k, v in settings.items() if saved.get(k) != v and k != "iterations"}
    if changed:
        diff = ", ".join(f"{k}: {old!r} there, {new!r} now" for k, (old, new) in changed.items())
        raise ConfigError("--out", str(run), f"holds an RL run with other settings ({diff}); move it aside or pass "
                          "another --out (a kept run is never replaced)")


def _read_json(path: Path):
    return json.loads(path.read_text()) if path.exists() else None


def plot_rl_curves(envs: list[dict], path: Path) -> int:
    """Per env a row of two panels: success vs RL iteration and vs training time, the RL seeds as lines, the SFT
    start, the equal-time SFT control (start to end) and SB3 (final) beside them. Returns the panels drawn.

    The time axis is training seconds (RL: rollouts + updates; the control: its max_seconds clock), so RL and the
    control meet on the compute they were given, not on how often each was evaluated."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(envs), 2, figsize=(11, 4 * len(envs)), sharey=True, squeeze=False)
    for (by_iteration, by_time), summary in zip(axes, envs, strict=True):
        groups = [("RL", summary["rl"], "-")]
        if summary.get("rl_progress"):
            groups.append((f"RL + progress {summary['rl_progress']['progress_reward']:g}",
                           summary["rl_progress"]["rows"], "--"))
        for name, rows, style in groups:
            for r in rows:
                success = [p["success_rate"] for p in r["curve"]]
                by_iteration.plot([p["iteration"] for p in r["curve"]], success, style, marker="o", label=f"{name} seed {r['seed']}")
                by_time.plot([p["train_s"] / 60 for p in r["curve"]], success, style, marker="o", label=f"{name} seed {r['seed']}")
        control, sb3 = summary["control"], summary["sb3"]
        for ax in (by_iteration, by_time):
            ax.axhline(summary["sft"]["success_rate"], color="grey", linestyle="--", label="SFT start")
            if sb3 is not None:
                ax.axhline(sb3["success_rate"], color="black", linestyle=":", label="SB3 PPO (state), final")
            ax.set_ylim(0, 1.05)  # SB3 on privileged state sits near 1.0
            ax.grid(alpha=0.3)
        by_iteration.axhline(control["success_rate"], color="tab:red", linestyle="-.", label="more SFT, equal time")
        by_time.plot([p["train_s"] / 60 for p in control["curve"]], [p["success_rate"] for p in control["curve"]],
                     color="tab:red", linestyle="-.", marker="s", label=f"more SFT, equal time ({control['steps']} steps)")
        if sb3 is not None and sb3.get("curve"):
            by_time.plot([p["wall_clock_s"] / 60 for p in sb3["curve"]], [p["success_rate"] for p in sb3["curve"]],
                         color="black", alpha=0.5, label="SB3 PPO (state, its wall-clock)")
        if sb3 is not None:
            by_time.plot([sb3["wall_clock_s"] / 60], [sb3["success_rate"]], color="black", marker="*", markersize=10,
                         linestyle="none", label=f"SB3 PPO (state), {sb3['timesteps']:,} steps")
        by_iteration.set_xlabel("RL iteration")
        by_time.set_xlabel("training time (min; RL: rollouts + updates, evaluations not counted)")
        by_iteration.set_ylabel(f"success ({short_env_name(summary['env'])}, closed loop)")
        by_time.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    panels = len(fig.axes)
    plt.close(fig)
    return panels
