"""``uvla demo``: the whole tiny recipe end to end — collect -> T2A -> CPT -> SFT -> eval — in one command.

Everything lands under ``--out`` (default ``runs/demo``): the datasets (``OUT/runs/data``, the mixtures' relative paths under OUT), one run
folder per stage, the evaluation JSONs, ``summary.json`` and ``losses.png``. Re-running the
same command continues where it stopped: complete stages are kept, interrupted ones resume
from their newest checkpoint. ``--fresh`` starts over: it clears a folder only while it holds nothing but
what ``uvla demo`` writes there and its ``.uvla-demo`` mark (``unified_vla.run_folder_marker``), else refuses.

Budgets: ``--quick`` (CI, a few minutes: proves every step runs) and the default demo (measured
7 min 41 s on 2 cores). ``--results`` is the longer run behind the README's results table, and a
different recipe: the tiny model cannot learn the evaluated tasks through the staged recipe on
a CPU budget (README, Results), so per evaluated env it trains on that env's DART-noised demos in
two runs — a start-frame stage (``uvla stage cpt`` on each episode's first frame only, where the
instruction picks the target) then SFT teleop on whole episodes from it — the two envs' chains side
by side on one core each, then evaluates each 100 + 100 episodes.
"""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import asdict, dataclass
from pathlib import Path

import typer
from rich.table import Table

from unified_vla.cli._common import console, user_errors
from unified_vla.errors import ConfigError
from unified_vla.presets import DEFAULT_PRESET
from unified_vla.run_folder_marker import Layout, clear_for_fresh, write_marker

STAGE_MIXTURES = {"t2a": "data_mixtures/t2a.yaml", "cpt": "data_mixtures/cpt.yaml", "sft": "data_mixtures/sft-multitask.yaml"}
EVAL_ENVS = ("uvla/TabletopPickPlace-v0", "uvla/MobileNav-v0")  # the families the results table reports


@dataclass(frozen=True)
class Budget:
    name: str
    eval_env_episodes: int  # demonstrations for the envs that are evaluated
    other_episodes: int  # demonstrations for every other env of the mixtures
    hands_episodes: int
    vl_samples: int
    steps: dict
    batch_size: int
    eval_episodes: int
    save_every: int


BUDGETS = {
    "quick": Budget("quick", eval_env_episodes=4, other_episodes=2, hands_episodes=2, vl_samples=32,
                    steps={"t2a": 6, "cpt": 6, "sft": 6}, batch_size=4, eval_episodes=2, save_every=3),
    "demo": Budget("demo", eval_env_episodes=60, other_episodes=10, hands_episodes=8, vl_samples=256,
                   steps={"t2a": 200, "cpt": 200, "sft": 300}, batch_size=16, eval_episodes=20, save_every=100),
}


@dataclass(frozen=True)
class ResultsBudget:
    name: str
    episodes: int  # demonstrations per evaluated env
    start_steps: dict  # env id -> steps of its start-frame stage
    steps: dict  # env id -> steps of its SFT on whole episodes
    batch_size: int
    start_lr: float
    lr: float
    warmup_steps: int
    eval_episodes: int  # per split
    save_every: int


# Each evaluated env's demonstrations: DART noise and the first episode seed (those of the README rows).
RESULTS_DEMOS = {"uvla/TabletopPickPlace-v0": {"noise": 0.1, "seed": 0},
                 "uvla/MobileNav-v0": {"noise": 0.3, "seed": 100_000}}
# Start-frame steps: where each env's first decision had been learnt when measured (README, Results). SFT steps:
# the tabletop's 3000-step schedule beat its 2000-step one at every checkpoint measured (71% at its step 2000 vs
# 60%); the tabletop chain (4500 steps, ~2 h 40 min at one thread) is the longer of the two side by side.
RESULTS_BUDGET = ResultsBudget("results", episodes=1000,
                               start_steps={"uvla/TabletopPickPlace-v0": 1500, "uvla/MobileNav-v0": 800},
                               steps={"uvla/TabletopPickPlace-v0": 3000, "uvla/MobileNav-v0": 3000},
                               batch_size=32, start_lr=3e-3, lr=1e-3, warmup_steps=50, eval_episodes=100, save_every=500)


