"""Where a PPO iteration of the RL stage spends its time. Prints JSON.

Splits one iteration (``num_envs`` x ``rollout_chunks`` decisions, then ``epochs`` over
minibatches) into: the rollout's policy time (VLM + SDE sampler) vs env time; rebuilding the
expert's context from the stored frozen VLM states (what every PPO minibatch does) vs recomputing
it from the raw batch (what it would cost without the stored contexts); the log-prob
recomputation alone (forward); and the whole update (forward + backward + step). Ratios are
measured in the same run. Random-init weights with the expert perturbed (a fresh adaLN-Zero
expert outputs 0 and would understate nothing, but it is not a policy).

``nproc``: samples (executed chunks) per second of whole iterations (rollout + GAE + PPO update) with the same
``--num-envs`` in total run by 1 process and split over 2 (``uvla stage rl --nproc 2`` at half the envs each:
gloo, the update's gradients summed), each process on ``--threads`` threads, each count in freshly spawned
processes; ``speedup`` is the 2-process rate over the 1-process one.

    .venv/bin/python bench/rl.py                                  # qwen-vla-tiny, MobileNav, 4 envs
    .venv/bin/python bench/rl.py --preset pi0-tiny --num-envs 2 --chunks 4
    .venv/bin/python bench/rl.py --nproc 1,2,4 --num-envs 8       # the process counts to time (--nproc 0: none)
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import torch


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="qwen-vla-tiny")
    parser.add_argument("--env", default="uvla/MobileNav-v0")
    parser.add_argument("--num-envs", type=int, default=4)
    parser.add_argument("--chunks", type=int, default=8, help="rollout chunks per env")
    parser.add_argument("--epochs", type=int, default=4)
    parser.add_argument("--minibatch", type=int, default=32)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--nproc", default="1,2", help="process counts to time whole iterations with (0: skip)")
    parser.add_argument("--iterations", type=int, default=2, help="timed iterations per process count (after 1 warm-up)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)

    import unified_vla.rl.rollout as rollout
    from unified_vla.envs.vector import make_vector_env
    from unified_vla.rl.ppo import gae
    from unified_vla.rl.update import new_log_prob_and_value, ppo_update

    model, spec, body, policy, value_head, optimizer, steps, num_steps = _bench_policy(args)

    # the rollout, with the policy's share timed inside it
    policy_time, batches = [0.0], []
    real_act = rollout.act

    def timed_act(policy_, value_head_, observations, *rest, **options):
        tick = time.perf_counter()
        out = real_act(policy_, value_head_, observations, *rest, **options)
        policy_time[0] += time.perf_counter() - tick
        batches.append(policy_.model_batch(observations)[0])
        return out

    rollout.act = timed_act
    envs = make_vector_env(args.env, args.num_envs, mode="async" if spec.vector_mode == "async" else "sync",
                           chunk_size=steps)
    try:
        collect = dict(embodiment=body.name, dataset="bench", chunks=args.chunks, execute_steps=steps, noise_level=0.5,
                       sde_steps="one", num_steps=num_steps, first_episode=0, config_seed=0)
        rollout.collect_rollout(policy, value_head, envs, generator=torch.Generator().manual_seed(1), **collect)  # warm-up
        policy_time[0], batches = 0.0, []
        tick = time.perf_counter()
        buffer, last_value, _ = rollout.collect_rollout(policy, value_head, envs, generator=torch.Generator().manual_seed(2),
                                                        **collect)
        rollout_s = time.perf_counter() - tick
        policy_s = policy_time[0]
    finally:
        rollout.act = real_act
        envs.close()

    rows = buffer.flatten(model.frozen_layout())
    total = rows["log_prob"].shape[0]
    index = torch.arange(min(args.minibatch, total))
    first = batches[0]
    with torch.no_grad():  # one minibatch's context: rebuilt from the stored VLM states vs from the raw batch
        reuse_s = _time(lambda: model.context_from_frozen(rollout.select_rows(rows["frozen"], torch.arange(args.num_envs))))
        recompute_s = _time(lambda: model.prepare_context(first))
        logprob_s = _time(lambda: new_log_prob_and_value(model, value_head, rows, index, num_steps, 0.5))
    advantages, returns = gae(buffer.stacked("rewards"), buffer.stacked("values"), buffer.stacked("dones"), last_value,
                              0.99, 0.95)
    config = SimpleNamespace(epochs=args.epochs, minibatch_size=args.minibatch, noise_level=0.5, normalize_advantages=True,
                             clip_eps=0.2, value_clip_eps=0.2, value_coef=0.5, grad_clip=1.0, target_kl=None)
    model.train()
    tick = time.perf_counter()
    ppo_update(model, value_head, optimizer, rows, advantages.reshape(-1), returns.reshape(-1), config=config,
               num_steps=num_steps, generator=torch.Generator().manual_seed(3))
    update_s = time.perf_counter() - tick
    print(json.dumps({
        "bench": "rl", "preset": args.preset, "env": args.env, "num_envs": args.num_envs, "chunks_per_env": args.chunks,
        "decisions": total, "epochs": args.epochs, "minibatch": args.minibatch, "threads": args.threads,
        "cpu": platform.processor() or platform.machine(), "cpus": os.cpu_count(),
        "iteration_s": round(rollout_s + update_s, 3),
        "rollout_s": round(rollout_s, 3), "rollout_policy_s": round(policy_s, 3), "rollout_env_s": round(rollout_s - policy_s, 3),
        "update_s": round(update_s, 3),
        "context_per_decision_batch_ms": {"reuse_stored": round(reuse_s * 1e3, 2), "recompute_from_batch": round(recompute_s * 1e3, 2),
                                          "recompute_over_reuse": round(recompute_s / reuse_s, 2)},
        "logprob_recompute_forward_ms_per_minibatch": round(logprob_s * 1e3, 2),
        **_nproc_scaling(args),
    }, indent=2))


def _nproc_scaling(args) -> dict:
    """``{"nproc": {count: rates}, "speedup"}``: each process count's iterations timed in freshly spawned processes."""
    counts = [int(c) for c in str(args.nproc).split(",") if int(c) > 0]
    if not counts:
        return {}
    import socket
    import tempfile

    import torch.multiprocessing as mp

    results = {}
    with tempfile.TemporaryDirectory() as folder:
        for count in counts:
            if args.num_envs % count:
                results[str(count)] = {"skipped": f"--num-envs {args.num_envs} does not split over {count} processes"}
                continue
            with socket.socket() as sock:
                sock.bind(("127.0.0.1", 0))
                port = sock.getsockname()[1]
            mp.start_processes(_scaling_worker, args=(count, port, vars(args), folder), nprocs=count,
                               start_method="spawn", join=True)
            results[str(count)] = json.loads(Path(folder, "times.json").read_text())
    out = {"nproc": results}
    if all("samples_per_s" in results.get(c, {}) for c in ("1", "2")):
        out["speedup_2_over_1"] = round(results["2"]["samples_per_s"] / results["1"]["samples_per_s"], 2)
    return out


