"""Peer rows: LeRobot's own ACT and Diffusion Policy on our datasets, evaluated like ``uvla eval``.

What is LeRobot's and what is ours:

- **LeRobot's**: the policies (``ACTPolicy``, ``DiffusionPolicy``) built from their configs with
  every default kept except what the data fixes (features, chunk length, no pretrained weights,
  and the few shape constraints listed in ``make_config``); their pre/post-processors
  (``make_pre_post_processors``: normalisation, batching); their optimiser and scheduler presets
  (``config.get_optimizer_preset()`` / ``get_scheduler_preset()``, what ``lerobot-train`` builds);
  and the training step itself, ``lerobot.scripts.lerobot_train.update_policy`` (forward,
  backward, gradient clipping, optimiser and scheduler step), driven by an ``Accelerator`` on CPU
  exactly as ``lerobot-train``'s loop does.
- **Ours**: the outer loop (``lerobot-train`` has no wall-clock budget, and ``--seconds`` gives
  the peers the equal wall-clock of ``uvla compare --budget-seconds``), the dataset rows fed to it
  (``PeerFrames``), the normalisation stats (``dataset_stats``) and the adapter to our evaluator
  (``PeerPolicy``).

Three departures from a plain ``lerobot-train`` run, each for a measured reason:

1. **The chunk label is the expert's plan** (``action_plan [chunk, c]``, what ``uvla stage sft``
   trains on), not the next recorded actions: with DART noise the recorded actions along the
   noisy path depend on noise still to come (``unified_vla/data/collect.py``), so both families
   learn from the same clean labels. No label runs past an episode end, so ``action_is_pad`` is
   all False.
2. **Image stats are recomputed exactly** from the frames (per-channel mean / std / min / max of
   the [0, 1] image): LeRobot 0.4.4 writes image std ~9x too small into ``meta/stats.json`` (its
   per-episode image stats square uint8 before the float conversion, which overflows), and with
   those stats ACT was blind (a constant drive-straight policy). Action and state stats are
   numpy's over the label and state columns. ``meta/stats.json`` is never read.
3. **The instruction is dropped**: the peers read no language, which is the point of the row:
   their success is the ceiling of an instruction-blind policy (``unified_vla.baselines.blind``).

Importing LeRobot's policies needs a workaround (``import_lerobot_policies``).

Files written to ``out``: ``model/`` (LeRobot's ``save_pretrained`` of the policy and both
processors), ``train.json`` (the training record: steps, seconds, loss curve, config) and
``results-<split>.json`` per evaluated split (``uvla eval``'s results shape plus ``method``,
``steps``, ``wall_clock_s``, ``blind_baseline``...).
"""

from __future__ import annotations

import importlib.util
import json
import math
import sys
import time
import types
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from unified_vla.errors import ConfigError

PEER_POLICIES = ("act", "diffusion")
DEFAULT_BATCH_SIZE = 8  # lerobot-train's TrainPipelineConfig.batch_size
# With --seconds the step count is open; the LR schedule (Diffusion's cosine with warm-up) then runs
# over this many steps, of which a 20-minute CPU run reaches a few percent: about constant after warm-up.
SECONDS_SCHEDULE_STEPS = 100_000
DIFFUSION_CROP_RATIO = 84 / 96  # Diffusion Policy's PushT crop (84 of 96 pixels), kept as a ratio
# Diffusion Policy's defaults are sized for a GPU: its U-Net (down_dims 512/1024/2048) has 250M of the
# policy's 261M parameters, and measured here (2 shared cores, 1 torch thread, batch 8, 64x64) a step
# took ~12 s (4 s of it Adam's update): 100 steps in 20 minutes, and 100 DDPM denoising passes per
# decision at evaluation. Scaled for a CPU: a U-Net 4x narrower at every level (~16x fewer U-Net
# weights) and DDIM with 10 inference steps (LeRobot's own options; training is unchanged, DDIM
# samples the same DDPM-trained model on a subset of its timesteps).
DIFFUSION_CPU = {"down_dims": (128, 256, 512), "noise_scheduler_type": "DDIM", "num_inference_steps": 10}
PLAN_KEY = "action_plan"
ACTION_KEY = "action"
STATE_KEY = "observation.state"
IMAGE_PREFIX = "observation.images."


