"""``uvla baseline sb3 --env ID``: the stable-baselines3 PPO baseline beside the RL stage.

Trains PPO with an MLP on privileged state (``unified_vla.baselines.sb3.StateObservation``),
then evaluates it on the episodes ``uvla eval`` runs and writes the same results JSON.
"""

from __future__ import annotations

from pathlib import Path

import typer

from unified_vla.cli._common import console, user_errors
from unified_vla.cli.eval import results_table

app = typer.Typer(help="Baselines to compare the recipe's policies against (sb3: PPO on privileged state).",
                  no_args_is_help=True)


@app.command("sb3")
@user_errors
def sb3_command(
    env: str = typer.Option(..., "--env", help="Suite env id with a state observation: uvla/MobileNav-v0 or uvla/TabletopPickPlace-v0."),
    timesteps: int = typer.Option(200_000, "--timesteps", help="PPO environment steps to train for (one native action a step)."),
    episodes: int = typer.Option(100, "--episodes", "-n", help="Final evaluation episodes, on the seeds uvla eval uses (1000000 + i)."),
    seed: int = typer.Option(0, "--seed", help="Training seed: PPO's torch/numpy seed and the first training layout seed (below 1000000)."),
    out: Path = typer.Option(..., "--out", help="Output folder: model.zip, results.json (uvla eval's shape), curve.json."),  # noqa: B008
    num_envs: int = typer.Option(8, "--num-envs", help="Training envs, stepped in this process (DummyVecEnv); 256 steps each per PPO update."),
    split: str = typer.Option("train", "--split", help="Evaluation split: train or heldout (training always uses train)."),
    curve_every: int | None = typer.Option(None, "--curve-every", help="Timesteps between learning-curve evaluations (default: a 20th of --timesteps)."),
    curve_episodes: int = typer.Option(20, "--curve-episodes", help="Episodes per learning-curve point (the first evaluation seeds, the same each time)."),
    threads: int = typer.Option(1, "--threads", min=1, help="torch threads (1: the MLP gains nothing from more on a shared CPU)."),
    render_cameras: bool = typer.Option(False, "--render-cameras/--no-render-cameras", help="Render the env's cameras anyway (the state observation never reads them; off is ~4x faster)."),
) -> None:
    """Train stable-baselines3 PPO (MLP on privileged state, sparse success reward) and evaluate it like uvla eval."""
    from unified_vla.baselines.sb3 import train_sb3

    summary = train_sb3(env, timesteps, seed, out, num_envs, episodes=episodes, split=split, curve_every=curve_every,
                        curve_episodes=curve_episodes, threads=threads, render_cameras=render_cameras)
    console.print(results_table({**summary, "preset": summary["method"], "stage": f"{summary['timesteps']:,} steps"}))
    low, high = summary["ci95"]
    console.print(f"success {summary['success_rate']:.0%} [{low:.0%}, {high:.0%}] over {summary['episodes']} episodes; "
                  f"training {summary['wall_clock_s']:.0f} s wall-clock ({summary['curve_eval_s']:.0f} s of it curve evaluations)")
    console.print(f"results: {out / 'results.json'}  curve: {out / 'curve.json'}  model: {out / 'model.zip'}")
