"""Stage IV — RL: PPO on the flow policy in simulation, from an SFT checkpoint (docs/design.md, "RL").

The actor is the SFT model's DiT expert; its chunks get a log-probability by turning one Euler
step into a Gaussian (``unified_vla/rl/flow_sde.py``). The VLM is frozen: its share of each
observation's context is computed once in the rollout and reused by every PPO epoch. The critic
is an MLP on the VLM's mean state, the episode's time and the proprio state behind a stop-gradient,
at ``critic_lr_mult`` x the actor's learning rate. One executed chunk is one PPO step; the reward is
1 on success, else 0 (plus, with ``progress_reward`` > 0, the potential-based
``progress_reward x (d - gamma d')`` of the distance d to the named goal).

    uvla stage rl --init runs/nav/sft --env uvla/MobileNav-v0 --out runs/nav/rl [--num-envs 8] [--set k=v]
                  [--nproc N] [--device cpu|cuda|auto]

``--nproc N`` (torchrun): every process runs ``num_envs`` envs of its own, on the layouts one process with N x the
envs would play (``rollout.first_episodes``), and the PPO update draws its minibatches over all processes' rows
with the gradients summed (``update.ppo_update``): the update one process would make on the joined rollouts. Rank
0 alone evaluates, logs (the rollout statistics summed over ranks) and writes checkpoints.

Reads top to bottom like CleanRL's ``ppo_continuous_action.py``: setup, then per iteration a
rollout, GAE, the update, a closed-loop evaluation (``uvla eval``'s evaluator, the same held-out
seeds every time) and a checkpoint.
"""

from __future__ import annotations

import json
import os
import signal
import time
from dataclasses import dataclass, field
from pathlib import Path

import torch

from unified_vla.errors import ConfigError
from unified_vla.rl.config import RLConfig, validate_rl_config

STAGE = "rl"
# Fault injection for the resume test: the process SIGKILLs itself right after this iteration's checkpoint.
FAULT_KILL_ENV = "UVLA_FAULT_KILL_AFTER_STEP"
# Rank r > 0 seeds its rollout generator r x this past rank 0's: the seed * 1_000_003 + iteration of rank 0 stay
# below 2^52 (seed < 2^31), so no two (seed, iteration, rank) share a stream, and one process's runs are unchanged.
RANK_SEED_STRIDE = 2**52


@dataclass
class RLResult:
    run_dir: Path
    step: int  # iterations done
    final_loss: float  # the last iteration's value loss (the CLI prints it as the stage's loss)
    checkpoint: Path
    history: list[dict] = field(default_factory=list)  # one row per iteration
    evaluations: list[dict] = field(default_factory=list)  # {"iteration", "success_rate", "ci95", ...}