# ---- importing LeRobot's policies ---------------------------------------------------------------


def import_lerobot_policies() -> types.SimpleNamespace:
    """LeRobot's ACT and Diffusion classes and its training pieces, importable with our pins.

    ``lerobot/policies/__init__.py`` (0.4.4) eagerly imports every policy package, among them
    ``lerobot.policies.groot``, whose ``__init__`` imports ``groot_n1.py``; with transformers 5.27
    that module fails at import (``TypeError: non-default argument 'backbone_cfg' follows default
    argument``, a dataclass built on a transformers config class whose fields gained defaults).
    We never use GR00T, so ``lerobot.policies.groot`` is put in ``sys.modules`` as a bare package
    whose ``__path__`` is the real folder: ``configuration_groot`` (which ``policies/__init__`` and
    ``policies/factory`` import, and which imports nothing of transformers) still loads from it,
    and the package ``__init__`` that pulls in ``groot_n1`` never runs. Drop this when lerobot
    imports cleanly with the pinned transformers. (The next import failure, ``No module named
    'serial'`` from ``lerobot.motors`` via ``lerobot.configs.train``, is a dependency:
    ``pyserial`` is in pyproject.toml.)
    """
    name = "lerobot.policies.groot"
    if name not in sys.modules:
        spec = importlib.util.find_spec("lerobot")
        if spec is None or not spec.submodule_search_locations:
            raise ConfigError("lerobot", None, "is not installed; make setup installs lerobot==0.4.4 --no-deps")
        stub = types.ModuleType(name)
        stub.__path__ = [str(Path(spec.submodule_search_locations[0]) / "policies" / "groot")]
        stub.__doc__ = "stub: see unified_vla.baselines.lerobot_peers.import_lerobot_policies"
        sys.modules[name] = stub
    from lerobot.configs.types import FeatureType, PolicyFeature
    from lerobot.policies.act.configuration_act import ACTConfig
    from lerobot.policies.act.modeling_act import ACTPolicy
    from lerobot.policies.diffusion.configuration_diffusion import DiffusionConfig
    from lerobot.policies.diffusion.modeling_diffusion import DiffusionPolicy
    from lerobot.policies.factory import make_pre_post_processors
    from lerobot.scripts.lerobot_train import update_policy

    return types.SimpleNamespace(
        ACTConfig=ACTConfig, ACTPolicy=ACTPolicy, DiffusionConfig=DiffusionConfig, DiffusionPolicy=DiffusionPolicy,
        FeatureType=FeatureType, PolicyFeature=PolicyFeature, make_pre_post_processors=make_pre_post_processors,
        update_policy=update_policy,
    )


# ---- the dataset ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class DatasetLayout:
    """What the peers read from one of our datasets (``uvla collect``'s layout)."""

    root: Path
    embodiment: str
    env_id: str | None
    image_keys: tuple[str, ...]  # observation.images.<view>, in the embodiment's camera order
    image_shape: tuple[int, int, int]  # (h, w, 3) as stored
    state_width: int
    action_width: int  # the embodiment's native channels
    chunk: int  # steps of the action_plan label
    frames: int
    episodes: int
    fps: float


