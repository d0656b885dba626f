"""Training machinery on a toy model: schedule, optimiser groups, EMA, checkpoints, resume, lineage, DDP."""

from __future__ import annotations

import math
import pickle
import socket

import pytest
import torch
from torch import nn
from toy_training import ToyBatches, ToyModel

from unified_vla.errors import ConfigError
from unified_vla.training.checkpoint import CheckpointManager, load_checkpoint, parent_record, resolve_checkpoint
from unified_vla.training.ema import EMA
from unified_vla.training.lineage import Lineage, check_init
from unified_vla.training.optim import build_optimizer, build_scheduler, warmup_cosine
from unified_vla.training.seeding import rng_state, seed_everything, set_rng_state


class Toy(nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.net = nn.Sequential(nn.Linear(6, 16), nn.LayerNorm(16), nn.GELU(), nn.Dropout(0.1), nn.Linear(16, 3))

    def forward(self, x):
        return self.net(x)


def _lineage(stage="t2a", preset="qwen-vla-tiny") -> Lineage:
    return Lineage(stage=stage, preset=preset, family=preset.rsplit("-", 1)[0], size="tiny", step=0,
                   parent=None, config={"lr": 1e-3}, mixture=None, normalization_stats={})


def _train(model, optimizer, scheduler, steps: int) -> list[float]:
    """A few steps whose batches and dropout masks come from the global torch RNG."""
    losses = []
    for _ in range(steps):
        x = torch.randn(8, 6)
        loss = (model(x) - x[:, :3]).pow(2).mean()
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        optimizer.step()
        scheduler.step()
        losses.append(loss.item())
    return losses


def _fresh(seed=0):
    torch.manual_seed(seed)
    model = Toy()
    optimizer = build_optimizer(model, lr=1e-2)
    scheduler = build_scheduler(optimizer, warmup_steps=2, total_steps=10)
    return model, optimizer, scheduler


def test_warmup_cosine_schedule():
    assert warmup_cosine(0, 4, 20) == pytest.approx(0.25)
    assert warmup_cosine(3, 4, 20) == pytest.approx(1.0)
    assert warmup_cosine(4, 4, 20) == pytest.approx(1.0)
    assert warmup_cosine(12, 4, 20, min_lr_ratio=0.1) == pytest.approx(0.1 + 0.9 * 0.5)
    assert warmup_cosine(20, 4, 20, min_lr_ratio=0.1) == pytest.approx(0.1)
    assert warmup_cosine(99, 4, 20, min_lr_ratio=0.1) == pytest.approx(0.1)
    values = [warmup_cosine(s, 4, 20) for s in range(4, 21)]
    assert all(a >= b for a, b in zip(values, values[1:])), "cosine decay is monotone"
    model, optimizer, scheduler = _fresh()
    lrs = []
    for _ in range(3):
        lrs.append(optimizer.param_groups[0]["lr"])
        optimizer.step()
        scheduler.step()
    assert lrs == pytest.approx([5e-3, 1e-2, 1e-2 * warmup_cosine(2, 2, 10)])


def test_optimizer_groups_skip_frozen_and_decay_only_matrices():
    model = Toy()
    model.net[0].requires_grad_(False)
    optimizer = build_optimizer(model, lr=1e-3, weight_decay=0.1)
    decay, no_decay = optimizer.param_groups
    assert decay["weight_decay"] == 0.1 and no_decay["weight_decay"] == 0.0
    assert all(p.ndim >= 2 for p in decay["params"]) and all(p.ndim < 2 for p in no_decay["params"])
    in_groups = {id(p) for g in optimizer.param_groups for p in g["params"]}
    assert id(model.net[0].weight) not in in_groups and id(model.net[4].weight) in in_groups
    model.requires_grad_(False)
    with pytest.raises(ConfigError, match="nothing to train"):
        build_optimizer(model, lr=1e-3)
    with pytest.raises(ConfigError) as err:
        build_optimizer(Toy(), lr=0)
    assert err.value.field == "lr"


def test_ema_follows_the_formula():
    model = Toy()
    ema = EMA(model, decay=0.9)
    start = {n: p.detach().clone() for n, p in model.named_parameters()}
    with torch.no_grad():
        for p in model.parameters():
            p.add_(1.0)
    ema.update(model)
    for name, value in ema.shadow.items():
        torch.testing.assert_close(value, 0.9 * start[name] + 0.1 * (start[name] + 1.0))
    target = Toy()
    ema.copy_to(target)
    torch.testing.assert_close(dict(target.named_parameters())["net.0.weight"].detach(), ema.shadow["net.0.weight"])


def test_checkpoint_round_trip_is_exact(tmp_path):
    model, optimizer, scheduler = _fresh()
    _train(model, optimizer, scheduler, 3)
    ema = EMA(model)
    manager = CheckpointManager(tmp_path)
    path = manager.save(3, model, optimizer, scheduler, _lineage(), trainer_state={"sampler": {"position": 24}},
                        rng=rng_state(), ema=ema)
    assert path.name == "step_00000003" and manager.latest() == path
    model2, optimizer2, scheduler2 = _fresh(seed=1)
    ema2 = EMA(model2)
    meta, rng = load_checkpoint(tmp_path, model2, optimizer2, scheduler2, ema=ema2)
    assert meta.step == 3 and meta.trainer_state["sampler"] == {"position": 24}
    assert meta.lineage.stage == "t2a" and meta.lineage.step == 3
    for a, b in zip(model.state_dict().values(), model2.state_dict().values()):
        assert torch.equal(a, b)
    assert scheduler2.last_epoch == scheduler.last_epoch
    assert torch.equal(optimizer2.state_dict()["state"][0]["exp_avg"], optimizer.state_dict()["state"][0]["exp_avg"])
    assert torch.equal(ema2.shadow["net.0.weight"], ema.shadow["net.0.weight"])
    assert "torch" in rng


def test_incomplete_checkpoints_are_ignored_and_old_ones_pruned(tmp_path):
    model, optimizer, scheduler = _fresh()
    manager = CheckpointManager(tmp_path, keep_last=2)
    for step in (1, 2, 3):
        manager.save(step, model, optimizer, scheduler, _lineage())
    assert [p.name for p in manager.complete()] == ["step_00000002", "step_00000003"]
    # a run killed mid-write leaves a .tmp folder, or a step folder without its lineage
    (manager.folder / ".tmp-step_00000004-999").mkdir()
    partial = manager.folder / "step_00000005"
    partial.mkdir()
    (partial / "model.safetensors").write_bytes(b"")
    assert manager.latest().name == "step_00000003"
    assert resolve_checkpoint(tmp_path).name == "step_00000003"
    manager.save(6, model, optimizer, scheduler, _lineage())
    assert not list(manager.folder.glob(".tmp-*")), "stale temporary folders are cleaned at the next save"
    with pytest.raises(ConfigError, match="no complete checkpoint"):
        resolve_checkpoint(tmp_path / "elsewhere")


def test_resume_is_bit_identical(tmp_path):
    seed_everything(7)
    model, optimizer, scheduler = _fresh()
    straight = _train(model, optimizer, scheduler, 4)

    seed_everything(7)
    model_a, optimizer_a, scheduler_a = _fresh()
    first = _train(model_a, optimizer_a, scheduler_a, 2)
    CheckpointManager(tmp_path).save(2, model_a, optimizer_a, scheduler_a, _lineage(), rng=rng_state())
    del model_a, optimizer_a, scheduler_a
    torch.manual_seed(12345)  # a new process would start from another RNG state
    model_b, optimizer_b, scheduler_b = _fresh(seed=99)
    _, rng = load_checkpoint(tmp_path, model_b, optimizer_b, scheduler_b)
    set_rng_state(rng)
    second = _train(model_b, optimizer_b, scheduler_b, 2)

    assert first + second == straight
    for a, b in zip(model.state_dict().values(), model_b.state_dict().values()):
        assert torch.equal(a, b)
    for a, b in zip(optimizer.state_dict()["state"].values(), optimizer_b.state_dict()["state"].values()):
        assert all(torch.equal(a[k], b[k]) for k in ("exp_avg", "exp_avg_sq", "step"))


def test_loading_never_unpickles_arbitrary_objects(tmp_path):
    model, optimizer, scheduler = _fresh()
    path = CheckpointManager(tmp_path).save(1, model, optimizer, scheduler, _lineage())
    torch.save({"optimizer": optimizer.state_dict(), "scheduler": scheduler.state_dict(), "rng": {"x": Toy()}},
               path / "training_state.pt")
    with pytest.raises(pickle.UnpicklingError):
        load_checkpoint(path)


def test_lineage_rules(tmp_path):
    check_init(_lineage("t2a"), "runs/t2a", "cpt", "qwen-vla-tiny")
    check_init(_lineage("cpt"), "runs/cpt", "sft", "qwen-vla-tiny")
    check_init(_lineage("sft"), "runs/sft", "rl", "qwen-vla-tiny")
    check_init(_lineage("sft"), "runs/sft", "sft", "qwen-vla-tiny")  # more SFT (make results-rl's control)
    with pytest.raises(ConfigError) as err:
        check_init(_lineage("sft"), "runs/sft", "cpt", "qwen-vla-tiny")
    assert err.value.field == "--init" and "'sft' checkpoint" in str(err.value) and "t2a" in str(err.value)
    with pytest.raises(ConfigError) as err:
        check_init(_lineage("t2a", preset="pi0-tiny"), "runs/pi0", "cpt", "qwen-vla-tiny")
    assert "pi0-tiny" in str(err.value)
    with pytest.raises(ConfigError, match="starts from scratch"):
        check_init(_lineage("t2a"), "runs/t2a", "t2a", "qwen-vla-tiny")
    model, optimizer, scheduler = _fresh()
    CheckpointManager(tmp_path).save(5, model, optimizer, scheduler, _lineage("cpt"))
    record = parent_record(tmp_path)
    assert record["stage"] == "cpt" and record["step"] == 5 and len(record["sha256"]) == 64


# ---- DDP / FSDP2: 2 gloo processes at B/2 each == 1 process at B --------------------------------------


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def _ddp_worker(rank: int, world_size: int, port: int, strategy: str, queue) -> None:
    import os

    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port), RANK=str(rank),
                      WORLD_SIZE=str(world_size), LOCAL_RANK=str(rank))
    from unified_vla.training.distributed import all_reduce_mean, init_distributed, shutdown, wrap_model

    ctx = init_distributed()
    torch.manual_seed(0)
    model = nn.Sequential(nn.Linear(6, 16), nn.Tanh(), nn.Linear(16, 3))
    ddp = wrap_model(model, ctx, strategy)
    optimizer = torch.optim.SGD(ddp.parameters(), lr=0.1)
    x = torch.randn(8, 6, generator=torch.Generator().manual_seed(1))  # one fixed batch of B = 8
    losses = []
    for _ in range(3):
        local = x.chunk(world_size)[rank]
        loss = (ddp(local) - local[:, :3]).pow(2).mean()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        losses.append(all_reduce_mean(loss, ctx).item())
    if ctx.is_main:
        queue.put(losses)
    shutdown(ctx)


