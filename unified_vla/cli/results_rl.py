"""``uvla demo --results-rl``: the RL stage's learning result, from data to the curve, in one command.

The recipe (``make results-rl``), on MobileNav with ``qwen-vla-tiny``:

1. demonstrations and the supervised chain of ``make results`` (start-frame stage, then SFT
   teleop), with the SFT stopped early (``RL_RESULTS_BUDGET.sft_steps``) so that its policy is
   in the 20-70% band where RL has room to show a gain;
2. that SFT checkpoint evaluated on ``eval_episodes`` episodes (seeds ``EVAL_SEED_BASE + i``);
3. ``uvla stage rl --init SFT`` for each of ``seeds``, the seeds' runs side by side (one core
   each), each evaluated at its end on the same episodes as the SFT start;
4. stable-baselines3 PPO on privileged state on the same env, reward and episodes
   (``uvla baseline sb3``), its wall-clock beside the RL runs';
5. ``summary.json``, a table, and ``rl_curve.png``: success vs RL iteration and vs wall-clock,
   with the SFT start and the SB3 result beside them.

Re-running continues where it stopped (complete runs are kept, interrupted ones resume).
"""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import asdict, dataclass
from pathlib import Path

from rich.table import Table

from unified_vla.cli._common import console
from unified_vla.errors import ConfigError

ENV = "uvla/MobileNav-v0"


@dataclass(frozen=True)
class RLResultsBudget:
    name: str
    episodes: int  # demonstrations
    start_steps: int  # start-frame stage
    sft_steps: int  # SFT teleop on whole episodes, stopped early (see the module docstring)
    batch_size: int
    start_lr: float
    sft_lr: float
    warmup_steps: int
    seeds: tuple[int, ...]  # RL seeds
    rl_overrides: dict  # --set pairs for uvla stage rl (over stages/configs/<preset>/rl.yaml)
    eval_episodes: int  # the final evaluation of the SFT start and of each RL run
    sb3_timesteps: int
    # the SFT's schedule floor (StageConfig.min_lr_ratio); 1.0: constant after warm-up, so the early-stopped
    # SFT is the same checkpoint as that step of a longer run at the same learning rate
    sft_min_lr_ratio: float = 0.1


# The SFT stops after 25 steps of a constant 1e-3 (warm-up 20) on the start-frame stage: a policy that has begun to
# drive whole episodes but not yet to finish them (26-40% on 50 episodes; 48% at step 100, 67% at 1400). RL with
# GRPO pairs sharing layout and initial noise, lr 5e-5, 32 envs, raised a pilot of this start from 40% to 60% on its
# 50-episode evaluations in 30 iterations (docs/results.md, "RL from an early SFT checkpoint"). From grounded starts
# (SFT 1400, 61-66%) the same machinery gained +3 to +6 points, inside the noise: what RL adds here is finishing the
# drives, not reading the instruction. 40 iterations gained +11.3 (3 seeds); neither 80 iterations (+10.7) nor lr 1e-4
# (+10.0) gained more (docs/results.md, "RL: longer, or a larger step"), nor did the SDE noise (1.0: +13, 2.0: +14).
# What passed the bar: GAE with the critic (group_size 1) on the sparse reward plus a distance-progress term
# (progress_reward 0.5: each chunk also scores 0.5 x its decrease of the distance to the named landmark), +22.3 on
# 3 seeds of 15 min each (docs/results.md, "RL: a progress term in the reward"); the same term with GRPO pairs
# gained +13: the per-chunk credit of GAE is what the term feeds.
RL_RESULTS_BUDGET = RLResultsBudget(
    "results-rl", episodes=1000, start_steps=800, sft_steps=25, batch_size=32, start_lr=3e-3, sft_lr=1e-3,
    warmup_steps=20, seeds=(0, 1, 2), eval_episodes=100, sb3_timesteps=200_000, sft_min_lr_ratio=1.0,
    rl_overrides={"num_envs": 32, "lr": 5e-5, "value_warmup_iterations": 2, "progress_reward": 0.5,
                  "iterations": 40, "eval_every": 10, "save_every": 10})