def read_layout(root: str | Path) -> DatasetLayout:
    """The layout of a ``uvla collect`` dataset; a ``ConfigError`` naming ``--dataset`` otherwise."""
    from unified_vla.data.writer import EMBODIMENT_INFO_KEY
    from unified_vla.embodiment import load_embodiment

    root = Path(root)
    info_path = root / "meta" / "info.json"
    if not info_path.is_file():
        raise ConfigError("--dataset", str(root), "is not a LeRobot dataset (no meta/info.json); make one with uvla collect")
    info = json.loads(info_path.read_text())
    features = info.get("features", {})
    if EMBODIMENT_INFO_KEY not in info:
        raise ConfigError("--dataset", str(root), f"meta/info.json has no '{EMBODIMENT_INFO_KEY}': not written by uvla collect")
    body = load_embodiment(info[EMBODIMENT_INFO_KEY])
    image_keys = tuple(f"{IMAGE_PREFIX}{view}" for view in body.cameras)
    missing = [key for key in (*image_keys, STATE_KEY, ACTION_KEY, PLAN_KEY) if key not in features]
    if missing:
        raise ConfigError("--dataset", str(root), f"lacks the features {', '.join(missing)} (uvla collect writes them)")
    stored = [features[key].get("dtype") for key in image_keys]
    if any(dtype != "image" for dtype in stored):
        raise ConfigError("--dataset", str(root), f"its image features are stored as {stored}; the peers read 'image' (PNG) frames")
    shapes = {tuple(features[key]["shape"]) for key in image_keys}
    if len(shapes) != 1:
        raise ConfigError("--dataset", str(root), f"its views differ in shape ({sorted(shapes)}); LeRobot's policies need one")
    plan = features[PLAN_KEY]["shape"]
    return DatasetLayout(
        root=root, embodiment=body.name, env_id=info.get("uvla_env"), image_keys=image_keys,
        image_shape=tuple(int(s) for s in shapes.pop()), state_width=int(features[STATE_KEY]["shape"][0]),
        action_width=int(features[ACTION_KEY]["shape"][0]), chunk=int(plan[0]),
        frames=int(info["total_frames"]), episodes=int(info["total_episodes"]), fps=float(info["fps"]),
    )


def _column(root: Path, key: str) -> np.ndarray:
    """A numeric column over every parquet file of the dataset, float64 ``[N, ...]``."""
    import pyarrow.parquet as pq

    parts = [np.asarray(pq.read_table(path, columns=[key]).column(key).to_pylist(), dtype=np.float64)
             for path in sorted((root / "data").rglob("*.parquet"))]
    return np.concatenate(parts)


def _iter_images(root: Path, key: str):
    """Every frame of an image feature, uint8 ``[h, w, 3]``, in table order."""
    import io

    import pyarrow.parquet as pq
    from PIL import Image

    for path in sorted((root / "data").rglob("*.parquet")):
        for cell in pq.read_table(path, columns=[key]).column(key).to_pylist():
            yield np.asarray(Image.open(io.BytesIO(cell["bytes"])).convert("RGB"))


def _vector_stats(values: np.ndarray) -> dict[str, np.ndarray]:
    """``[N, c]`` -> LeRobot's stats entry (float32 ``[c]`` each)."""
    return {name: fn(values, axis=0).astype(np.float32)
            for name, fn in (("mean", np.mean), ("std", np.std), ("min", np.min), ("max", np.max))}


def image_stats(root: str | Path, key: str) -> dict[str, np.ndarray]:
    """Exact per-channel stats of an image feature as LeRobot normalises it: the [0, 1] float image.

    Accumulated in float64 over every pixel of every frame (sum and sum of squares), so the std is
    the population std numpy gives on the stacked frames. Shapes ``[3, 1, 1]``, as LeRobot's
    ``meta/stats.json`` stores image stats (they broadcast over ``[B, 3, h, w]``).
    """
    total, total_sq, count = np.zeros(3), np.zeros(3), 0
    low, high = np.full(3, np.inf), np.full(3, -np.inf)
    for frame in _iter_images(Path(root), key):
        pixels = frame.reshape(-1, 3).astype(np.float64) / 255.0  # [h*w, 3]
        total += pixels.sum(0)
        total_sq += (pixels * pixels).sum(0)
        count += len(pixels)
        low, high = np.minimum(low, pixels.min(0)), np.maximum(high, pixels.max(0))
    if count == 0:
        raise ConfigError("--dataset", str(root), f"has no frames of {key}")
    mean = total / count
    std = np.sqrt(np.maximum(total_sq / count - mean * mean, 0.0))
    return {name: value.astype(np.float32).reshape(3, 1, 1)
            for name, value in (("mean", mean), ("std", std), ("min", low), ("max", high))}