def main(config: RLConfig, out: str | Path, init: str | None = None, resume: bool = False,
         progress: bool = True, device: str = "cpu") -> RLResult:
    """``device``: where the policy, the critic and the rollout buffer live (cpu, cuda, cuda:N or auto); under
    ``--nproc`` with ``cuda`` each process takes the GPU of its local rank."""
    from unified_vla.devices import rank_device, resolve_device
    from unified_vla.envs.registration import suite_spec
    from unified_vla.envs.vector import make_vector_env
    from unified_vla.evaluation.runner import evaluate
    from unified_vla.policy import dataset_for_embodiment, load_policy
    from unified_vla.rl.noise_actor import noise_actor_for
    from unified_vla.rl.ppo import gae, group_advantages
    from unified_vla.rl.rollout import collect_rollout, select_rows
    from unified_vla.rl.update import ppo_update
    from unified_vla.rl.value import build_rl_optimizer, value_head_for
    from unified_vla.training.checkpoint import (CheckpointManager, checkpoint_step, list_checkpoints, load_checkpoint,
                                                 parent_record)
    from unified_vla.training.distributed import all_reduce, broadcast_parameters, init_distributed, shutdown
    from unified_vla.training.lineage import Lineage, check_init
    from unified_vla.training.metrics import MetricsLogger
    from unified_vla.training.run import RESUME_MAY_CHANGE, prepare_run_dir
    from unified_vla.training.seeding import rng_state, seed_everything, set_rng_state

    # 1. threads, seeds, the run folder (refuses to overwrite; --resume checks the config is the same, but for
    #    a larger `iterations`: the learning rate is constant, so a run extended on resume is the run that had
    #    asked for those iterations from the start, exactly so when its old end was an eval_every step)
    device = resolve_device(device, kinds=("cpu", "cuda"))  # the CLI has checked it against --nproc (cli/stage.py)
    if int(os.environ.get("WORLD_SIZE", "1")) > 1:
        device = rank_device(device, int(os.environ.get("LOCAL_RANK", "0")))
    if device.startswith("cuda"):
        torch.cuda.set_device(device)  # before nccl joins: each process its own GPU
    ctx = init_distributed("nccl" if device.startswith("cuda") else "gloo")
    if config.threads is not None:
        torch.set_num_threads(config.threads)
    seed_everything(config.seed)  # the same on every rank: the fresh critic starts the same (and is broadcast too)
    saved = list_checkpoints(out) if resume else []
    saved_iterations = checkpoint_step(saved[-1]) if saved else 0
    if saved_iterations > config.iterations:
        raise ConfigError("iterations", config.iterations, f"the run in {out} has already done {saved_iterations}: "
                          "--resume may extend a run, not shorten it")
    run_dir = prepare_run_dir(out, config, resume, ctx, validate=validate_rl_config,
                              may_change=RESUME_MAY_CHANGE | {"iterations"})
    checkpoints = CheckpointManager(run_dir, keep_last=config.keep_last)

    # 2. the actor: the parent's policy (weights + the normalisation stats it was trained with), VLM frozen
    if init is None:
        raise ConfigError("--init", None, "the RL stage starts from an SFT (or earlier) checkpoint: pass --init RUN")
    parent = parent_record(init)
    policy, parent_meta, stats = load_policy(parent["path"])
    check_init(parent_meta.lineage, str(init), STAGE, config.preset)
    policy.to(device)
    model = policy.model
    model.configure_stage(freeze_backbone=True, text_only=False)
    spec = suite_spec(config.env)
    body = policy.embodiment(spec.embodiment)  # the prompt the parent trained with
    dataset = dataset_for_embodiment(stats, body.name, config.dataset)
    chunk_steps = policy.processor.chunk_steps(body)
    execute_steps = config.execute_steps or spec.execute_steps(chunk_steps)
    if execute_steps > chunk_steps:
        raise ConfigError("execute_steps", execute_steps, f"must be within 1..{chunk_steps} (the predicted chunk)")
    num_steps = config.num_inference_steps or model.preset.flow.num_inference_steps
    episode_chunks = -(-spec.max_episode_steps // execute_steps)  # the time limit, in chunks (the critic reads time)
    chunks = config.rollout_chunks or episode_chunks  # default: one whole episode

    # 3. the critic and one optimiser with two groups (critic at critic_lr_mult x the actor's lr);
    #    actor: noise freezes the expert too and trains a latent-noise actor instead (unified_vla/rl/noise_actor.py)
    value_head = value_head_for(model, config.value_hidden).to(device)  # mean VLM state + time + proprio state
    broadcast_parameters(value_head, ctx)
    noise_actor = None
    if config.actor == "noise":
        model.requires_grad_(False)
        noise_actor = noise_actor_for(model, config.noise_actor_hidden, config.noise_actor_init_std).to(device)
        broadcast_parameters(noise_actor, ctx)
        policy.noise_actor = noise_actor  # the evaluations below sample their noise from it too
    actor_params = list(noise_actor.parameters()) if noise_actor is not None else [
        p for p in model.parameters() if p.requires_grad]
    extra = {"value_head": value_head, **({"noise_actor": noise_actor} if noise_actor is not None else {})}
    optimizer = build_rl_optimizer(actor_params, value_head, config.lr, config.critic_lr_mult, config.weight_decay)
    scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, lambda _: 1.0)  # constant (PPO's usual)
    lineage = Lineage(stage=STAGE, preset=model.preset.name, family=model.preset.family, size=model.preset.size,
                      step=0, parent=parent, config=config.model_dump(), mixture=None,
                      normalization_stats=parent_meta.lineage.normalization_stats,
                      embodiments=parent_meta.lineage.embodiments)

    # 4. resume: weights, critic, optimiser, RNG and the rollout episode counter
    start, episode, evaluations, history = 0, 0, [], []
    if resume:
        meta, rng = load_checkpoint(run_dir, model, optimizer, scheduler, extra=extra)
        set_rng_state(rng)
        start, episode = meta.step, meta.trainer_state["episode"]
        evaluations, history = meta.trainer_state["evaluations"], meta.trainer_state["history"]
    logger = MetricsLogger(run_dir, enabled=ctx.is_main,
                           resume_step=start if resume else None)  # drops the rows logged past the checkpoint
    kill_after = int(os.environ.get(FAULT_KILL_ENV, "-1"))

    def evaluate_now(iteration: int) -> dict:
        model.eval()
        summary = evaluate(policy, config.env, config.eval_episodes, dataset=dataset, split=config.split,
                           num_envs=config.eval_num_envs, execute_steps=execute_steps, progress=False)
        row = {"iteration": iteration, "env_chunks": iteration * chunks * config.num_envs * ctx.world_size,
               "wall_s": wall_offset + time.perf_counter() - started,
               **{k: summary[k] for k in ("episodes", "successes", "success_rate", "ci95")}}
        (run_dir / "evaluations").mkdir(exist_ok=True)
        (run_dir / "evaluations" / f"iteration_{iteration:05d}.json").write_text(json.dumps(summary, indent=2))
        return row

    # 5. the envs: async (one process each for MuJoCo / libsumo); one step executes one chunk
    mode = "async" if spec.vector_mode == "async" else "sync"
    envs = make_vector_env(config.env, config.num_envs, mode=mode, chunk_size=execute_steps, split=config.split,
                           progress_reward=config.progress_reward, progress_gamma=config.gamma)  # potential-based
    bar = _progress(start, config.iterations) if progress and ctx.is_main else None
    started, wall_offset = time.perf_counter(), (history[-1]["wall_s"] if history else 0.0)  # wall-clock of the run
    try:
        if start == 0 and not evaluations and ctx.is_main:  # the SFT start, on the same evaluation seeds
            evaluations.append(evaluate_now(0))
            logger.log(0, {"eval_success": evaluations[-1]["success_rate"]})
        for iteration in range(start, config.iterations):
            generator = torch.Generator().manual_seed(config.seed * 1_000_003 + iteration + ctx.rank * RANK_SEED_STRIDE)
            tick = time.perf_counter()
            # 6. rollout: chunks x envs decisions with one stochastic denoising step each
            model.eval()
            buffer, last_value, episode = collect_rollout(
                policy, value_head, envs, embodiment=body.name, dataset=dataset, chunks=chunks,
                execute_steps=execute_steps, noise_level=config.noise_level, sde_steps=config.sde_steps,
                num_steps=num_steps, generator=generator, first_episode=episode, config_seed=config.seed,
                group_size=config.group_size, shared_noise=config.shared_noise, noise_actor=noise_actor,
                episode_chunks=episode_chunks, sde_kind=config.sde_kind, rank=ctx.rank, world_size=ctx.world_size)
            episode = int(all_reduce(torch.tensor(episode), ctx, "max"))  # past every rank's episodes
            rollout_s = time.perf_counter() - tick
            # 7. advantages: chunk-level GAE over [T, N], bootstrapped from the last observation's value
            #    (group_size > 1: each first episode's return minus its layout group's mean, no critic)
            rewards, values, dones = buffer.stacked("rewards"), buffer.stacked("values"), buffer.stacked("dones")
            advantages, returns = gae(rewards, values, dones, last_value, config.gamma, config.gae_lambda)
            rows = buffer.flatten(model.frozen_layout())
            advantages, returns = advantages.reshape(-1), returns.reshape(-1)  # [T * N] step-major, as rows
            if config.group_size > 1:
                keep = buffer.stacked("in_first").reshape(-1)  # only first episodes are grouped
                advantages = group_advantages(buffer.first_returns, config.group_size).repeat(len(buffer.rewards))[keep]
                returns = returns[keep]
                rows = {k: (select_rows(v, keep) if k == "frozen" else v[keep]) for k, v in rows.items()}
            # 8. the PPO update (the actor waits while the critic warms up)
            model.train(noise_actor is None)  # actor: noise runs no expert in the update
            update = ppo_update(model, value_head, optimizer, rows, advantages, returns,
                                config=config, num_steps=num_steps, generator=generator,
                                train_actor=iteration >= config.value_warmup_iterations, noise_actor=noise_actor,
                                ctx=ctx)
            done_iterations = iteration + 1
            row = {**_rollout_stats(buffer.episodes, ctx),  # over every rank's episodes
                   "rollout_s": rollout_s, "update_s": time.perf_counter() - tick - rollout_s,
                   "wall_s": wall_offset + time.perf_counter() - started,
                   **update}
            # 9. closed-loop evaluation every eval_every iterations (and at the end)
            if (done_iterations % config.eval_every == 0 or done_iterations == config.iterations) and ctx.is_main:
                evaluations.append(evaluate_now(done_iterations))
                row["eval_success"] = evaluations[-1]["success_rate"]
            logger.log(done_iterations, row)
            history.append({"iteration": done_iterations, **row})
            if bar is not None:
                bar[0].update(bar[1], advance=1, success=row["rollout_success"], ret=row["rollout_return"],
                              kl=update.get("approx_kl", float("nan")),
                              evals=evaluations[-1]["success_rate"] if evaluations else float("nan"))
            # 10. checkpoint: the full model (loadable by uvla eval), the value head beside it
            # (rank 0 alone: every rank holds the same weights and optimiser state, the gradients being summed)
            if (done_iterations % config.save_every == 0 or done_iterations == config.iterations) and ctx.is_main:
                checkpoints.save(done_iterations, model, optimizer, scheduler, lineage,
                                 trainer_state={"episode": episode, "evaluations": evaluations, "history": history,
                                                "loss": update.get("value_loss", float("nan"))},
                                 rng=rng_state(), extra=extra)
                if done_iterations == kill_after:
                    os.kill(os.getpid(), signal.SIGKILL)
    finally:
        if bar is not None:
            bar[0].stop()
        envs.close()
        logger.close()
    if ctx.is_main:
        (run_dir / "evaluations.json").write_text(json.dumps(evaluations, indent=2))
    shutdown(ctx)  # the others wait here for rank 0's last checkpoint and evaluation
    latest = checkpoints.latest()
    return RLResult(run_dir=run_dir, step=config.iterations,
                    final_loss=history[-1].get("value_loss", float("nan")) if history else float("nan"),
                    checkpoint=latest if latest is not None else run_dir, history=history, evaluations=evaluations)