def run_results_rl(budget: RLResultsBudget, preset: str, out: Path, num_envs: int = 2) -> dict:
    from unified_vla.cli.collect import collect
    from unified_vla.cli.demo import RESULTS_DEMOS, TrainJob, _collected, _results_mixtures, _train_chains
    from unified_vla.training.checkpoint import list_checkpoints

    # 1. demonstrations, the start-frame stage and the (early-stopped) SFT
    demos = RESULTS_DEMOS[ENV]
    data = out / "data" / "mobilenav"
    if not _collected(data, budget.episodes):
        console.print(f"collecting {budget.episodes} expert episodes of {ENV} (noise {demos['noise']})")
        collect(ENV, episodes=budget.episodes, out=data, noise=demos["noise"], seed=demos["seed"], num_envs=num_envs,
                overwrite=data.exists(), show_progress=True)
    start_mixture, mixture = _results_mixtures(out, "mobilenav", data)
    stage = [sys.executable, "-m", "unified_vla.cli.main", "stage"]
    shared = ["--preset", preset, "--set", f"batch_size={budget.batch_size}", "--set", f"warmup_steps={budget.warmup_steps}"]
    start_dir, sft_dir = out / "start", out / "sft"
    _train_chains({"sft": [
        TrainJob("start MobileNav", start_dir, budget.start_steps,
                 [*stage, "cpt", "--mixture", str(start_mixture), "--out", str(start_dir), *shared,
                  "--set", f"steps={budget.start_steps}", "--set", f"lr={budget.start_lr}",
                  "--set", f"save_every={budget.start_steps}"]),
        TrainJob("sft MobileNav", sft_dir, budget.sft_steps,
                 [*stage, "sft", "--branch", "teleop", "--mixture", str(mixture), "--init", str(start_dir),
                  "--out", str(sft_dir), *shared, "--set", f"steps={budget.sft_steps}", "--set", f"lr={budget.sft_lr}",
                  "--set", f"min_lr_ratio={budget.sft_min_lr_ratio}", "--set", f"save_every={budget.sft_steps}"]),
    ]})
    sft_checkpoint = list_checkpoints(sft_dir)[-1]
    # 2. the SFT start on the evaluation episodes
    start_eval = _evaluate(sft_checkpoint, budget.eval_episodes, num_envs, out / "eval" / "sft.json")
    # 3. RL from it, the seeds side by side
    from unified_vla.rl.config import load_rl_config
    from unified_vla.training.config import default_config_path

    rl_config = load_rl_config(default_config_path("rl", preset), {**budget.rl_overrides, "env": ENV})  # all seeds but seed
    iterations = rl_config.iterations
    sets = [arg for key, value in budget.rl_overrides.items() for arg in ("--set", f"{key}={value}")]
    chains = {f"rl seed {s}": [TrainJob(f"rl seed {s}", out / f"rl-seed{s}", iterations,
                                        [*stage, "rl", "--preset", preset, "--init", str(sft_checkpoint), "--env", ENV,
                                         "--out", str(out / f"rl-seed{s}"), *sets, "--set", f"seed={s}"])]
              for s in budget.seeds}
    for s in budget.seeds:
        _check_kept_run(out / f"rl-seed{s}", {**rl_config.model_dump(), "seed": s})
    _train_chains(chains)
    rl_rows = []
    for s in budget.seeds:
        run = out / f"rl-seed{s}"
        final = _evaluate(list_checkpoints(run)[-1], budget.eval_episodes, num_envs, out / "eval" / f"rl-seed{s}.json")
        history = json.loads((run / "evaluations.json").read_text())
        rl_rows.append({"seed": s, **final, "wall_s": history[-1]["wall_s"], "curve": history})
    # 4. the SB3 baseline on privileged state, same env, reward and evaluation episodes
    progress_reward = float(budget.rl_overrides.get("progress_reward", 0.0))  # SB3 gets the RL runs' reward
    sb3_dir = out / ("sb3" if not progress_reward else f"sb3-progress{progress_reward:g}")
    if not (sb3_dir / "results.json").exists():
        code = subprocess.call([sys.executable, "-m", "unified_vla.cli.main", "baseline", "sb3", "--env", ENV,
                                "--timesteps", str(budget.sb3_timesteps), "--episodes", str(budget.eval_episodes),
                                "--progress-reward", str(progress_reward), "--out", str(sb3_dir)])
        if code != 0:
            raise ConfigError("--results-rl", "sb3", f"the baseline run failed (exit {code})")
    sb3 = json.loads((sb3_dir / "results.json").read_text())
    sb3_row = {k: sb3[k] for k in ("episodes", "successes", "success_rate", "ci95", "timesteps", "wall_clock_s")}
    # 5. the summary, the table and the curve
    mean_rl = sum(r["success_rate"] for r in rl_rows) / len(rl_rows)
    summary = {"budget": asdict(budget), "preset": preset, "env": ENV, "sft": {"checkpoint": str(sft_checkpoint), **start_eval},
               "rl": rl_rows, "rl_mean_success": mean_rl, "gain_points": 100 * (mean_rl - start_eval["success_rate"]),
               "sb3": sb3_row}
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    plot_rl_curves(summary, out / "rl_curve.png", sb3_curve=_read_json(sb3_dir / "curve.json"))
    return summary