def dataset_stats(layout: DatasetLayout) -> dict[str, dict[str, np.ndarray]]:
    """The normalisation stats the peers train and run with, in LeRobot's format (see the module doc).

    ``action``: over the labels trained on, every step of every ``action_plan`` (``[N * chunk, c]``);
    ``observation.state``: over every frame; each image feature: ``image_stats``.
    """
    plans = _column(layout.root, PLAN_KEY).reshape(-1, layout.action_width)  # [N * chunk, c]
    stats = {ACTION_KEY: _vector_stats(plans), STATE_KEY: _vector_stats(_column(layout.root, STATE_KEY))}
    for key in layout.image_keys:
        stats[key] = image_stats(layout.root, key)
    return stats


class PeerFrames:
    """Our dataset's frames as the batches LeRobot's ACT / Diffusion train on (a torch ``Dataset``).

    One item: each image feature float ``[3, h, w]`` in [0, 1] (LeRobot's own decoding),
    ``observation.state [c_s]``, ``action [chunk, c]`` = the frame's ``action_plan`` and
    ``action_is_pad [chunk]`` (all False). A policy with an observation history
    (``observation_delta_indices``, Diffusion's ``n_obs_steps``; 1 here) gets the observations with
    that time axis, ``[1, ...]``, as LeRobot's ``delta_timestamps`` would give them. The task string
    is dropped: the peers read no instruction.
    """

    def __init__(self, layout: DatasetLayout, history: bool) -> None:
        from unified_vla.data.dataset import open_local_lerobot

        self.layout, self.history = layout, history
        # the checks every reader of our datasets gets (info, files, frame count; never the hub); no delta_timestamps
        self.lerobot = open_local_lerobot(layout.root, field="--dataset")

    def __len__(self) -> int:
        return len(self.lerobot)

    def __getitem__(self, index: int) -> dict:
        import torch

        item = self.lerobot[index]
        out = {key: item[key] for key in (*self.layout.image_keys, STATE_KEY)}
        if self.history:
            out = {key: value.unsqueeze(0) for key, value in out.items()}  # [1, ...]: n_obs_steps = 1
        out[ACTION_KEY] = item[PLAN_KEY][: self.layout.chunk]  # [chunk, c]
        out["action_is_pad"] = torch.zeros(self.layout.chunk, dtype=torch.bool)
        return out


# ---- the policies ---------------------------------------------------------------------------------