def _scaling_worker(rank: int, world_size: int, port: int, options: dict, folder: str) -> None:
    """One rank of ``world_size``: ``num_envs / world_size`` envs, a warm-up iteration, then the timed ones; rank 0
    writes the slowest rank's times."""
    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port), RANK=str(rank), WORLD_SIZE=str(world_size),
                      LOCAL_RANK=str(rank))
    args = SimpleNamespace(**options)
    torch.set_num_threads(args.threads)
    from unified_vla.envs.vector import make_vector_env
    from unified_vla.rl.ppo import gae
    from unified_vla.rl.rollout import collect_rollout
    from unified_vla.rl.update import ppo_update
    from unified_vla.training.distributed import all_reduce, init_distributed, shutdown

    ctx = init_distributed("gloo")
    torch.manual_seed(0)  # the same weights on every rank
    model, spec, body, policy, value_head, optimizer, steps, num_steps = _bench_policy(args)
    config = SimpleNamespace(epochs=args.epochs, minibatch_size=args.minibatch, noise_level=0.5, normalize_advantages=True,
                             clip_eps=0.2, value_clip_eps=None, value_coef=0.5, grad_clip=1.0, target_kl=None)
    envs = make_vector_env(args.env, args.num_envs // world_size, mode="async" if spec.vector_mode == "async" else "sync",
                           chunk_size=steps)
    times = []
    try:
        episode = 0
        for iteration in range(1 + args.iterations):
            generator = torch.Generator().manual_seed(iteration + rank * 2**52)
            all_reduce(torch.zeros(1), ctx)  # start together
            tick = time.perf_counter()
            model.eval()
            buffer, last_value, episode = collect_rollout(
                policy, value_head, envs, embodiment=body.name, dataset="bench", chunks=args.chunks, execute_steps=steps,
                noise_level=0.5, sde_steps="one", num_steps=num_steps, generator=generator, first_episode=episode,
                config_seed=0, rank=ctx.rank, world_size=ctx.world_size)
            episode = int(all_reduce(torch.tensor(episode), ctx, "max"))
            rollout_s = time.perf_counter() - tick
            advantages, returns = gae(buffer.stacked("rewards"), buffer.stacked("values"), buffer.stacked("dones"),
                                      last_value, 0.99, 0.95)
            model.train()
            ppo_update(model, value_head, optimizer, buffer.flatten(model.frozen_layout()), advantages.reshape(-1),
                       returns.reshape(-1), config=config, num_steps=num_steps, generator=generator, ctx=ctx)
            iteration_s = time.perf_counter() - tick
            if iteration:  # the first one warms up
                times.append(all_reduce(torch.tensor([rollout_s, iteration_s - rollout_s, iteration_s]), ctx, "max"))
    finally:
        envs.close()
    if ctx.is_main:
        rollout_s, update_s, iteration_s = (float(v) for v in torch.stack(times).mean(0))
        samples = args.num_envs * args.chunks  # executed chunks an iteration, over all ranks
        Path(folder, "times.json").write_text(json.dumps({
            "processes": world_size, "envs_per_process": args.num_envs // world_size, "samples_per_iteration": samples,
            "iteration_s": round(iteration_s, 3), "rollout_s": round(rollout_s, 3), "update_s": round(update_s, 3),
            "samples_per_s": round(samples / iteration_s, 2), "rollout_samples_per_s": round(samples / rollout_s, 2),
            "update_samples_per_s": round(samples / update_s, 2)}))
    shutdown(ctx)