def _evaluate(checkpoint: Path, episodes: int, num_envs: int, path: Path) -> dict:
    """Success of one checkpoint on the first ``episodes`` evaluation seeds (kept if already measured)."""
    if path.exists():
        saved = json.loads(path.read_text())
        if saved.get("checkpoint") == str(checkpoint) and saved["episodes"] == episodes:
            return {k: saved[k] for k in ("episodes", "successes", "success_rate", "ci95")}
    import torch

    from unified_vla.envs.registration import suite_spec
    from unified_vla.evaluation.runner import dataset_for_embodiment, evaluate, load_policy, save_results

    torch.set_num_threads(1)
    policy, _, stats = load_policy(checkpoint)
    dataset = dataset_for_embodiment(stats, suite_spec(ENV).embodiment, None)
    summary = evaluate(policy, ENV, episodes, dataset=dataset, num_envs=num_envs)
    save_results({**summary, "checkpoint": str(checkpoint)}, path)
    return {k: summary[k] for k in ("episodes", "successes", "success_rate", "ci95")}


def _check_kept_run(run: Path, settings: dict) -> None:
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


def rl_table(summary: dict) -> Table:
    table = Table(title=f"RL on {summary['env']} — {summary['preset']} (same {summary['sft']['episodes']} evaluation episodes)",
                  title_justify="left")
    for column in ("policy", "success", "95% CI", "wall-clock"):
        table.add_column(column)

    def row(name: str, result: dict, wall: str) -> None:
        low, high = result["ci95"]
        table.add_row(name, f"{result['successes']}/{result['episodes']} ({result['success_rate']:.0%})",
                      f"[{low:.0%}, {high:.0%}]", wall)

    row("SFT start", summary["sft"], "")
    for r in summary["rl"]:
        row(f"RL seed {r['seed']}", r, f"{r['wall_s'] / 60:.1f} min")
    table.add_row("RL mean", f"{summary['rl_mean_success']:.0%} ({summary['gain_points']:+.0f} points)", "", "")
    sb3 = summary["sb3"]
    row(f"SB3 PPO, privileged state, {sb3['timesteps']:,} steps", sb3, f"{sb3['wall_clock_s'] / 60:.1f} min")
    return table


def plot_rl_curves(summary: dict, path: Path, sb3_curve: dict | None = None) -> None:
    """Success vs RL iteration and vs wall-clock (one line per seed), the SFT start and SB3 beside them."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (by_iteration, by_time) = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
    for r in summary["rl"]:
        curve = r["curve"]
        by_iteration.plot([p["iteration"] for p in curve], [p["success_rate"] for p in curve], marker="o", label=f"RL seed {r['seed']}")
        by_time.plot([p["wall_s"] / 60 for p in curve], [p["success_rate"] for p in curve], marker="o", label=f"RL seed {r['seed']}")
    for ax in (by_iteration, by_time):
        ax.axhline(summary["sft"]["success_rate"], color="grey", linestyle="--", label="SFT start")
        ax.axhline(summary["sb3"]["success_rate"], color="black", linestyle=":", label="SB3 PPO (state), final")
        ax.set_ylim(0, 1.05)  # SB3 on privileged state sits at 1.0
        ax.grid(alpha=0.3)
    points = (sb3_curve or {}).get("points") if isinstance(sb3_curve, dict) else None
    if points:
        by_time.plot([p["wall_clock_s"] / 60 for p in points], [p["success_rate"] for p in points], color="black",
                     alpha=0.5, label="SB3 PPO (state)")
    by_iteration.set_xlabel("RL iteration")
    by_time.set_xlabel("wall-clock (min, evaluations included)")
    by_iteration.set_ylabel(f"success ({summary['env']}, closed loop)")
    by_time.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