def make_config(policy: str, layout: DatasetLayout, overrides: dict[str, Any] | None = None):
    """LeRobot's config of ``policy`` for this dataset: its defaults, except what the data fixes.

    Both: input features = the dataset's image views (``[3, h, w]``) and state, output = the native
    action; ``pretrained_backbone_weights=None`` (nothing is downloaded; the ResNet18 trains from
    scratch); CPU. ACT: ``chunk_size = n_action_steps =`` the label's chunk (8 for MobileNav, its
    default 100 would be past every label). Diffusion: ``horizon = n_action_steps =`` the chunk and
    ``n_obs_steps = 1`` (our evaluator shows the policy one observation per decision, every
    ``execute_steps`` env steps, so a two-frame history would not be the consecutive frames it
    trained on); ``drop_n_last_frames = 0`` (no label runs past an episode end); the crop keeps
    PushT's ratio (84/96) of the image side, as the default 84x84 crop does not fit a 64x64 image;
    and ``DIFFUSION_CPU`` (a narrower U-Net, DDIM with 10 inference steps: why there).
    ``overrides``: further config fields (the tests shrink the transformer / U-Net to run in seconds).
    """
    lr = import_lerobot_policies()
    if policy not in PEER_POLICIES:
        raise ConfigError("--policy", policy, f"allowed: {', '.join(PEER_POLICIES)}")
    h, w, _ = layout.image_shape
    inputs = {key: lr.PolicyFeature(type=lr.FeatureType.VISUAL, shape=(3, h, w)) for key in layout.image_keys}
    inputs[STATE_KEY] = lr.PolicyFeature(type=lr.FeatureType.STATE, shape=(layout.state_width,))
    outputs = {ACTION_KEY: lr.PolicyFeature(type=lr.FeatureType.ACTION, shape=(layout.action_width,))}
    common = {"input_features": inputs, "output_features": outputs, "device": "cpu", "pretrained_backbone_weights": None}
    if policy == "act":
        return lr.ACTConfig(**common, chunk_size=layout.chunk, n_action_steps=layout.chunk, **(overrides or {}))
    crop = (int(h * DIFFUSION_CROP_RATIO), int(w * DIFFUSION_CROP_RATIO))
    return lr.DiffusionConfig(**common, n_obs_steps=1, horizon=layout.chunk, n_action_steps=layout.chunk,
                              drop_n_last_frames=0, crop_shape=crop,
                              **{**DIFFUSION_CPU, **(overrides or {})})


def build_policy(policy: str, config):
    lr = import_lerobot_policies()
    return (lr.ACTPolicy if policy == "act" else lr.DiffusionPolicy)(config)


def predict_chunks(policy: str, model, preprocessor, postprocessor, batch: dict) -> np.ndarray:
    """Native action chunks ``[B, chunk, c]`` from a batch of raw observations.

    ``batch``: each image feature float ``[B, 3, h, w]`` in [0, 1] and ``observation.state [B, c_s]``.
    ACT: ``predict_action_chunk`` (its CVAE decodes from the zero latent at inference). Diffusion:
    ``generate_actions`` on the one-frame history ``[B, 1, ...]`` (what ``predict_action_chunk``
    does after stacking its observation queue; calling it directly keeps one decision one call).
    """
    import torch

    from lerobot.utils.constants import OBS_IMAGES

    with torch.no_grad():
        normalised = preprocessor(batch)
        if policy == "act":
            actions = model.predict_action_chunk(normalised)  # [B, chunk, c], normalised
        else:
            model.eval()
            obs = {STATE_KEY: normalised[STATE_KEY].unsqueeze(1)}  # [B, 1, c_s]
            obs[OBS_IMAGES] = torch.stack([normalised[key] for key in model.config.image_features], dim=1).unsqueeze(1)  # [B, 1, n, 3, h, w]
            actions = model.diffusion.generate_actions(obs)  # [B, n_action_steps, c]
        return postprocessor(actions).numpy()