def _bench_policy(args):
    """The timed policy: the preset at random init with its expert nudged off the zero output (so sampled chunks
    move), stats of uniform [-1, 1] actions (the bench times the loop, not what the actions mean), its value head
    and optimiser; the same on every rank given the same torch seed."""
    from unified_vla.action_space import ChannelStats
    from unified_vla.embodiment import load_embodiment
    from unified_vla.envs.registration import suite_spec
    from unified_vla.models.modeling import build_model
    from unified_vla.policy import Policy
    from unified_vla.presets import get_preset
    from unified_vla.rl.value import ValueHead, build_rl_optimizer

    model = build_model(get_preset(args.preset))
    model.configure_stage(freeze_backbone=True, text_only=False)
    with torch.no_grad():
        for param in model.expert.parameters():
            param.add_(0.02 * torch.randn_like(param))
    spec = suite_spec(args.env)
    body = load_embodiment(spec.embodiment)
    stats = ChannelStats.from_array(np.random.default_rng(0).uniform(-1, 1, (1000, body.num_action_channels)))
    policy = Policy(model, action_stats={"bench": stats})
    value_head = ValueHead(model.vlm.config.text_config.hidden_size)
    optimizer = build_rl_optimizer([p for p in model.parameters() if p.requires_grad], value_head, 3e-5, 20.0)
    steps = spec.execute_steps(policy.processor.chunk_steps(body))
    num_steps = model.preset.flow.num_inference_steps
    return model, spec, body, policy, value_head, optimizer, steps, num_steps


def _time(fn, repeats: int = 5) -> float:
    fn()
    best = float("inf")
    for _ in range(repeats):
        tick = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - tick)
    return best


if __name__ == "__main__":
    main()
