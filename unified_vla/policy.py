"""The policy object envs, eval and the server call: one observation in, one native action chunk out.

    policy = Policy(model, action_stats={"widowx": stats}, state_stats={"widowx": sstats})
    chunk = policy.predict({"embodiment": "widowx", "instruction": "put the spoon on the towel",
                            "images": {"third_person": rgb, "cam_wrist": rgb2},   # uint8 [H, W, 3]
                            "state": proprio})                                    # native [c_s]
    chunk.shape == (min(chunk_size, H), c)   # native units, un-normalised with the stats

Load a trained one with ``Policy.from_checkpoint("runs/sft")`` (a run folder or one checkpoint).
A checkpoint is self-contained: it carries the embodiment prompts it trained with (lineage
``embodiments``) and the policy uses those, never the files now on disk; a prompt file that has
since changed gives a warning, not a silent change of the chunk size or channels.

Stats are per dataset (never merged); ``observation["dataset"]`` picks them and defaults to the
checkpoint's only dataset of that embodiment (an error lists them when there are several).
Outputs are clipped (``clip="data"``, the default) to each channel's declared ``range`` in the
prompt, else to the range its dataset covered; ``clip="none"`` returns the raw un-normalised
chunk. The normaliser is the preset's (quantile for Qwen-VLA, z-score for pi0), so
``predict`` inverts exactly what the data pipeline applied. Images a prompt's camera list does
not name are refused; missing views are simply not fed (the prompt tags the ones present).

The prompt states the control frequency of that same dataset: the data pipeline renders every
training prompt with the dataset's recorded rate (``meta/info.json``'s fps), not the embodiment
YAML's default, and a chunk un-normalised with a dataset's stats is a chunk at that dataset's
rate. ``fps`` maps dataset -> Hz (``Policy.from_stats`` takes it from the checkpoint's stats
records, which carry it); a dataset without a rate there gets the embodiment's default, which
is what a dataset recorded by ``uvla collect`` has (tested: ``tests/test_policy_parity.py``
feeds a recorded frame through both paths and compares the model inputs).

Views are fed in the prompt's camera order, whatever order the observation dict has: the data
pipeline feeds them that way, and the model tells views apart by their slot (token positions,
the spatial readout's per-view gates). A gymnasium ``Dict`` space sorts its keys, so a vector
env hands the tabletop's views as (cam_wrist, third_person) -- fed as they came, every
closed-loop tabletop evaluation before 2026-12-16 showed the policy its two cameras swapped.

This module sits above training and RL (it reads their checkpoints, an RL noise actor included) and below
evaluation and serving, which load a ``Policy`` and never the reverse.
"""

from __future__ import annotations

import json
import warnings
from collections.abc import Mapping
from contextlib import nullcontext
from pathlib import Path

import numpy as np
import torch

from unified_vla.action_space import ChannelStats, make_normalizer, pack_state, unpack_actions
from unified_vla.embodiment import Embodiment, embodiment_files, load_embodiment
from unified_vla.errors import ConfigError
from unified_vla.models.flow_vla import FlowVLA
from unified_vla.models.processing import VLASample, check_views


CLIP_MODES = ("data", "none")