def _single_process_losses() -> list[float]:
    torch.manual_seed(0)
    model = nn.Sequential(nn.Linear(6, 16), nn.Tanh(), nn.Linear(16, 3))
    optimizer = torch.optim.SGD(model.parameters(), lr=0.1)
    x = torch.randn(8, 6, generator=torch.Generator().manual_seed(1))
    losses = []
    for _ in range(3):
        loss = (model(x) - x[:, :3]).pow(2).mean()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        losses.append(loss.item())
    return losses


@pytest.mark.parametrize("strategy", ["ddp", "fsdp2"])
def test_two_gloo_processes_match_one_process(strategy):
    """DDP (tiny/small sizes) and FSDP2 (full sizes) both reproduce one process at batch B."""
    import torch.multiprocessing as mp

    ctx = mp.get_context("spawn")
    queue = ctx.SimpleQueue()
    mp.start_processes(_ddp_worker, args=(2, _free_port(), strategy, queue), nprocs=2, start_method="spawn", join=True)
    distributed = queue.get()
    single = _single_process_losses()
    assert len(distributed) == 3
    for a, b in zip(distributed, single):
        assert math.isclose(a, b, rel_tol=0, abs_tol=1e-5), (distributed, single)
    assert single[-1] < single[0], "the toy problem must actually train"


