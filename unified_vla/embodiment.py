"""Embodiment prompts: the sole interface through which the model learns what body it drives.

One YAML file per embodiment in ``prompts/`` declares the robot tag, arms, waist, mobile base,
control frequency, chunk size, camera views and the channel layout (name, unit, family of
every active channel). The channel layout is declared here and nowhere else; the unified
action space packs the leading ``c`` channels in this order.

The prompt sentence is the Qwen-VLA template, verbatim::

    The robot is {robot_tag} with {single arm | dual arms}[, waist][, and mobile base]. The control
    frequency is {FPS} Hz. Please predict the next {chunk_size} control actions to execute the
    following task: {instruction}.

Navigation embodiments state the waypoint convention and horizon instead of arms. Camera views
are tagged in the token stream as ``<|tag_start|>{view}<|tag_end|><image>``.
"""

from __future__ import annotations

import math
import os
import re
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Literal, NamedTuple

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from unified_vla.action_space import DEFAULT_ACTION_DIM
from unified_vla.errors import ConfigError, unknown_name_error
from unified_vla.resources import shipped_dir

# ---- token-stream contract (docs/design.md, "The prompt and the token stream") -------------------------------------------
TAG_START = "<|tag_start|>"
TAG_END = "<|tag_end|>"
IMAGE_TOKEN = "<image>"

# Conventional camera view names. A prompt may name its views freely (``front``, ``gripper``, ...):
# the view is text between the two tag markers, so any name encodes, and the model tells views
# apart by that text and by their slot. The shipped tokenizer's BPE was trained on these names, so
# each is a word or two there; other names cost a few more tokens. Datasets store a view under
# ``observation.images.<view>`` unless a mixture entry maps it (``cameras: {view: dataset_key}``).
CAMERA_VIEWS = (
    "ego",  # head / chest camera, or the driver's view of a vehicle
    "third_person",  # a fixed scene camera looking at the robot
    "cam_wrist",  # the wrist camera of a single arm
    "cam_left_wrist",
    "cam_right_wrist",
    "bev",  # bird's-eye raster of a vehicle's neighbourhood
)
VIEW_PATTERN = re.compile(r"^[a-z][a-z0-9_]{0,31}$")

# ---- channel families and the units each may use -------------------------------------------
FAMILY_UNITS: dict[str, tuple[str, ...]] = {
    "eef_position_delta": ("m",),  # end-effector translation delta
    "eef_rotation_delta": ("rad",),  # end-effector rotation delta (euler)
    "eef_position": ("m",),  # absolute end-effector position (state)
    "eef_rotation_euler": ("rad",),
    "eef_rotation_axis_angle": ("rad",),
    "eef_rotation_quaternion": ("dimensionless",),
    "joint_position": ("rad", "m"),  # revolute or prismatic joints
    "joint_velocity": ("rad/s", "m/s"),
    "gripper": ("dimensionless", "m"),  # aperture, 0 closed .. 1 open, or finger gap
    "dexterous_hand": ("rad",),
    "waist": ("rad",),
    "base_velocity": ("m/s", "rad/s"),
    "base_pose": ("m", "rad"),
    "waypoint": ("m", "rad"),  # (dx, dy, dtheta) in the robot's ground frame
    "wrist_se3": ("m", "rad"),  # human wrist: translation + axis-angle relative to frame 0
    "eigengrasp": ("dimensionless",),  # PCA coefficient of the 45-dim finger pose
}
UNITS = tuple(sorted({u for units in FAMILY_UNITS.values() for u in units}))

NAME_PATTERN = r"^[a-z][a-z0-9_]*$"

Kind = Literal["manipulation", "navigation", "human"]
Arms = Literal["single", "dual", "none"]


