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
from dataclasses import asdict
from pathlib import Path

from unified_vla.errors import ConfigError
from unified_vla.recipes.budgets import RESULTS_DEMOS, RL_ENV, RLResultsBudget
from unified_vla.recipes.chain import TrainJob, collect_demos, results_mixtures, train_chains
from unified_vla.recipes.results import stage_command

ENV = RL_ENV


def run_results_rl(budget: RLResultsBudget, preset: str, out: Path, num_envs: int = 2) -> dict:
    from unified_vla.training.checkpoint import list_checkpoints

    # 1. demonstrations, the start-frame stage and the (early-stopped) SFT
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
    sft_checkpoint = list_checkpoints(sft_dir)[-1]
    # 2. the SFT start on the evaluation episodes
    start_eval = _evaluate(sft_checkpoint, budget.eval_episodes, num_envs, out / "eval" / "sft.json")
    # 3. RL from it, the seeds side by side
    from unified_vla.rl.config import shipped_rl_config

    rl_config = shipped_rl_config(preset, {**budget.rl_overrides, "env": ENV})  # all seeds but seed
    iterations = rl_config.iterations
    sets = [arg for key, value in budget.rl_overrides.items() for arg in ("--set", f"{key}={value}")]
    chains = {f"rl seed {s}": [TrainJob(f"rl seed {s}", out / f"rl-seed{s}", iterations,
                                        [*stage, "rl", "--preset", preset, "--init", str(sft_checkpoint), "--env", ENV,
                                         "--out", str(out / f"rl-seed{s}"), *sets, "--set", f"seed={s}"])]
              for s in budget.seeds}
    for s in budget.seeds:
        check_kept_run(out / f"rl-seed{s}", {**rl_config.model_dump(), "seed": s})
    train_chains(chains)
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
    from unified_vla.evaluation.runner import evaluate, save_results
    from unified_vla.policy import dataset_for_embodiment, load_policy

    torch.set_num_threads(1)
    policy, _, stats = load_policy(checkpoint)
    dataset = dataset_for_embodiment(stats, suite_spec(ENV).embodiment, None)
    summary = evaluate(policy, ENV, episodes, dataset=dataset, num_envs=num_envs)
    save_results({**summary, "checkpoint": str(checkpoint)}, path)
    return {k: summary[k] for k in ("episodes", "successes", "success_rate", "ci95")}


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