def test_resume_refuses_a_changed_config_and_names_the_fields(tmp_path):
    """``--resume`` with another lr or batch size would continue a different run from this one's
    optimiser state: refused, naming exactly the fields that changed; the same config resumes."""
    from unified_vla.training.config import shipped_stage_config
    from unified_vla.training.distributed import DistContext
    from unified_vla.training.run import prepare_run_dir

    config = shipped_stage_config("t2a", "qwen-vla-tiny", {"steps": 40})
    out = tmp_path / "run"
    assert prepare_run_dir(out, config, resume=False, ctx=DistContext()) == out
    with pytest.raises(ConfigError, match="no complete checkpoint"):
        prepare_run_dir(out, config, resume=True, ctx=DistContext())
    model, optimizer, scheduler = _fresh()
    CheckpointManager(out).save(2, model, optimizer, scheduler, _lineage())
    assert prepare_run_dir(out, shipped_stage_config("t2a", "qwen-vla-tiny", {"steps": 40}), resume=True, ctx=DistContext()) == out
    changed = shipped_stage_config("t2a", "qwen-vla-tiny", {"steps": 40, "lr": 0.5, "batch_size": 3})
    with pytest.raises(ConfigError, match="resume with the same config") as err:
        prepare_run_dir(out, changed, resume=True, ctx=DistContext())
    assert err.value.field == "--resume" and err.value.value == ["batch_size", "lr"]
    with pytest.raises(ConfigError, match="already holds a run"):  # and a fresh start never overwrites it
        prepare_run_dir(out, config, resume=False, ctx=DistContext())