class PeerPolicy:
    """A trained peer seen as our evaluator's policy: ``processor.chunk_steps`` and ``predict_batch``.

    ``predict_batch`` takes the observations ``unified_vla.evaluation.runner.evaluate`` builds
    (uint8 ``[h, w, 3]`` image per view, float ``[c_s]`` state, an instruction it ignores) and
    returns one native ``[chunk, c]`` chunk each; the evaluator executes the env's
    ``execute_steps`` of it (MobileNav: 4 of 8) and asks again, as for ``uvla eval``.
    """

    def __init__(self, policy: str, model, preprocessor, postprocessor, layout: DatasetLayout) -> None:
        self.name, self.model, self.layout = policy, model, layout
        self.preprocessor, self.postprocessor = preprocessor, postprocessor
        self.processor = types.SimpleNamespace(chunk_steps=lambda body: layout.chunk)

    @classmethod
    def load(cls, model_dir: str | Path, layout: DatasetLayout) -> PeerPolicy:
        """A peer saved by ``train_peer`` (LeRobot's ``from_pretrained`` of the policy and processors)."""
        lr = import_lerobot_policies()
        model_dir = Path(model_dir)
        policy = json.loads((model_dir / "config.json").read_text())["type"]
        model = (lr.ACTPolicy if policy == "act" else lr.DiffusionPolicy).from_pretrained(str(model_dir))
        pre, post = lr.make_pre_post_processors(model.config, pretrained_path=str(model_dir))
        return cls(policy, model, pre, post, layout)

    def observation_batch(self, observations: list[dict]) -> dict:
        import torch

        batch = {}
        for key in self.layout.image_keys:
            view = key[len(IMAGE_PREFIX):]
            images = np.stack([np.asarray(o["images"][view]) for o in observations])  # [B, h, w, 3] uint8
            if images.shape[1:] != self.layout.image_shape:
                raise ConfigError("observation", list(images.shape[1:]), f"the peer trained on {list(self.layout.image_shape)} "
                                  f"images of view {view}; evaluate at the dataset's resolution")
            batch[key] = torch.from_numpy(images).permute(0, 3, 1, 2).float() / 255.0  # [B, 3, h, w]
        batch[STATE_KEY] = torch.from_numpy(np.stack([np.asarray(o["state"], np.float32) for o in observations]))  # [B, c_s]
        return batch

    def predict_batch(self, observations: list[dict]) -> list[np.ndarray]:
        chunks = predict_chunks(self.name, self.model, self.preprocessor, self.postprocessor,
                                self.observation_batch(observations))  # [B, chunk, c]
        return list(chunks.astype(np.float32))


# ---- training -------------------------------------------------------------------------------------