def _demo_layout() -> Layout:
    """Every top-level entry ``uvla demo`` writes in --out, over its budgets, so that ``--fresh`` clears only those.

    The staged recipe (default and --quick): the datasets under ``runs/data`` (the mixtures' relative paths), a run
    folder per stage, summary.json, losses.png. --results: ``data/<env>``, its two mixtures, the start-frame and SFT
    runs per evaluated env and their logs. --results-rl (``results_rl``): ``data/mobilenav``, its mixtures, start/
    and sft/ and their logs, eval/, the RL seeds' runs and logs, the SB3 baseline's folder, rl_curve.png. A new
    top-level output must be added here, or ``--fresh`` refuses the folders holding it (it never deletes them)."""
    # "mobilenav": the literal name results_rl gives its data and mixtures
    names = "|".join(sorted({short_env_name(env_id).lower() for env_id in RESULTS_DEMOS} | {"mobilenav"}))
    return Layout("demo", "uvla demo",
                  files=(r"summary\.json", r"losses\.png",  # the staged recipe
                         rf"({names})(_start)?\.yaml", rf"(start|sft)-({names})\.log",  # --results
                         r"(start|sft)\.log", r"rl-seed\d+\.log", r"rl_curve\.png"),  # --results-rl
                  folders=("runs", "t2a", "cpt", "sft",  # the staged recipe
                           "data", f"(start|sft)-({names})",  # --results
                           "start", "eval", r"rl-seed\d+", r"sb3(-progress[0-9.e+-]+)?"))  # --results-rl


@user_errors
def demo(
    out: Path = typer.Option(Path("runs/demo"), "--out", help="Folder for data, runs, evaluations and the summary."),
    preset: str = typer.Option(DEFAULT_PRESET, "--preset", help="Model preset (uvla presets)."),
    quick: bool = typer.Option(False, "--quick", help="CI budget: a few minutes, proves every step runs."),
    results: bool = typer.Option(False, "--results", help="The longer run behind the README's results table."),
    results_rl: bool = typer.Option(False, "--results-rl", help="The RL stage's learning result: early SFT -> RL x 3 seeds -> SB3 beside it."),
    fresh: bool = typer.Option(False, "--fresh", help="Delete what an earlier uvla demo wrote in --out and start over (refused, deleting nothing, if --out holds anything else)."),
    num_envs: int = typer.Option(2, "--num-envs", help="Parallel envs for collection and evaluation."),
) -> None:
    """Run the whole tiny recipe: collect demos -> T2A -> CPT -> SFT -> eval, then print one table."""
    if quick + results + results_rl > 1:
        raise ConfigError("--quick/--results/--results-rl", "several", "choose one budget")
    layout = _demo_layout()
    if fresh:  # only a folder this command wrote, with nothing else in it; else one line and nothing deleted
        clear_for_fresh(out, layout)
    write_marker(out, layout)
    if results_rl:
        from unified_vla.cli.results_rl import RL_RESULTS_BUDGET, rl_table, run_results_rl

        summary = run_results_rl(RL_RESULTS_BUDGET, preset, out, num_envs)
        console.print(rl_table(summary))
        console.print(f"summary: {out / 'summary.json'}, curves: {out / 'rl_curve.png'}")
        return
    if results:
        summary = run_results(RESULTS_BUDGET, preset, out, num_envs)
        console.print(summary_table(summary))
        console.print(f"summary: {out / 'summary.json'}")
        return
    summary = run_recipe(BUDGETS["quick" if quick else "demo"], preset, out, num_envs)
    console.print(summary_table(summary))
    console.print(f"summary: {out / 'summary.json'}, loss curves: {out / 'losses.png'}")


def run_recipe(budget: Budget, preset: str, out: Path, num_envs: int = 2) -> dict:
    prepare_data(budget, out, num_envs)  # the mixtures name runs/data/<dataset>, so data lands in OUT/runs/data
    stages: list[dict] = []
    parent: str | None = None
    for stage in ("t2a", "cpt", "sft"):
        result = run_stage(stage, budget, preset, out, parent)
        stages.append({"stage": stage, "final_loss": result.final_loss, "steps": result.step,
                       "checkpoint": str(result.checkpoint)})
        parent = str(out / stage)
    evaluations = evaluate_checkpoint(out / "sft", EVAL_ENVS, budget.eval_episodes, num_envs)
    summary = {"budget": asdict(budget), "preset": preset, "stages": stages, "evaluations": evaluations}
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    plot_losses(out, out / "losses.png")
    return summary