def _rollout_stats(finished: list[dict], ctx) -> dict:
    """The iteration's rollout success (first episodes: an unbiased sample of the policy; later ones that finished are
    the quick ones), mean return and episode count, over every rank's finished episodes; and where the first episodes
    ended, for envs that report a distance to their goal (failures that end near it are near-misses)."""
    from unified_vla.training.distributed import all_reduce

    firsts = [e for e in finished if e["first"]]
    has_distance = float(bool(finished) and "distance" in finished[0])
    sums = all_reduce(torch.tensor([
        sum(e["success"] for e in firsts), len(firsts), sum(e["return"] for e in finished), len(finished),
        sum(e.get("distance", 0.0) for e in firsts), has_distance], dtype=torch.float64), ctx, "sum").tolist()

    def mean(total: float, count: float) -> float:
        return total / count if count else float("nan")

    return {"rollout_success": mean(sums[0], sums[1]), "rollout_return": mean(sums[2], sums[3]), "episodes": int(sums[3]),
            **({"rollout_distance": mean(sums[4], sums[1])} if sums[5] else {})}


def _progress(start: int, total: int):
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    bar = Progress(
        TextColumn("[bold]rl[/]"), BarColumn(), MofNCompleteColumn(),
        TextColumn("success {task.fields[success]:.2f}"), TextColumn("return {task.fields[ret]:.2f}"),
        TextColumn("kl {task.fields[kl]:.4f}"), TextColumn("eval {task.fields[evals]:.2f}"),
        TimeRemainingColumn(), transient=False,
    )
    task = bar.add_task("rl", total=total, completed=start, success=float("nan"), ret=float("nan"),
                        kl=float("nan"), evals=float("nan"))
    bar.start()
    return bar, task


if __name__ == "__main__":
    from unified_vla.cli.stage import run_script

    run_script(STAGE)