class Policy:
    def __init__(
        self,
        model: FlowVLA,
        action_stats: Mapping[str, ChannelStats],
        state_stats: Mapping[str, ChannelStats] | None = None,
        num_steps: int | None = None,
        device: str | torch.device = "cpu",
        fps: Mapping[str, float | None] | None = None,
        embodiments: Mapping[str, Embodiment] | None = None,
        default_datasets: Mapping[str, str] | None = None,
        clip: str = "data",
    ) -> None:
        """``embodiments``: the prompts the model trained with (default: read from prompts/ by name);
        ``default_datasets``: embodiment -> the dataset whose stats an observation without a
        ``dataset`` key uses (default: the embodiment's name)."""
        if clip not in CLIP_MODES:
            raise ConfigError("clip", clip, f"one of: {', '.join(CLIP_MODES)}")
        self.model = model.eval()
        self.processor = model.processor()
        self.action_stats = dict(action_stats)
        self.state_stats = dict(state_stats or {})
        self.fps = {name: rate for name, rate in (fps or {}).items() if rate is not None}
        self.num_steps = num_steps
        self.device = torch.device(device)
        self.embodiments = dict(embodiments or {})
        self.default_datasets = dict(default_datasets or {})
        self.clip = clip
        self.lineage = None  # set by from_checkpoint
        # An RL checkpoint of ``actor: noise`` (unified_vla/rl/noise_actor.py): the chunk's initial flow noise is drawn
        # from this actor (a Gaussian given the VLM's mean state) instead of N(0, I). Set by load_policy.
        self.noise_actor = None
        self._checked_files: set[str] = set()

    @classmethod
    def from_stats(cls, model: FlowVLA, stats: Mapping, num_steps: int | None = None,
                   device: str | torch.device = "cpu", embodiments: Mapping[str, Embodiment] | None = None,
                   clip: str = "data") -> Policy:
        """A policy from a checkpoint's per-dataset ``DatasetStats``: action / state stats, each
        dataset's recorded control frequency (the FPS its training prompts stated) and, per
        embodiment, the dataset an observation without a ``dataset`` key uses (when one is unique)."""
        defaults = {}
        for body in {s.embodiment for s in stats.values() if s.embodiment is not None}:
            try:
                defaults[body] = dataset_for_embodiment(stats, body, None)
            except ConfigError:  # several datasets of that body with different stats: the caller must name one
                pass
        return cls(model, action_stats={n: s.action for n, s in stats.items()},
                   state_stats={n: s.state for n, s in stats.items() if s.state is not None},
                   num_steps=num_steps, device=device, fps={n: s.fps for n, s in stats.items()},
                   embodiments=embodiments, default_datasets=defaults, clip=clip)

    @classmethod
    def from_checkpoint(cls, path, use_ema: bool = True, num_steps: int | None = None,
                        device: str | torch.device = "cpu", clip: str = "data", verify: bool | None = None) -> Policy:
        """The documented way in: a policy from a run folder (its newest complete checkpoint) or
        one checkpoint folder, with the preset, prompts, per-dataset stats and fps its lineage
        recorded. Works from any working directory: nothing is read from prompts/. Its files are
        checked against the sha256 its save recorded; ``verify=False`` (``uvla serve --no-verify``) skips that."""
        from unified_vla.training.checkpoint import verification

        with verification(verify) if verify is not None else nullcontext():
            policy, meta, _ = load_policy(path, use_ema=use_ema, num_steps=num_steps, clip=clip)
        return policy.to(device)

    def embodiment(self, name: str) -> Embodiment:
        """The prompt this policy was trained with for ``name`` (else the one in prompts/, for a
        policy built without a checkpoint); warns once if the file on disk now says otherwise."""
        stored = self.embodiments.get(name)
        if stored is None:
            return load_embodiment(name)
        if name not in self._checked_files:
            self._checked_files.add(name)
            path = embodiment_files().get(name)
            if path is not None:
                try:
                    on_disk = load_embodiment(path)
                except ConfigError:
                    on_disk = None
                if on_disk is None or on_disk.model_dump(exclude={"description"}) != stored.model_dump(exclude={"description"}):
                    warnings.warn(f"{path} differs from the '{name}' prompt this checkpoint was trained with; "
                                  "the policy uses the checkpoint's (retrain to use the edited prompt)", stacklevel=3)
        return stored

    def dataset_key(self, observation: Mapping, body: Embodiment) -> str:
        """Whose stats (and fps) un-normalise this observation's chunk."""
        requested = observation.get("dataset")
        if requested is not None:
            return requested
        if body.name in self.default_datasets:
            return self.default_datasets[body.name]
        if body.name in self.action_stats:
            return body.name
        raise ConfigError("dataset", None, f"no default dataset for embodiment '{body.name}'; name one with "
                          f"observation['dataset'] (the policy has stats for: {', '.join(self.action_stats)})")

    def action_bounds(self, body: Embodiment, key: str) -> tuple[np.ndarray, np.ndarray]:
        """Per channel ``[c]`` low / high: the prompt's declared ``range``, else the dataset's observed min / max."""
        stats = self.action_stats[key]
        low, high = np.array(stats.min, np.float64), np.array(stats.max, np.float64)
        for i, channel in enumerate(body.action_channels):
            if channel.range is not None:
                low[i], high[i] = channel.range
        return low, high

    def to(self, device: str | torch.device) -> Policy:
        self.device = torch.device(device)
        self.model.to(self.device)
        if self.noise_actor is not None:
            self.noise_actor.to(self.device)
        return self

    def sample(self, observation: Mapping) -> VLASample:
        body = self.embodiment(observation["embodiment"])
        key = self.dataset_key(observation, body)
        images = observation.get("images") or {}
        check_views(body, images)
        views = [(view, np.asarray(images[view])) for view in body.cameras if view in images]
        state = state_mask = None
        if self.model.preset.action.use_state and observation.get("state") is not None:
            native = np.asarray(observation["state"], dtype=np.float64)
            if key in self.state_stats:
                native = make_normalizer(self.model.preset.action.normalization, self.state_stats[key]).normalize(native)
            state, state_mask = pack_state(native, self.model.preset.action.action_dim)
        # the sentence the data pipeline rendered for this dataset's frames: its fps, the chunk the model predicts
        prompt = body.render_prompt(observation["instruction"], fps=self.fps.get(key),
                                    chunk_size=self.processor.label_steps(body))
        return VLASample(body, observation["instruction"], views, state=state, state_mask=state_mask, prompt=prompt)

    @torch.no_grad()
    def predict(self, observation: Mapping, noise: torch.Tensor | None = None) -> np.ndarray:
        """Native action chunk ``float64[steps, c]`` (steps = min(chunk_size, H))."""
        return self.predict_batch([observation], None if noise is None else noise[None])[0]

    @torch.no_grad()
    def predict_batch(self, observations: list[Mapping], noise: torch.Tensor | None = None) -> list[np.ndarray]:
        batch, samples = self.model_batch(observations)
        context = None
        if noise is None and self.noise_actor is not None:
            context = self.model.prepare_context(batch)
            noise = self.noise_actor.sample(self.model.pooled_context(context)).to(self.device)  # [B, H, K]
        chunks = self.model.sample_actions(batch, noise=noise, num_steps=self.num_steps, context=context)  # [B, H, K]
        return self.to_native(chunks, observations, samples)

    def model_batch(self, observations: list[Mapping]) -> tuple[dict[str, torch.Tensor], list[VLASample]]:
        """The model's input batch for these observations (and their samples, for ``to_native``)."""
        samples = [self.sample(obs) for obs in observations]
        return {k: v.to(self.device) for k, v in self.processor(samples).items()}, samples

    def to_native(self, chunks: torch.Tensor, observations: list[Mapping], samples: list[VLASample]) -> list[np.ndarray]:
        """Normalised chunks ``[B, H, K]`` -> each observation's native ``float64[steps, c]`` chunk."""
        out = []
        for obs, sample, chunk in zip(observations, samples, chunks.detach().cpu().numpy(), strict=True):
            body = sample.embodiment
            key = self.dataset_key(obs, body)
            if key not in self.action_stats:
                raise ConfigError("dataset", key, f"no action stats for it; known: {', '.join(self.action_stats)}")
            steps = self.processor.chunk_steps(body)
            normalised = unpack_actions(chunk, body.num_action_channels, steps)
            normalizer = make_normalizer(self.model.preset.action.normalization, self.action_stats[key])
            native = normalizer.unnormalize(normalised)  # [steps, c]
            if self.clip == "data":
                native = np.clip(native, *self.action_bounds(body, key))
            out.append(native)
        return out