@dataclass(frozen=True)
class TrainJob:
    """One ``uvla stage`` run of the results recipe, as its own process."""

    label: str  # "start MobileNav", "sft MobileNav"
    run_dir: Path
    steps: int
    command: list[str]  # without --resume


def run_results(budget: ResultsBudget, preset: str, out: Path, num_envs: int = 2) -> dict:
    """Per evaluated env: collect its demos, a start-frame stage then SFT teleop on them (the envs side by side), evaluate."""
    from unified_vla.training.checkpoint import list_checkpoints

    chains: dict[str, list[TrainJob]] = {}
    for env_id, demos in RESULTS_DEMOS.items():
        name = short_env_name(env_id).lower()
        data = out / "data" / name
        if not _collected(data, budget.episodes):
            from unified_vla.cli.collect import collect

            console.print(f"collecting {budget.episodes} expert episodes of {env_id} (noise {demos['noise']})")
            collect(env_id, episodes=budget.episodes, out=data, noise=demos["noise"], seed=demos["seed"],
                    num_envs=num_envs, overwrite=data.exists(), show_progress=True)
        start_mixture, mixture = _results_mixtures(out, name, data)
        start_dir, sft_dir = out / f"start-{name}", out / f"sft-{name}"
        stage_command = [sys.executable, "-m", "unified_vla.cli.main", "stage"]
        shared = ["--preset", preset, "--set", f"batch_size={budget.batch_size}", "--set", f"warmup_steps={budget.warmup_steps}",
                  "--set", f"save_every={budget.save_every}"]
        chains[env_id] = [
            TrainJob(f"start {short_env_name(env_id)}", start_dir, budget.start_steps[env_id],
                     [*stage_command, "cpt", "--mixture", str(start_mixture), "--out", str(start_dir), *shared,
                      "--set", f"steps={budget.start_steps[env_id]}", "--set", f"lr={budget.start_lr}"]),
            TrainJob(f"sft {short_env_name(env_id)}", sft_dir, budget.steps[env_id],
                     [*stage_command, "sft", "--branch", "teleop", "--mixture", str(mixture), "--init", str(start_dir),
                      "--out", str(sft_dir), *shared, "--set", f"steps={budget.steps[env_id]}", "--set", f"lr={budget.lr}"]),
        ]
    _train_chains(chains)
    stages, evaluations = [], []
    for env_id, jobs in chains.items():
        for job in jobs:
            checkpoint = list_checkpoints(job.run_dir)[-1]
            stages.append({"stage": job.label, "final_loss": _final_loss(checkpoint), "steps": job.steps,
                           "checkpoint": str(checkpoint)})
        evaluations += evaluate_checkpoint(checkpoint, [env_id], budget.eval_episodes, num_envs)
    summary = {"budget": asdict(budget), "preset": preset, "stages": stages, "evaluations": evaluations,
               "demos": RESULTS_DEMOS}
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    return summary


def _results_mixtures(out: Path, name: str, data: Path) -> tuple[Path, Path]:
    """The start-frame mixture (each episode's frame 0, for the cpt stage) and the whole-episode one (for sft)."""
    import yaml

    entry = {"path": str(data.resolve()), "weight": 1.0, "loss": "action"}
    mixtures = []
    for stem, extra, description in (
            (f"{name}_start", {"name": f"{name}_start", "episode_frames": [0, 1], "stages": ["cpt"]},
             "each episode's first frame: where the instruction picks the target"),
            (name, {"stages": ["sft"]}, "whole episodes")):
        path = out / f"{stem}.yaml"  # a mixture's name is its file's stem
        path.write_text(yaml.safe_dump({"name": stem, "description": f"{name} demos for the results run, {description}",
                                        "datasets": [{**entry, **extra}]}, sort_keys=False))
        mixtures.append(path)
    return mixtures[0], mixtures[1]