class Channel(BaseModel):
    """One active channel of the action (or state) vector."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    name: str = Field(pattern=NAME_PATTERN, strict=True)
    unit: str = Field(strict=True)
    family: str = Field(strict=True)
    # Optional [low, high] the body can execute, in the channel's unit: a policy's outputs are
    # clipped to it (else to the range the training data covered; see ``Policy``'s ``clip``).
    range: tuple[float, float] | None = None

    @field_validator("family")
    @classmethod
    def _known_family(cls, family: str) -> str:
        if family not in FAMILY_UNITS:
            raise ConfigError("family", family, f"allowed families: {', '.join(FAMILY_UNITS)}")
        return family

    @field_validator("range")
    @classmethod
    def _ordered_range(cls, bounds: tuple[float, float] | None) -> tuple[float, float] | None:
        if bounds is not None and not (math.isfinite(bounds[0]) and math.isfinite(bounds[1]) and bounds[0] < bounds[1]):
            raise ConfigError("range", list(bounds), "give [low, high] with finite low < high")
        return bounds

    @model_validator(mode="after")
    def _unit_fits_family(self) -> Channel:
        allowed = FAMILY_UNITS[self.family]
        if self.unit not in allowed:
            raise ConfigError(
                "unit", self.unit, f"family '{self.family}' takes units: {', '.join(allowed)}"
            )
        return self


class NavigationSpec(BaseModel):
    """How navigation waypoints are to be read; stated in the prompt instead of arms."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    waypoint_convention: str = Field(min_length=8, strict=True)


