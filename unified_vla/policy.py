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

Every observation is checked before it reaches the model by ``check_observation``, the one check
``uvla serve`` runs on each request too (``serving.protocol.validate_request``): its keys (another
protocol's, openpi's ``observation/image`` or LeRobot's ``observation.state``, named with ours), the
instruction, each view (uint8 ``[H, W, 3]``) and the state (numeric, finite, exactly the prompt's
``state_channels`` wide). Why here and not in the model: a wrong-width state used to pass silently
through qwen-vla (which feeds no state) and fail inside pi0's normaliser as a numpy broadcasting
error that did not say ``state``; and a server that checked on its own drifted from what ``predict``
took. A missing state is refused only by a preset that feeds one (pi0: its state token would be a
zero one); the server asks for it always, so that one request fits every checkpoint of the robot.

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

import difflib
import json
import warnings
from collections.abc import Mapping
from contextlib import nullcontext
from pathlib import Path

import numpy as np
import torch

from unified_vla.action_space import ChannelStats, make_normalizer, pack_state, unpack_actions
from unified_vla.embodiment import Embodiment, embodiment_files, load_embodiment
from unified_vla.errors import ConfigError, _short_repr
from unified_vla.models.flow_vla import FlowVLA
from unified_vla.models.processing import VLASample


CLIP_MODES = ("data", "none")
OBSERVATION_KEYS = ("embodiment", "instruction", "images", "state", "dataset")
SHOWN_VALUES = 8  # an error lists a state's values only up to this width (else its dtype and shape)


# ---------------------------------------------------------------- the input check
def check_observation(observation, embodiment_of, *, state_required: bool = False, max_image_side: int | None = None,
                      extra_keys: tuple[str, ...] = ()) -> dict:
    """``observation`` checked field by field: a ``ConfigError`` naming the first bad field (``state``,
    ``images.<view>``, ...), its value (an array as its dtype and shape, never its contents) and the expected
    shape; else the observation as the model takes it (``images`` {view: uint8 [H, W, 3]} in the given order,
    ``state`` float64 ``[c_s]`` when given, other keys as they came).

    ``embodiment_of``: name -> ``Embodiment`` (the checkpoint's stored prompt; raises for an unknown name);
    ``state_required``: a missing state is refused too (the server; a preset that feeds the state);
    ``max_image_side``: each view's sides at most this (the server's cost bound; None: any size);
    ``extra_keys``: keys the caller takes besides ``OBSERVATION_KEYS`` (the server's ``noise``, ``seed``).
    Shared by ``Policy.sample`` and the server, so both refuse alike (tests/test_observation_checks.py)."""
    if not isinstance(observation, Mapping):
        raise ConfigError("observation", _described(observation), "expected a map of observation fields "
                          f"({', '.join(OBSERVATION_KEYS)})")
    known = (*OBSERVATION_KEYS, *extra_keys)
    unknown = [key for key in observation if key not in known]
    if unknown:
        raise _unknown_key(unknown[0], observation, embodiment_of, known)
    for key in ("embodiment", "instruction"):
        if key not in observation:
            raise ConfigError(key, "<missing>", "this observation key is required")
    name = observation["embodiment"]
    if not isinstance(name, str):
        raise ConfigError("embodiment", _described(name), "must be a string naming the robot's prompt")
    body = embodiment_of(name)
    checked = dict(observation)
    checked["instruction"] = check_instruction(observation["instruction"])
    checked["images"] = check_images(observation.get("images"), body, max_image_side)
    state = observation.get("state")
    if state is None:
        checked.pop("state", None)
        if state_required and body.num_state_channels:
            raise ConfigError("state", "<missing>", f"required; {_state_shape(body)}, native units, in that order")
    else:
        checked["state"] = check_state(state, body)
    return checked


def check_instruction(instruction) -> str:
    if not isinstance(instruction, str) or not instruction.strip():
        raise ConfigError("instruction", _described(instruction), "must be a non-empty string: the task, "
                          "e.g. 'pick up the red block'")
    return instruction


def check_images(images, body: Embodiment, max_side: int | None = None) -> dict[str, np.ndarray]:
    """{view: uint8 [H, W, 3]} of ``body``'s cameras (any subset: a missing view is not fed)."""
    if images is None:
        return {}
    if not isinstance(images, Mapping):
        raise ConfigError("images", _described(images), f"must map view name -> uint8 [H, W, 3] image; "
                          f"{body.name}'s views: {', '.join(body.cameras)}")
    out = {}
    for view, image in images.items():
        if not isinstance(view, str) or view not in body.cameras:
            raise ConfigError("images", _described(view), f"unknown view; {body.name} has cameras: {', '.join(body.cameras)}",
                              suggestions=difflib.get_close_matches(view, body.cameras, n=2) if isinstance(view, str) else ())
        field = f"images.{view}"
        array = _as_array(image)
        bound = "" if max_side is None else f" with 1 <= H, W <= {max_side} (the model sees every view resized to its " \
                                            "side, so resize a larger one before sending it)"
        expected = f"expected a uint8 [H, W, 3] RGB image{bound or ' (any H, W >= 1)'}"
        if array is None:
            raise ConfigError(field, _described(image), expected)
        shape = f"{array.dtype}{list(array.shape)}"
        if array.dtype != np.uint8:
            raise ConfigError(field, shape, f"{expected}: the dtype must be uint8 (RGB, 0..255)")
        if array.ndim != 3 or array.shape[-1] != 3 or min(array.shape[:2]) < 1 or \
                (max_side is not None and max(array.shape[:2]) > max_side):
            raise ConfigError(field, shape, expected)
        out[view] = array if array.flags.writeable else array.copy()  # torch wants a writable buffer (a frame's is not)
    return out


def check_state(state, body: Embodiment) -> np.ndarray:
    """Native proprio ``float64 [c_s]``: numeric, exactly ``body``'s state channels wide, finite (as float32 too)."""
    expected = _state_shape(body)
    array = _as_array(state)
    if array is None or array.dtype.kind not in "fiu":  # bool, strings, objects: not a measurement
        what = _described(state) if array is None else f"{array.dtype}{list(array.shape)}"
        raise ConfigError("state", what, f"must be a numeric array; {expected}")
    if array.shape != (body.num_state_channels,):
        raise ConfigError("state", f"{array.dtype}{list(array.shape)}", expected)
    array = array.astype(np.float64)
    with np.errstate(over="ignore"):  # the model takes it as float32: 1e300 is finite only before that cast
        bad = ~np.isfinite(array) | ~np.isfinite(array.astype(np.float32))
    if bad.any():
        channels = np.flatnonzero(bad)
        where = ", ".join(f"channel {i} ({body.state_channels[i].name})" for i in channels[:3]) + \
            (f" and {len(channels) - 3} more" if len(channels) > 3 else "")
        value = array.tolist() if array.size <= SHOWN_VALUES else f"float64[{array.size}] with NaN/inf"
        raise ConfigError("state", value, f"must be finite (no NaN / inf, |state| <= {np.finfo(np.float32).max:.3g} "
                          f"as float32): {where}")
    return array


def _state_shape(body: Embodiment) -> str:
    names = [c.name for c in body.state_channels]
    shown = ", ".join(names[:4]) + (f", ... {names[-1]}" if len(names) > 4 else "")
    return (f"expected shape [{body.num_state_channels}]: {body.name}'s {body.num_state_channels} state channels"
            + (f" ({shown})" if names else " (send no state)"))


def _as_array(value) -> np.ndarray | None:
    """``value`` as an array if it is one (or a list / tensor of numbers); None where numpy would make an object
    array of it (a dict, ragged lists)."""
    if isinstance(value, np.ndarray):
        return value
    if isinstance(value, (str, bytes, Mapping)) or value is None:
        return None
    try:
        array = np.asarray(value)
    except (ValueError, TypeError):
        return None
    return None if array.dtype.kind == "O" else array


def _described(value) -> object:
    """What an error shows of ``value``: an array as its dtype and shape, anything else capped by ``ConfigError``."""
    if isinstance(value, np.ndarray):
        return f"{value.dtype}{list(value.shape)}"
    if isinstance(value, (list, tuple)) and len(value) > SHOWN_VALUES:
        return f"a {type(value).__name__} of {len(value)} items"
    return value


# keys of another observation layout -> ours: openpi's examples (observation/image, observation/state, prompt),
# LeRobot's dataset features (observation.images.<camera>, observation.state, task)
_FOREIGN_PARTS = (("state", "state"), ("image", "images"), ("rgb", "images"), ("camera", "images"))
_FOREIGN_TEXT_KEYS = ("prompt", "task", "language_instruction", "lang")


def _foreign_key(key) -> tuple[bool, str | None]:
    """Whether ``key`` is another protocol's, and the key of ours it stands for (None: none that we can tell)."""
    if not isinstance(key, str):
        return False, None
    if key in _FOREIGN_TEXT_KEYS:
        return True, "instruction"
    if "/" in key or key.startswith("observation."):
        return True, next((ours for part, ours in _FOREIGN_PARTS if part in key.lower()), None)
    return False, None


def _unknown_key(key, observation: Mapping, embodiment_of, known: tuple[str, ...]) -> ConfigError:
    foreign, ours = _foreign_key(key)
    if not foreign:
        return ConfigError(key if isinstance(key, str) else _short_repr(key, 60), _described(observation[key]),
                           f"unknown observation key; known: {', '.join(known)}",
                           suggestions=difflib.get_close_matches(key, known, n=2, cutoff=0.5) if isinstance(key, str) else ())
    body = None
    name = observation.get("embodiment")
    if isinstance(name, str):
        try:
            body = embodiment_of(name)
        except ConfigError:
            pass
    views = f"views {', '.join(body.cameras)}" if body is not None else "views of the embodiment's cameras"
    state = f"float [{body.num_state_channels}]" if body is not None else "float [c_s]"
    where = f"put it under '{ours}'" if ours else "use the key of ours it stands for"
    return ConfigError(key, _described(observation[key]), f"a key of another protocol (openpi's observation/..., "
                       f"LeRobot's observation.* or prompt); {where}. This policy takes: embodiment, instruction "
                       f"(the task text), images: {{view: uint8 [H, W, 3]}} with {views}, state: {state} (native "
                       "units), dataset (optional)")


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

    def check(self, observation: Mapping) -> dict:
        """``check_observation`` against this policy's prompts: a missing state refused where the preset feeds it."""
        return check_observation(observation, self.embodiment, state_required=self.model.preset.action.use_state)

    def sample(self, observation: Mapping) -> VLASample:
        observation = self.check(observation)
        body = self.embodiment(observation["embodiment"])
        key = self.dataset_key(observation, body)
        images = observation["images"]
        views = [(view, np.asarray(images[view])) for view in body.cameras if view in images]  # (tests/mutation names this line)
        state = state_mask = None
        if self.model.preset.action.use_state and observation.get("state") is not None:
            native = observation["state"]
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
    def predict_batch(self, observations: list[Mapping], noise: torch.Tensor | None = None,
                      eps: torch.Tensor | None = None) -> list[np.ndarray]:
        """``noise [B, H, K]``: the flow's initial noise itself, replayed exactly (an RL noise actor is bypassed).
        ``eps [B, H, K]``: a N(0, I) draw the policy turns into its initial noise: as it is, or an ``actor: noise``
        checkpoint's ``mean + std * eps`` (what evaluation's per-decision draws and the server's seeds are).
        Neither: ``eps`` is drawn here from torch's global generator."""
        if noise is not None and eps is not None:
            raise ConfigError("noise", "and eps", "give the initial noise itself or the N(0, I) draw it comes from, not both")
        batch, samples = self.model_batch(observations)
        context = None
        if noise is None and self.noise_actor is not None:
            context = self.model.prepare_context(batch)
            mean, std = self.noise_actor(self.model.pooled_context(context))  # [B, H, K], [H, K]
            eps = torch.randn(mean.shape) if eps is None else eps
            noise = mean + std * eps.to(mean.device)
        elif noise is None:
            noise = eps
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