# ---------------------------------------------------------------- loading a checkpoint
def load_policy(checkpoint: str | Path, use_ema: bool = True, num_steps: int | None = None, clip: str = "data"):
    """A ``Policy`` from a stage checkpoint: preset, prompts and per-dataset stats come from its lineage."""
    from unified_vla.data.stats import DatasetStats
    from unified_vla.embodiment import Embodiment
    from unified_vla.models.modeling import build_model
    from unified_vla.presets import get_preset
    from unified_vla.training.checkpoint import load_checkpoint, read_safetensors, resolve_checkpoint, verify_lineage

    folder = resolve_checkpoint(checkpoint)
    meta, _ = load_checkpoint(folder, training_state=False)  # eval needs the weights and lineage only
    model = build_model(get_preset(meta.lineage.preset))
    load_checkpoint(folder, model=model, training_state=False)
    verify_lineage(folder)  # after the layout check: its message says more about an old checkpoint
    if use_ema and (folder / "ema.safetensors").exists():
        ema = read_safetensors(folder / "ema.safetensors")
        params = dict(model.named_parameters())
        for name, value in ema.items():
            params[name].data.copy_(value.to(params[name].dtype))
    _refuse_non_finite_weights(model, folder)
    stats = {name: DatasetStats.from_dict(d) for name, d in meta.lineage.normalization_stats.items()}
    for name, record in stats.items():
        for part, channel_stats in (("action", record.action), ("state", record.state)):
            if channel_stats is not None and not all(np.isfinite(getattr(channel_stats, k)).all()
                                                     for k in ("mean", "std", "q01", "q99", "min", "max")):
                raise ConfigError("normalization_stats", name, f"the {part} stats of this dataset in "
                                  f"{folder / 'lineage.json'} hold NaN/inf: its actions would be NaN; "
                                  "recompute them from finite data (uvla data stats) and retrain")
    bodies = {}
    for name, data in meta.lineage.embodiments.items():
        try:
            bodies[name] = Embodiment.model_validate(data)
        except (ConfigError, ValueError) as err:
            raise ConfigError("lineage.embodiments", name, f"the prompt stored in {folder / 'lineage.json'} does not "
                              f"validate ({err}); the checkpoint was edited or written by another version") from None
    # stats, state stats, each dataset's fps, the prompts it trained with (a checkpoint older than
    # the embodiments record reads prompts/ as before)
    policy = Policy.from_stats(model, stats, num_steps=num_steps, embodiments=bodies, clip=clip)
    policy.lineage = meta.lineage
    policy.noise_actor = _noise_actor(folder, model, meta.lineage)
    return policy, meta, stats


