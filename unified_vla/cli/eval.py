"""``uvla eval CHECKPOINT --env ID --episodes N``: closed-loop success with a 95% Wilson interval.

``--server ws://HOST:PORT`` runs the same episodes through a running ``uvla serve`` of that checkpoint
(refused when the server's lineage is not CHECKPOINT's): the flow noise is drawn on this side, from the
same generator per (episode seed, decision) as in process, so the success equals the in-process
evaluation's on the same seeds, whatever ``--num-envs``.

``--counterfactual`` runs each of the N rooms once per target it may name (MobileNav, the tabletop) and
reports success over (room, target) pairs beside the blind bound, the rooms where the policy reached two or
more targets and where failures ended (``unified_vla.evaluation.counterfactual``).
"""

from __future__ import annotations

from pathlib import Path

import typer
from rich.table import Table

from unified_vla.cli._common import console, user_errors
from unified_vla.training.config import MAX_THREADS
from unified_vla.devices import resolve_device
from unified_vla.errors import ConfigError


@user_errors
def eval_command(
    checkpoint: Path = typer.Argument(..., help="A checkpoint folder or a run folder (its newest checkpoint)."),
    env: str = typer.Option(..., "--env", help="Suite env id, e.g. uvla/TabletopPickPlace-v0."),
    episodes: int = typer.Option(20, "--episodes", "-n", help="Episodes to run (with --counterfactual: rooms, each run once per target)."),
    split: str = typer.Option("train", "--split", help="Instruction/layout split: train or heldout."),
    num_envs: int = typer.Option(1, "--num-envs", help="Parallel envs (subprocesses for MuJoCo and SUMO)."),
    execute_steps: int | None = typer.Option(None, "--execute-steps", help="Actions executed per predicted chunk before re-planning (default: the env's, e.g. 2 for the tabletop, 4 for MobileNav; else half the chunk)."),
    dataset: str | None = typer.Option(None, "--dataset", help="Whose normalisation stats to use (default: the one of this env's embodiment)."),
    out: Path | None = typer.Option(None, "--out", help="Results JSON (default: CHECKPOINT/eval/<env>-<split>.json)."),
    rerun: Path | None = typer.Option(None, "--rerun", help="Record the first env's episodes to this .rrd file."),
    seed: int | None = typer.Option(None, "--seed", help="Seed of the first episode (default 1000000, disjoint from collection seeds)."),
    threads: int = typer.Option(1, "--threads", min=1, max=MAX_THREADS, help="torch threads for the policy (the envs run in their own processes)."),
    device: str | None = typer.Option(None, "--device", help="Where the policy runs: cuda, cuda:N, cpu or auto (default: auto, cuda if available, else cpu; with --server the server's own --device)."),
    server: str | None = typer.Option(None, "--server", help="Evaluate through a running `uvla serve` of CHECKPOINT at this URL, e.g. ws://127.0.0.1:8000."),
    api_key: str | None = typer.Option(None, "--api-key", envvar="UVLA_API_KEY", help="The server's --api-key."),
    no_verify: bool = typer.Option(False, "--no-verify", help="Load the checkpoint even if its files differ from the sha256 its save recorded, or it predates that record."),
    counterfactual: bool = typer.Option(False, "--counterfactual", help="Run every room once per target it may name: success over (room, target) pairs, the blind bound, rooms that reached 2+ targets, where failures ended."),
) -> None:
    """Evaluate a checkpoint closed-loop: success rate, 95% Wilson interval, per-instruction breakdown."""
    import torch

    torch.set_num_threads(threads)
    from unified_vla.envs.registration import suite_spec
    from unified_vla.envs.base import TARGETED_ENVS
    from unified_vla.evaluation.counterfactual import counterfactual_evaluate, target_scope
    from unified_vla.evaluation.runner import EVAL_SEED_BASE, RerunRecorder, evaluate, save_results
    from unified_vla.policy import dataset_for_embodiment, load_policy

    from unified_vla.training.checkpoint import verification

    if server is not None and device is not None:
        raise ConfigError("--device", device, "a served policy runs on the server's own --device (uvla serve --device); "
                          "leave --device out with --server")
    run_on = resolve_device(device) if server is None else None  # a missing GPU: one line, before any weights load
    suite_spec(env)  # an unknown id, a bad split or an env without targets: refused before any weights load
    if counterfactual:
        target_scope(split)
        if env not in TARGETED_ENVS:
            raise ConfigError("--env", env, f"--counterfactual runs {', '.join(TARGETED_ENVS)} (their instruction "
                              "names one target among alternatives)")
    if server is None:
        with verification(not no_verify):
            policy, meta, stats = load_policy(checkpoint)
        policy.to(run_on)  # the model; its observations' batches follow it (Policy.model_batch)
    else:
        policy, meta, stats = _served_policy(checkpoint, server, api_key)
    chosen = dataset_for_embodiment(stats, suite_spec(env).embodiment, dataset)
    recorder = RerunRecorder(rerun) if rerun is not None else None
    run = counterfactual_evaluate if counterfactual else evaluate
    try:
        summary = run(policy, env, episodes, dataset=chosen, split=split, num_envs=num_envs,
                      seed=EVAL_SEED_BASE if seed is None else seed, execute_steps=execute_steps, recorder=recorder)
    finally:
        if server is not None:
            policy.close()
    summary.update(checkpoint=str(meta.path), stage=meta.lineage.stage, preset=meta.lineage.preset, step=meta.step)
    if server is not None:
        summary.update(server=server)
    name = f"{env.replace('/', '_')}-{split}{'-counterfactual' if counterfactual else ''}.json"
    path = out if out is not None else meta.path / "eval" / name
    save_results(summary, path)
    if counterfactual:
        console.print(counterfactual_table(summary))
        for line in counterfactual_lines(summary):
            console.print(line)
    else:
        console.print(results_table(summary))
    console.print(f"results: {path}")


