"""``uvla baseline sb3 --env ID``: the stable-baselines3 PPO baseline beside the RL stage.

Trains PPO with an MLP on privileged state (``unified_vla.baselines.sb3.StateObservation``),
then evaluates it on the episodes ``uvla eval`` runs and writes the same results JSON.
"""

from __future__ import annotations

from pathlib import Path

import typer

from unified_vla.cli._common import console, user_errors
from unified_vla.training.config import MAX_THREADS
from unified_vla.cli.eval import results_table

app = typer.Typer(help="Baselines to compare the recipe's policies against (sb3: PPO on privileged state; lerobot: LeRobot's ACT / Diffusion Policy; blind: the instruction-blind ceiling).",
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
    threads: int = typer.Option(1, "--threads", min=1, max=MAX_THREADS, help="torch threads (1: the MLP gains nothing from more on a shared CPU)."),
    render_cameras: bool = typer.Option(False, "--render-cameras/--no-render-cameras", help="Render the env's cameras anyway (the state observation never reads them; off is ~4x faster)."),
    progress_reward: float = typer.Option(0.0, "--progress-reward", help="Add this x each step's decrease of the distance to the goal to the sparse success reward (uvla stage rl's progress_reward; 0: sparse only)."),
) -> None:
    """Train stable-baselines3 PPO (MLP on privileged state, sparse success reward) and evaluate it like uvla eval."""
    from unified_vla.baselines.sb3 import train_sb3

    summary = train_sb3(env, timesteps, seed, out, num_envs, episodes=episodes, split=split, curve_every=curve_every,
                        curve_episodes=curve_episodes, threads=threads, render_cameras=render_cameras,
                        progress_reward=progress_reward)
    console.print(results_table({**summary, "preset": summary["method"], "stage": f"{summary['timesteps']:,} steps"}))
    low, high = summary["ci95"]
    console.print(f"success {summary['success_rate']:.0%} [{low:.0%}, {high:.0%}] over {summary['episodes']} episodes; "
                  f"training {summary['wall_clock_s']:.0f} s wall-clock ({summary['curve_eval_s']:.0f} s of it curve evaluations)")
    console.print(f"results: {out / 'results.json'}  curve: {out / 'curve.json'}  model: {out / 'model.zip'}")