def _train_chains(chains: dict[str, list[TrainJob]]) -> None:
    """Run each env's jobs in order, the envs' chains side by side; a complete run is kept, an interrupted one resumes."""
    import time

    from unified_vla.training.checkpoint import list_checkpoints

    queues = {env_id: list(jobs) for env_id, jobs in chains.items()}
    running: dict[str, tuple[TrainJob, Path, subprocess.Popen]] = {}
    try:
        while queues or running:
            for env_id in [e for e in queues if e not in running]:
                while queues[env_id]:
                    job = queues[env_id].pop(0)
                    done = list_checkpoints(job.run_dir)
                    if _finished(done, job.steps):
                        console.print(f"{job.label}: complete in {job.run_dir}, kept")
                        continue
                    log = job.run_dir.with_suffix(".log")
                    console.print(f"{job.label}: {job.steps} steps in {job.run_dir}, log {log}")
                    with log.open("a") as stream:  # the child keeps its own copy of the descriptor
                        process = subprocess.Popen([*job.command, *(["--resume"] if done else [])], stdout=stream,
                                                   stderr=subprocess.STDOUT)
                    running[env_id] = (job, log, process)
                    break
                if not queues[env_id]:
                    del queues[env_id]
            for env_id, (job, log, process) in list(running.items()):
                code = process.poll()
                if code is None:
                    continue
                del running[env_id]
                if code != 0:
                    raise ConfigError("--results", job.label, f"its run failed (exit {code}); see {log}")
            if running:
                time.sleep(0.5)
    finally:  # interrupted or failed: stop the other chain too (every run resumes from its newest checkpoint)
        for _, _, process in running.values():
            if process.poll() is None:
                process.terminate()


def short_env_name(env_id: str) -> str:
    """``uvla/MobileNav-v0`` -> ``MobileNav``."""
    return env_id.removeprefix("uvla/").removesuffix("-v0")


def _collected(root: Path, episodes: int) -> bool:
    """Whether ``root`` holds a complete collection of ``episodes`` (then it is kept).

    ``uvla collect`` writes the episode seeds last, so a collection without them was interrupted
    and is collected again; a complete one of another size is refused rather than replaced."""
    from unified_vla.cli.collect import collected_episodes

    found = collected_episodes(root)
    if found is not None and found != episodes:
        raise ConfigError("--out", str(root), f"holds a collection of {found} episodes where this budget "
                          f"collects {episodes}; choose another --out or pass --fresh")
    return found is not None


def _finished(checkpoints: list[Path], steps: int) -> bool:
    """Whether a run's newest complete checkpoint (``list_checkpoints`` order) is its last step."""
    from unified_vla.training.checkpoint import checkpoint_step

    return bool(checkpoints) and checkpoint_step(checkpoints[-1]) == steps


def _final_loss(checkpoint: Path) -> float:
    from unified_vla.training.checkpoint import load_checkpoint

    meta, _ = load_checkpoint(checkpoint)
    return float(meta.trainer_state.get("loss", float("nan")))


def prepare_data(budget: Budget, data_root: Path, num_envs: int, mixtures=None, eval_envs=EVAL_ENVS) -> None:
    """Collect the evaluated envs' demos (more episodes), then every other dataset the mixtures name.

    ``mixtures`` (default: the demo's ``STAGE_MIXTURES``) and ``eval_envs`` let ``uvla compare`` prepare the same way."""
    from unified_vla.cli.collect import collect
    from unified_vla.cli.data import prepare
    from unified_vla.data.mixture import load_mixture

    mixtures = list(STAGE_MIXTURES.values() if mixtures is None else mixtures)
    for mixture in mixtures:
        spec, _ = load_mixture(mixture)
        for entry in spec.datasets:
            path = data_root / entry.path
            if entry.create is not None and entry.create.env in eval_envs and not _collected(path, budget.eval_env_episodes):
                console.print(f"collecting {budget.eval_env_episodes} expert episodes of {entry.create.env}")
                path.parent.mkdir(parents=True, exist_ok=True)
                collect(entry.create.env, episodes=budget.eval_env_episodes, out=path, num_envs=num_envs,
                        overwrite=path.exists(), show_progress=True)
    for mixture in mixtures:
        prepare(mixture, stage=None, data_root=data_root, episodes=budget.other_episodes,
                hands_episodes=budget.hands_episodes, vl_samples=budget.vl_samples, resolution=64,
                num_envs=num_envs, seed=0, redo_incomplete=True)  # the demo owns its data folder