def _noise_actor(folder: Path, model, lineage):
    """The latent-noise actor of an ``actor: noise`` RL checkpoint (None for every other checkpoint)."""
    from unified_vla.rl.noise_actor import noise_actor_for
    from unified_vla.training.checkpoint import read_safetensors

    config = lineage.config or {}
    if lineage.stage != "rl" or config.get("actor", "flow") != "noise":
        return None
    path = folder / "noise_actor.safetensors"
    if not path.exists():
        raise ConfigError("checkpoint", str(folder), "an actor: noise RL checkpoint without noise_actor.safetensors: "
                          "it was copied without it; copy the whole checkpoint folder")
    actor = noise_actor_for(model, config["noise_actor_hidden"], config["noise_actor_init_std"])
    actor.load_state_dict(read_safetensors(path))
    return actor.eval()


def _refuse_non_finite_weights(model, folder: Path) -> None:
    from unified_vla.training.checkpoint import non_finite_tensors

    bad = non_finite_tensors(model.state_dict())
    if bad:
        raise ConfigError("checkpoint", str(folder), f"{len(bad)} weight tensors hold NaN/inf (e.g. {bad[0]}): "
                          "the run diverged before this checkpoint; evaluate an earlier one")


def stats_key(stats) -> str:
    """What un-normalising depends on: datasets with equal keys turn a chunk into the same actions."""
    return json.dumps([stats.action.to_dict(), None if stats.state is None else stats.state.to_dict()], sort_keys=True)


def dataset_for_embodiment(stats: dict, embodiment: str, requested: str | None) -> str:
    """The dataset whose stats un-normalise this embodiment's actions."""
    if requested is not None:
        if requested not in stats:
            raise ConfigError("--dataset", requested, f"the checkpoint has stats for: {', '.join(stats)}")
        return requested
    matches = [name for name, s in stats.items() if s.embodiment == embodiment]
    if len({stats_key(stats[name]) for name in matches}) == 1:  # e.g. one dataset listed twice (episode_frames)
        return matches[0]
    if len(matches) != 1:
        raise ConfigError("--dataset", None, f"{len(matches)} datasets of embodiment '{embodiment}' in the checkpoint "
                          f"({', '.join(matches) or 'none'}); name one with --dataset")
    return matches[0]