# ---- the time limit (StageConfig.max_seconds) on a toy model, the loop's clock stepped by the test --------------


def _limited_config(**changes):
    from unified_vla.training.config import validate_stage_config

    data = {"stage": "t2a", "preset": "qwen-vla-tiny", "mixture": "unused.yaml", "steps": 10, "batch_size": 4,
            "lr": 1e-2, "warmup_steps": 2, "log_every": 5, "save_every": 3, "keep_last": 5, **changes}
    return validate_stage_config(data, source="test")


def _run_limited(run_dir, config, resume=False):
    from unified_vla.training.distributed import DistContext
    from unified_vla.training.run import train_supervised

    model, lineage = ToyModel(), _lineage()
    lineage.config = config.model_dump()  # as Lineage.for_run records it
    run_dir.mkdir(parents=True, exist_ok=True)
    result = train_supervised(stage="t2a", config=config, run_dir=run_dir, model=model, wrapped=model,
                              batches=ToyBatches(), to_model_batch=lambda b: b, lineage=lineage, ctx=DistContext(),
                              resume=resume, progress=False)
    return result, model


@pytest.fixture
def stepped_clock(monkeypatch):
    """The loop's clock advances 1 s per reading: it reads it once before the first step and once per step, so a
    run with max_seconds 3.5 stops after step 4 whatever the machine's speed."""
    from unified_vla.training import run

    readings = iter(range(10_000))
    monkeypatch.setattr(run, "_clock", lambda: float(next(readings)))