def _served_policy(checkpoint: Path, url: str, api_key: str | None):
    """A ``RemotePolicy`` for ``url``, the checkpoint's metadata and stats (read here, no weights loaded),
    and a refusal when the server serves another checkpoint: its results would be filed under this one."""
    from unified_vla.data.stats import DatasetStats
    from unified_vla.serving.client import RemotePolicy
    from unified_vla.training.checkpoint import load_checkpoint
    from unified_vla.training.lineage import lineage_digest

    # no weights are loaded here, and the server's lineage digest (of the checkpoint it verified) must equal this one's
    meta, _ = load_checkpoint(checkpoint, training_state=False, verify=False)
    policy = RemotePolicy(url, api_key=api_key)
    served, ours = policy.metadata.get("lineage_sha256"), lineage_digest(meta.lineage.to_json())
    if served != ours:
        policy.close()
        raise ConfigError("--server", url, f"serves a checkpoint with lineage sha256 {str(served)[:12]}..., not {meta.path} "
                          f"({ours[:12]}...): evaluate the checkpoint it serves, or serve this one")
    stats = {name: DatasetStats.from_dict(d) for name, d in meta.lineage.normalization_stats.items()}
    return policy, meta, stats


def results_table(summary: dict) -> Table:
    low, high = summary["ci95"]
    table = Table(title=f"{summary['env']} ({summary['split']}) — {summary.get('preset', '')} {summary.get('stage', '')}",
                  title_justify="left")
    for column in ("instruction", "episodes", "success", "95% CI"):
        table.add_column(column)
    for instruction, row in summary["per_instruction"].items():
        lo, hi = row["ci95"]
        table.add_row(instruction, str(row["episodes"]), f"{row['success_rate']:.0%}", f"[{lo:.0%}, {hi:.0%}]")
    table.add_row("[bold]all[/]", str(summary["episodes"]), f"[bold]{summary['success_rate']:.0%}[/]",
                  f"[{low:.0%}, {high:.0%}]", end_section=True)
    return table


def counterfactual_table(summary: dict) -> Table:
    """Success over (room, target) pairs: each template/pair group, then all pairs together."""
    table = Table(title=f"{summary['env']} ({summary['split']}, counterfactual: {summary['rooms']} rooms) — "
                        f"{summary.get('preset', '')} {summary.get('stage', '')}", title_justify="left")
    for column in ("scored", "pairs", "success", "95% CI"):
        table.add_column(column)
    for label, row in summary["groups"].items():
        lo, hi = row["ci95"]
        table.add_row(label, str(row["episodes"]), f"{row['success_rate']:.0%}", f"[{lo:.0%}, {hi:.0%}]")
    low, high = summary["ci95"]
    table.add_row("[bold]all pairs[/]", str(summary["pairs"]), f"[bold]{summary['success_rate']:.0%}[/]",
                  f"[{low:.0%}, {high:.0%}]", end_section=True)
    return table


def counterfactual_lines(summary: dict) -> list[str]:
    """The blind bound, the rooms that reached 2+ targets and the failures' endings, one short line each."""
    multi, failures = summary["reached_two_or_more"], summary["failures"]
    return [
        f"blind bound: {summary['blind_bound']:.0%} ({summary['rooms']} rooms / {summary['pairs']} pairs)",
        f"reached 2+ targets: {multi['rooms']} of {summary['rooms']} rooms "
        f"({multi['rooms_offering']} offer 2+)",
        "failures ended: " + ", ".join(f"{ending} {count}" for ending, count in failures.items()),
    ]