@app.command("lerobot")
@user_errors
def lerobot_command(
    policy: str = typer.Option(..., "--policy", help="LeRobot policy to train: act or diffusion (LeRobot 0.4.4's own code, no pretrained weights)."),
    dataset: Path = typer.Option(..., "--dataset", help="A uvla collect dataset (LeRobot v3) to train on; its action_plan column is the chunk label."),  # noqa: B008
    env: str = typer.Option(..., "--env", help="Suite env to evaluate in, e.g. uvla/MobileNav-v0 (it must drive the dataset's embodiment)."),
    out: Path = typer.Option(..., "--out", help="Output folder: model/ (LeRobot save_pretrained), train.json, results-<split>.json (uvla eval's shape)."),  # noqa: B008
    steps: int | None = typer.Option(None, "--steps", help="Optimiser steps to train for (with --seconds: an upper bound)."),
    seconds: float | None = typer.Option(None, "--seconds", help="Wall-clock budget of the training loop in seconds (the equal-wall-clock budget of uvla compare --budget-seconds)."),
    episodes: int = typer.Option(100, "--episodes", "-n", help="Evaluation episodes per split, on the seeds uvla eval uses (1000000 + i)."),
    split: list[str] = typer.Option(["train"], "--split", help="Evaluation split: train or heldout; repeat it to evaluate both after one training."),  # noqa: B008
    batch_size: int = typer.Option(8, "--batch-size", help="Training batch (8: lerobot-train's default)."),
    seed: int = typer.Option(0, "--seed", help="Training seed (torch, numpy, the data order)."),
    num_envs: int = typer.Option(1, "--num-envs", help="Parallel evaluation envs (subprocesses)."),
    threads: int = typer.Option(1, "--threads", min=1, max=MAX_THREADS, help="torch threads for training and evaluation."),
    retrain: bool = typer.Option(False, "--retrain", help="Train again even if OUT holds a model trained with the same policy, dataset, budget, batch and seed."),
) -> None:
    """Train LeRobot's ACT or Diffusion Policy on a uvla dataset and evaluate it like uvla eval: the peer rows."""
    import json

    from unified_vla.baselines.blind import blind_line
    from unified_vla.baselines.lerobot_peers import PEER_POLICIES, evaluate_peer, train_peer
    from unified_vla.envs.registration import SUITE
    from unified_vla.errors import ConfigError

    if policy not in PEER_POLICIES:
        raise ConfigError("--policy", policy, f"allowed: {', '.join(PEER_POLICIES)}")
    if env not in SUITE:
        raise ConfigError("--env", env, f"not a suite env; known: {', '.join(SUITE)}")
    for name in split:
        if name not in ("train", "heldout"):
            raise ConfigError("--split", name, "allowed: train, heldout")
    if episodes < 1:
        raise ConfigError("--episodes", episodes, "must be a whole number of at least 1")
    if num_envs < 1:
        raise ConfigError("--num-envs", num_envs, "must be a whole number of at least 1")
    wanted = {"policy": policy, "dataset": str(dataset), "requested_steps": steps, "requested_seconds": seconds,
              "batch_size": batch_size, "seed": seed}
    record_path = out / "train.json"
    record = json.loads(record_path.read_text()) if record_path.is_file() and (out / "model").is_dir() else None
    if record is not None and not retrain and all(record.get(k) == v for k, v in wanted.items()):
        console.print(f"reusing the model trained in {out} ({record['steps']} steps, {record['wall_clock_s']:.0f} s); --retrain trains again")
    else:
        record = train_peer(policy, dataset, out, steps=steps, seconds=seconds, batch_size=batch_size, seed=seed, threads=threads)
        console.print(f"trained lerobot-{policy}: {record['steps']} steps in {record['wall_clock_s']:.0f} s "
                      f"({record['samples_per_s']:.1f} samples/s), loss {record['loss_first']:.4f} -> {record['loss_last']:.4f}")
    for name in split:
        summary = evaluate_peer(out, env, episodes, name, num_envs=num_envs, threads=threads)
        console.print(results_table({**summary, "stage": f"{summary['steps']:,} steps"}))
        low, high = summary["ci95"]
        console.print(f"lerobot-{policy} {env} {name}: success {summary['successes']}/{summary['episodes']} = "
                      f"{summary['success_rate']:.0%} [{low:.0%}, {high:.0%}]")
        console.print(blind_line(env, episodes, name))
        console.print(f"results: {out / f'results-{name}.json'}")


@app.command("blind")
@user_errors
def blind_command(
    env: str = typer.Option(..., "--env", help="Suite env id; computed for uvla/MobileNav-v0 (other envs: says why not)."),
    episodes: int = typer.Option(100, "--episodes", "-n", help="Evaluation episodes, on the seeds uvla eval uses (1000000 + i)."),
    split: str = typer.Option("train", "--split", help="Evaluation split: train or heldout (the blind policy learnt from the train split)."),
    out: Path | None = typer.Option(None, "--out", help="Also write the per-episode records as JSON to this file."),  # noqa: B008
) -> None:
    """The blind baseline: the expected success of a policy that ignores the instruction (picks a landmark it cannot rule out)."""
    import json

    from unified_vla.baselines.blind import blind_baseline, blind_line, not_computed_reason
    from unified_vla.errors import ConfigError

    if split not in ("train", "heldout"):
        raise ConfigError("--split", split, "allowed: train, heldout")
    if episodes < 1:
        raise ConfigError("--episodes", episodes, "must be a whole number of at least 1")
    if not_computed_reason(env) is None and out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(blind_baseline(env, episodes, split), indent=2))
    console.print(blind_line(env, episodes, split))