def test_the_time_limit_stops_at_a_complete_checkpoint_and_records_the_step(tmp_path, stepped_clock, capsys):
    from unified_vla.training.checkpoint import list_checkpoints
    from unified_vla.training.metrics import read_metrics

    result, model = _run_limited(tmp_path, _limited_config(max_seconds=3.5))
    assert (result.step, result.stopped_at_time_limit, result.train_seconds) == (4, True, 4.0)
    assert [p.name for p in list_checkpoints(tmp_path)] == ["step_00000003", "step_00000004"]
    assert result.checkpoint.name == "step_00000004"
    assert "stopped at the time limit (max_seconds 3.5, 4.0 s trained) at step 4 of 10" in capsys.readouterr().out
    loaded = ToyModel()
    meta, _ = load_checkpoint(tmp_path, loaded)  # complete and loadable: the weights at the stop
    assert meta.step == 4 and meta.trainer_state["stopped_at_time_limit"] is True
    assert meta.trainer_state["train_seconds"] == 4.0 and meta.lineage.config["max_seconds"] == 3.5
    assert all(torch.equal(a, b) for a, b in zip(model.state_dict().values(), loaded.state_dict().values()))
    rows = read_metrics(tmp_path)
    assert rows[-1]["step"] == 4 and rows[-1]["stopped_at_time_limit"] is True
    # the schedule is the one of steps = 10, truncated: step 4's lr is warmup-cosine's at 3 of 10, not of 4
    assert rows[-1]["lr"] == pytest.approx(1e-2 * warmup_cosine(3, 2, 10))
    assert "stopped_at_time_limit" not in load_checkpoint(list_checkpoints(tmp_path)[0])[0].trainer_state


def test_resuming_a_time_limited_run(tmp_path, stepped_clock, capsys):
    """The limit counts the run's training over its resumes: resumed as it was, a run that reached it trains no
    step; resumed with the limit lifted (the one field --resume may change) it goes on toward steps, on the very
    trajectory of a run that never had a limit."""
    from unified_vla.training.distributed import DistContext
    from unified_vla.training.run import prepare_run_dir, release_run_dir

    straight, straight_model = _run_limited(tmp_path / "straight", _limited_config())
    assert (straight.step, straight.stopped_at_time_limit) == (10, False)

    out = tmp_path / "limited"
    limited = _limited_config(max_seconds=3.5)
    prepare_run_dir(out, limited, resume=False, ctx=DistContext())
    _run_limited(out, limited)
    release_run_dir(out)
    capsys.readouterr()
    again, _ = _run_limited(out, limited, resume=True)
    assert (again.step, again.stopped_at_time_limit, again.checkpoint.name) == (4, True, "step_00000004")
    assert "before this resume" in capsys.readouterr().out and math.isfinite(again.final_loss)

    longer = _limited_config(max_seconds=7.5)  # 4 s spent: 4 more steps in this process
    with pytest.raises(ConfigError, match="resume with the same config") as err:
        prepare_run_dir(out, _limited_config(max_seconds=7.5, lr=0.5), resume=True, ctx=DistContext())
    assert err.value.value == ["lr"]
    prepare_run_dir(out, longer, resume=True, ctx=DistContext())
    release_run_dir(out)
    assert "max_seconds: 7.5" in (out / "config.yaml").read_text()  # the saved config holds the limit in force
    resumed, _ = _run_limited(out, longer, resume=True)
    assert (resumed.step, resumed.stopped_at_time_limit, resumed.train_seconds) == (8, True, 8.0)
    unlimited = _limited_config()
    prepare_run_dir(out, unlimited, resume=True, ctx=DistContext())
    release_run_dir(out)
    final, model = _run_limited(out, unlimited, resume=True)
    assert (final.step, final.stopped_at_time_limit) == (10, False)
    assert final.final_loss == straight.final_loss
    assert all(torch.equal(a, b) for a, b in zip(model.state_dict().values(), straight_model.state_dict().values()))