def _seed_everything(seed: int) -> None:
    import random

    import torch

    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def train_peer(policy: str, dataset: str | Path, out: str | Path, *, steps: int | None = None,
               seconds: float | None = None, batch_size: int = DEFAULT_BATCH_SIZE, seed: int = 0,
               threads: int = 1, log_every: int = 50, overrides: dict[str, Any] | None = None,
               progress: bool = True) -> dict:
    """Train ``policy`` on ``dataset`` with LeRobot's step for ``steps`` optimiser steps or ``seconds``.

    With ``seconds`` the loop stops after the first step at which it has run that long (counted:
    data loading and training steps, not building the policy, stats or saving), ``steps`` then
    being an upper bound (default none). Saves LeRobot's ``save_pretrained`` of the policy and
    processors under ``out/model`` and writes ``out/train.json``; returns that record.
    """
    import torch

    lr = import_lerobot_policies()
    if policy not in PEER_POLICIES:
        raise ConfigError("--policy", policy, f"allowed: {', '.join(PEER_POLICIES)}")
    if steps is None and seconds is None:
        raise ConfigError("--steps/--seconds", None, "give a budget: --steps N or --seconds S")
    if steps is not None and (isinstance(steps, bool) or not isinstance(steps, int) or steps < 1):
        raise ConfigError("--steps", steps, "must be a whole number of at least 1")
    if seconds is not None and not (isinstance(seconds, (int, float)) and math.isfinite(seconds) and seconds > 0):
        raise ConfigError("--seconds", seconds, "must be a positive number of seconds")
    if isinstance(batch_size, bool) or not isinstance(batch_size, int) or batch_size < 1:
        raise ConfigError("--batch-size", batch_size, "must be a whole number of at least 1")
    layout = read_layout(dataset)
    torch.set_num_threads(threads)
    _seed_everything(seed)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    began_setup = time.perf_counter()
    config = make_config(policy, layout, overrides)
    stats = dataset_stats(layout)
    model = build_policy(policy, config)
    preprocessor, postprocessor = lr.make_pre_post_processors(config, dataset_stats=stats)
    optimizer_config = config.get_optimizer_preset()
    optimizer = optimizer_config.build(model.get_optim_params())
    schedule_steps = steps if steps is not None else SECONDS_SCHEDULE_STEPS
    scheduler_config = config.get_scheduler_preset()
    scheduler = scheduler_config.build(optimizer, schedule_steps) if scheduler_config is not None else None
    frames = PeerFrames(layout, history=config.observation_delta_indices is not None)
    generator = torch.Generator().manual_seed(seed)
    loader = torch.utils.data.DataLoader(frames, batch_size=batch_size, shuffle=True, drop_last=True,
                                         num_workers=0, generator=generator)  # one process: the cores are shared
    if len(loader) == 0:
        raise ConfigError("--batch-size", batch_size, f"larger than the dataset's {len(frames)} frames")
    setup_s = time.perf_counter() - began_setup
    from accelerate import Accelerator
    from lerobot.utils.logging_utils import AverageMeter, MetricsTracker

    accelerator = Accelerator(cpu=True, step_scheduler_with_optimizer=False)
    model, optimizer = accelerator.prepare(model, optimizer)  # as lerobot-train does (a no-op wrapper on one CPU)
    tracker = MetricsTracker(batch_size, layout.frames, layout.episodes,
                             {name: AverageMeter(name) for name in ("loss", "grad_norm", "lr", "update_s")},
                             accelerator=accelerator)
    curve: list[dict] = []
    window: list[float] = []
    bar = _Progress(policy, steps, seconds) if progress else None
    step, epoch_iter = 0, iter(loader)
    began = time.perf_counter()
    try:
        while True:
            try:
                batch = next(epoch_iter)
            except StopIteration:
                epoch_iter = iter(loader)
                batch = next(epoch_iter)
            tracker, _ = lr.update_policy(tracker, model, preprocessor(batch), optimizer,
                                          optimizer_config.grad_clip_norm, accelerator=accelerator, lr_scheduler=scheduler)
            step += 1
            window.append(tracker.loss.val)
            elapsed = time.perf_counter() - began
            if step % log_every == 0 or step == 1:
                curve.append({"step": step, "loss": float(np.mean(window)), "seconds": round(elapsed, 2)})
                window = []
            if bar is not None:
                bar.update(step, elapsed, tracker.loss.val)
            if (steps is not None and step >= steps) or (seconds is not None and elapsed >= seconds):
                break
    finally:
        if bar is not None:
            bar.stop()
    loop_s = time.perf_counter() - began
    if window:
        curve.append({"step": step, "loss": float(np.mean(window)), "seconds": round(loop_s, 2)})
    model = accelerator.unwrap_model(model)
    model_dir = out / "model"
    model.save_pretrained(str(model_dir))
    preprocessor.save_pretrained(str(model_dir))
    postprocessor.save_pretrained(str(model_dir))
    record = {
        "method": f"lerobot-{policy}", "policy": policy, "lerobot_version": _lerobot_version(),
        "dataset": str(layout.root), "embodiment": layout.embodiment, "dataset_env": layout.env_id,
        "frames": layout.frames, "episodes": layout.episodes, "steps": step, "requested_steps": steps,
        "requested_seconds": seconds, "stopped_at_time_limit": seconds is not None and (steps is None or step < steps),
        "batch_size": batch_size, "seed": seed, "threads": threads, "wall_clock_s": round(loop_s, 2),
        "setup_s": round(setup_s, 2), "samples_per_s": round(step * batch_size / loop_s, 2),
        "schedule_steps": schedule_steps, "params": sum(p.numel() for p in model.parameters()),
        "loss_first": curve[0]["loss"], "loss_last": curve[-1]["loss"], "loss_curve": curve,
        "label": PLAN_KEY, "image_stats": {key: {k: v.ravel().tolist() for k, v in stats[key].items()} for key in layout.image_keys},
        "config": json.loads(json.dumps(_config_dict(config), default=str)), "model": str(model_dir),
    }
    (out / "train.json").write_text(json.dumps(record, indent=2))
    return record