def run_stage(stage: str, budget: Budget, preset: str, out: Path, init: str | None):
    """Run (or keep, or resume) one stage of the recipe in this process."""
    from unified_vla.training.config import default_config_path

    steps = budget.steps[stage]
    overrides = {"mixture": STAGE_MIXTURES[stage], "data_root": str(out), "steps": steps,
                 "batch_size": budget.batch_size, "save_every": budget.save_every,
                 "warmup_steps": min(20, steps // 4), "log_every": max(1, min(10, steps // 5))}
    path = default_config_path(stage, preset)
    if not path.exists():
        raise ConfigError("--preset", preset, f"has no shipped {stage} config ({path})")
    return train_stage(stage, path, overrides, out / stage, None if stage == "t2a" else init)


def train_stage(stage: str, config_path: Path, overrides: dict, run_dir: Path, init: str | None, label: str | None = None):
    """Run one stage in this process from ``config_path`` + ``overrides`` (which hold ``steps``): a run whose newest
    checkpoint is its last step is kept, an interrupted one resumes from its newest checkpoint."""
    from unified_vla.cli.stage import load_stage_module
    from unified_vla.training.checkpoint import list_checkpoints
    from unified_vla.training.config import load_stage_config
    from unified_vla.training.run import TrainResult

    config = load_stage_config(config_path, overrides)
    done = list_checkpoints(run_dir)
    if _finished(done, config.steps):
        console.print(f"{label or stage}: complete in {run_dir}, kept")
        return TrainResult(run_dir=run_dir, step=config.steps, final_loss=_final_loss(done[-1]), checkpoint=done[-1])
    return load_stage_module(stage).main(config, run_dir, init=init, resume=bool(done))


def evaluate_checkpoint(checkpoint: Path, env_ids, episodes: int, num_envs: int) -> list[dict]:
    """Train and held-out success of one checkpoint in each env, re-planning at each env's default interval."""
    from unified_vla.envs.registration import suite_spec
    from unified_vla.evaluation.runner import dataset_for_embodiment, evaluate, load_policy, save_results

    import torch

    torch.set_num_threads(1)  # the envs run in their own processes beside the policy
    policy, meta, stats = load_policy(checkpoint)
    rows = []
    for env_id in env_ids:
        embodiment = suite_spec(env_id).embodiment
        dataset = dataset_for_embodiment(stats, embodiment, None)
        # Receding horizon: each env's default (EnvSpec.replan_every, else half the chunk).
        for split in ("train", "heldout"):
            summary = evaluate(policy, env_id, episodes, dataset=dataset, split=split, num_envs=num_envs)
            save_results(summary, checkpoint / "eval" / f"{env_id.replace('/', '_')}-{split}.json")
            rows.append({k: summary[k] for k in ("env", "split", "episodes", "successes", "success_rate", "ci95",
                                                 "execute_steps")})
    return rows


def summary_table(summary: dict) -> Table:
    table = Table(title=f"unified_vla recipe — {summary['preset']}, budget '{summary['budget']['name']}'",
                  title_justify="left")
    for column in ("stage", "steps", "loss at end", "env", "split", "success", "95% CI"):
        table.add_column(column)
    for row in summary["stages"]:
        table.add_row(row["stage"], str(row["steps"]), f"{row['final_loss']:.4f}", "", "", "", "")
    for row in summary["evaluations"]:
        low, high = row["ci95"]
        short = short_env_name(row["env"])
        table.add_row("eval", "", "", short, row["split"],
                      f"{row['successes']}/{row['episodes']} ({row['success_rate']:.0%})", f"[{low:.0%}, {high:.0%}]")
    return table


def plot_losses(out: Path, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from unified_vla.training.metrics import read_metrics

    fig, ax = plt.subplots(figsize=(7, 4))
    offset = 0
    for stage in ("t2a", "cpt", "sft"):
        rows = read_metrics(out / stage)
        if rows:
            ax.plot([offset + r["step"] for r in rows], [r["loss"] for r in rows], label=stage)
            offset += rows[-1]["step"]
    ax.set_xlabel("optimiser step (stages concatenated)")
    ax.set_ylabel("training loss")
    ax.set_yscale("log")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