class Embodiment(BaseModel):
    """A robot body, as declared by one ``prompts/*.yaml`` file."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    name: str = Field(pattern=NAME_PATTERN, strict=True)
    robot_tag: str = Field(min_length=1, strict=True)
    kind: Kind
    arms: Arms
    waist: bool = Field(default=False, strict=True)
    mobile_base: bool = Field(default=False, strict=True)
    control_frequency_hz: float = Field(gt=0, le=1000, strict=True)
    chunk_size: int = Field(ge=1, le=256, strict=True)
    cameras: tuple[str, ...] = Field(min_length=1)
    action_channels: tuple[Channel, ...] = Field(min_length=1)
    state_channels: tuple[Channel, ...] = ()
    navigation: NavigationSpec | None = None
    description: str = Field(default="", strict=True)

    @field_validator("cameras")
    @classmethod
    def _valid_views(cls, cameras: tuple[str, ...]) -> tuple[str, ...]:
        for i, view in enumerate(cameras):
            check_view_name(view, f"cameras[{i}]")
        if len(set(cameras)) != len(cameras):
            raise ConfigError("cameras", list(cameras), "each view may appear once")
        return cameras

    @model_validator(mode="after")
    def _cross_field_rules(self) -> Embodiment:
        if self.num_action_channels > DEFAULT_ACTION_DIM:
            raise ConfigError(
                "action_channels",
                f"{self.num_action_channels} channels",
                f"at most K = {DEFAULT_ACTION_DIM} channels fit the unified action space",
            )
        if len(self.state_channels) > DEFAULT_ACTION_DIM:
            raise ConfigError(
                "state_channels", f"{len(self.state_channels)} channels", f"at most {DEFAULT_ACTION_DIM} fit"
            )
        for field in ("action_channels", "state_channels"):
            names = [c.name for c in getattr(self, field)]
            dupes = sorted({n for n in names if names.count(n) > 1})
            if dupes:
                raise ConfigError(field, dupes, "channel names must be unique")
        if self.kind == "navigation":
            if self.navigation is None:
                raise ConfigError("navigation", None, "a navigation embodiment must state its waypoint_convention")
            if self.arms != "none":
                raise ConfigError("arms", self.arms, "a navigation embodiment has arms: none")
            for i, channel in enumerate(self.action_channels):
                if channel.family != "waypoint":
                    raise ConfigError(
                        f"action_channels[{i}].family", channel.family, "navigation actions are 'waypoint' channels"
                    )
        else:
            if self.navigation is not None:
                raise ConfigError("navigation", "given", f"only kind: navigation takes a navigation section (kind is {self.kind})")
            if self.arms == "none":
                raise ConfigError("arms", "none", f"kind '{self.kind}' needs arms: single or dual")
        return self

    # ---- derived ------------------------------------------------------------------------------
    @property
    def num_action_channels(self) -> int:
        return len(self.action_channels)

    @property
    def num_state_channels(self) -> int:
        return len(self.state_channels)

    @property
    def action_names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.action_channels)

    def body_phrase(self) -> str:
        """``single arm`` / ``dual arms, waist, and mobile base`` as in the template."""
        if self.kind == "navigation":
            return "navigating on the ground" + (" with a mobile base" if self.mobile_base else "")
        text = "single arm" if self.arms == "single" else "dual arms"
        if self.waist:
            text += ", waist"
        if self.mobile_base:
            text += ", and mobile base"
        return text

    def render_prompt(
        self, instruction: str, fps: float | None = None, chunk_size: int | None = None
    ) -> str:
        """The embodiment prompt sentence for one instruction (optionally overriding FPS / chunk)."""
        fps = self.control_frequency_hz if fps is None else fps
        chunk = self.chunk_size if chunk_size is None else chunk_size
        if not fps > 0:
            raise ConfigError("fps", fps, "the control frequency must be > 0 Hz")
        if chunk < 1:
            raise ConfigError("chunk", chunk, "the chunk size must be >= 1")
        task = normalize_instruction(instruction)
        if self.kind == "navigation":
            assert self.navigation is not None  # guaranteed by validation
            return (
                f"The robot is {self.robot_tag} {self.body_phrase()}. "
                f"The waypoints are {self.navigation.waypoint_convention}. "
                f"The control frequency is {fps:g} Hz. "
                f"Please predict the next {chunk} waypoints, a horizon of {chunk / fps:g} s, "
                f"to execute the following task: {task}."
            )
        return (
            f"The robot is {self.robot_tag} with {self.body_phrase()}. "
            f"The control frequency is {fps:g} Hz. "
            f"Please predict the next {chunk} control actions to execute the following task: {task}."
        )

    def render_camera_tags(self, views: Iterable[str] | None = None) -> str:
        """``<|tag_start|>ego<|tag_end|><image>...`` for the given (default: all) views."""
        views = self.cameras if views is None else tuple(views)
        for view in views:
            if view not in self.cameras:
                raise ConfigError("view", view, f"{self.name} has cameras: {', '.join(self.cameras)}")
        return "".join(camera_tag(v) for v in views)


def check_view_name(view, field: str = "view") -> str:
    """A view name is lowercase text (it is spelled out in the token stream); say so otherwise."""
    if not isinstance(view, str) or not VIEW_PATTERN.match(view):
        raise ConfigError(field, view, "a camera view name is 1-32 characters of a-z, 0-9 and _, starting with a letter "
                          f"(e.g. front, gripper; conventional: {', '.join(CAMERA_VIEWS)})")
    return view


def camera_tag(view: str) -> str:
    """The token-stream marker that names a camera view before its image tokens."""
    check_view_name(view)
    return f"{TAG_START}{view}{TAG_END}{IMAGE_TOKEN}"


def normalize_instruction(instruction: str) -> str:
    """Collapse whitespace and drop a trailing period (the template adds its own)."""
    task = re.sub(r"\s+", " ", str(instruction)).strip().rstrip(".").strip()
    if not task:
        raise ConfigError("instruction", instruction, "the task instruction must not be empty")
    return task


# --------------------------------------------------------------------------------------------
# Loading
# --------------------------------------------------------------------------------------------

SHIPPED_PROMPTS_DIR = shipped_dir("prompts")
PROMPTS_PATH_ENV = "UVLA_PROMPTS_PATH"  # extra folders, os.pathsep-separated, searched first


def prompt_dirs() -> list[Path]:
    """Folders searched for ``NAME.yaml``, first match wins.

    ``$UVLA_PROMPTS_PATH`` entries, then ``./prompts`` of the working directory (where
    ``uvla prompt new`` writes), then the shipped ``prompts/``.
    """
    extra = [Path(p) for p in os.environ.get(PROMPTS_PATH_ENV, "").split(os.pathsep) if p]
    dirs = [*extra, Path.cwd() / "prompts", SHIPPED_PROMPTS_DIR]
    unique: list[Path] = []
    for folder in dirs:
        if folder.resolve() not in {d.resolve() for d in unique}:
            unique.append(folder)
    return unique


def load_embodiment_file(path: str | os.PathLike) -> Embodiment:
    """Parse and validate one YAML file; every problem is a ``ConfigError`` naming the file."""
    from unified_vla.yaml_files import load_yaml_model

    return load_yaml_model(path, Embodiment, "an embodiment file")


# ---- the parse cache -------------------------------------------------------------------------
# The processor looks up every sample's embodiment; re-parsing its YAML each time cost 73 of the
# 97 ms a batch of 32 took to convert. Each file is parsed once per content: the cache is keyed by
# the resolved path (and the name it is read under, which must equal the file's ``name``) and
# re-validated by a stat per call (mtime_ns, size, inode), so an edited or replaced prompt YAML
# takes effect at the next call. Failures are never cached: a bad file raises the same
# ``ConfigError`` on every call. Sharing one object is safe: ``Embodiment`` and its parts are
# frozen pydantic models whose sequences are tuples, so no caller can change what another sees.
_parsed: dict[tuple[str, str], tuple[tuple[int, int, int], Embodiment]] = {}


class _Listing(NamedTuple):
    """``embodiment_files()`` of one search path, valid while no searched folder's listing changes
    (a folder's mtime moves when a file is added to, removed from or renamed in it)."""

    folders: list[Path]
    stamps: tuple  # per folder: (mtime_ns, inode), None where absent
    files: dict[str, Path]
    resolved: dict[str, str]  # name -> realpath of its file


_listings: dict[tuple[str, str], _Listing] = {}  # keyed by ($UVLA_PROMPTS_PATH, working directory)
_caching = True


def _stamp(stat: os.stat_result) -> tuple[int, int, int]:
    return stat.st_mtime_ns, stat.st_size, stat.st_ino


def _cached_file(path: str | os.PathLike, resolved: str | None = None) -> Embodiment:
    """``load_embodiment_file(path)``, parsed once per file content."""
    if not _caching:
        return load_embodiment_file(path)
    resolved = os.path.realpath(path) if resolved is None else resolved
    key = (resolved, Path(path).stem)
    try:
        stamp = _stamp(os.stat(resolved))
    except OSError:  # gone or unreadable: the parser raises the usual error
        _parsed.pop(key, None)
        return load_embodiment_file(path)
    hit = _parsed.get(key)
    if hit is not None and hit[0] == stamp:
        return hit[1]
    body = load_embodiment_file(path)  # stat first: a write racing the read is caught next call
    _parsed[key] = (stamp, body)
    return body


def _folder_stamp(folder: Path) -> tuple[int, int] | None:
    try:
        stat = os.stat(folder)
    except OSError:
        return None
    return stat.st_mtime_ns, stat.st_ino


def _listing() -> _Listing:
    """The prompt folders' listing, rescanned only when one of them changes."""
    key = (os.environ.get(PROMPTS_PATH_ENV, ""), os.getcwd())
    hit = _listings.get(key)
    if _caching and hit is not None and hit.stamps == tuple(_folder_stamp(folder) for folder in hit.folders):
        return hit
    folders = prompt_dirs()
    stamps = tuple(_folder_stamp(folder) for folder in folders)  # before the scan, as for files
    found: dict[str, Path] = {}
    for folder in folders:
        if folder.is_dir():
            for file in sorted(folder.glob("*.yaml")):
                found.setdefault(file.stem, file)
    listing = _Listing(folders, stamps, found, {name: os.path.realpath(file) for name, file in found.items()})
    if _caching:
        _listings[key] = listing
    return listing


@contextmanager
def embodiment_cache_disabled() -> Iterator[None]:
    """Parse and scan on every call, as before the cache (``bench/data_path.py`` measures both)."""
    global _caching
    before, _caching = _caching, False
    try:
        yield
    finally:
        _caching = before


def clear_embodiment_cache() -> None:
    _parsed.clear()
    _listings.clear()


def embodiment_files() -> dict[str, Path]:
    """Every embodiment name -> its file; earlier folders of ``prompt_dirs()`` win."""
    return dict(_listing().files)  # a copy: the cached listing stays as scanned


def load_embodiment(name_or_path: str | os.PathLike) -> Embodiment:
    """An embodiment by name (searched in ``prompt_dirs()``) or by path to a YAML file.

    Each file is parsed once and re-read when it changes (see ``_cached_file``).
    """
    text = str(name_or_path)
    if text.endswith((".yaml", ".yml")) or os.sep in text:
        return _cached_file(text)
    listing = _listing()
    if text not in listing.files:
        raise unknown_name_error("embodiment", text, dict(listing.files))
    return _cached_file(listing.files[text], listing.resolved[text])


def list_embodiments() -> list[Embodiment]:
    listing = _listing()
    return [_cached_file(path, listing.resolved[name]) for name, path in listing.files.items()]


def shipped_embodiments() -> list[Embodiment]:
    """The embodiments of the shipped ``prompts/`` only: what a preset is checked against, so a
    user's unrelated (or broken) file in ./prompts never breaks a command that loads a preset."""
    return [_cached_file(path) for path in sorted(SHIPPED_PROMPTS_DIR.glob("*.yaml"))]


def max_channels(embodiments: Iterable[Embodiment] | None = None) -> int:
    """The largest action-channel count among the given (default: the shipped) embodiments."""
    embodiments = shipped_embodiments() if embodiments is None else embodiments
    return max((e.num_action_channels for e in embodiments), default=0)