def _config_dict(config) -> dict:
    from dataclasses import asdict

    return asdict(config)


def _lerobot_version() -> str:
    from importlib.metadata import version

    return version("lerobot")


# ---- evaluation -----------------------------------------------------------------------------------


def evaluate_peer(out: str | Path, env_id: str, episodes: int = 100, split: str = "train", num_envs: int = 1,
                  threads: int = 1, progress: bool = True) -> dict:
    """Evaluate the peer saved in ``out`` with ``uvla eval``'s evaluator; writes ``out/results-<split>.json``.

    The episodes are ``uvla eval``'s (seeds ``1000000 + i``), at the dataset's resolution; the
    record is the evaluator's summary plus the training record's keys and the env's blind baseline.
    """
    import torch

    from unified_vla.baselines.blind import blind_baseline, not_computed_reason
    from unified_vla.envs.base import check_split
    from unified_vla.envs.registration import SUITE, suite_spec
    from unified_vla.evaluation.runner import evaluate, save_results

    if env_id not in SUITE:
        raise ConfigError("--env", env_id, f"not a suite env; known: {', '.join(SUITE)}")
    try:
        check_split(split)
    except ConfigError:
        raise ConfigError("--split", split, "allowed: train, heldout") from None
    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
        raise ConfigError("--episodes", episodes, "must be a whole number of at least 1")
    out = Path(out)
    record = json.loads((out / "train.json").read_text())
    layout = read_layout(record["dataset"])
    if suite_spec(env_id).embodiment != layout.embodiment:
        raise ConfigError("--env", env_id, f"drives {suite_spec(env_id).embodiment}; the dataset "
                          f"{layout.root} holds {layout.embodiment}")
    torch.set_num_threads(threads)
    peer = PeerPolicy.load(out / "model", layout)
    began = time.perf_counter()
    summary = evaluate(peer, env_id, episodes, dataset=str(layout.root), split=split, num_envs=num_envs,
                       env_kwargs={"resolution": layout.image_shape[:2]}, progress=progress)
    eval_s = time.perf_counter() - began
    reason = not_computed_reason(env_id)
    blind = ({"not_computed": reason} if reason is not None else
             {k: v for k, v in blind_baseline(env_id, episodes, split).items() if k != "records"})
    summary.update({k: record[k] for k in ("method", "policy", "lerobot_version", "steps", "requested_steps",
                                           "requested_seconds", "stopped_at_time_limit", "batch_size", "seed",
                                           "threads", "wall_clock_s", "samples_per_s", "params", "loss_first",
                                           "loss_last", "label", "model")})
    summary.update(preset=record["method"], eval_wall_clock_s=round(eval_s, 2), num_envs=num_envs,
                   blind_baseline=blind, train_record=str(out / "train.json"))
    save_results(summary, out / f"results-{split}.json")
    return summary


class _Progress:
    """A rich bar over steps (or seconds, with a time budget) showing the last loss."""

    def __init__(self, policy: str, steps: int | None, seconds: float | None) -> None:
        from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

        self.by_time = steps is None
        self.progress = Progress(TextColumn(f"[bold]lerobot-{policy}[/] train"), BarColumn(),
                                 TextColumn("{task.fields[status]}"), TimeElapsedColumn())
        self.task = self.progress.add_task("train", total=seconds if self.by_time else steps, status="")
        self.progress.start()
        self.last = 0.0

    def update(self, step: int, elapsed: float, loss: float) -> None:
        if elapsed - self.last < 1.0:
            return
        self.last = elapsed
        self.progress.update(self.task, completed=elapsed if self.by_time else step,
                             status=f"step {step} loss {loss:.4f}")

    def stop(self) -> None:
        self.progress.stop()
