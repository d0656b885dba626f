"""One LeRobot dataset -> unified samples (model-agnostic, numpy).

A unified sample is a plain dict, the same for every embodiment:

=================  ==========================================================================
``prompt``         the embodiment sentence (``Embodiment.render_prompt``) for this frame's task
``images``         list of ``(view, uint8[h, w, 3])`` in the embodiment YAML's camera order
                   (empty when images are not loaded, e.g. for T2A)
``state``          float32 ``[K]`` normalised proprio, leading ``c_s`` channels
``state_mask``     bool ``[K]``
``actions``        float32 ``[H, K]`` normalised chunk of the next ``H_task`` native actions
``action_mask``    bool ``[H, K]``: leading ``c`` channels, steps inside the episode only
``embodiment``     embodiment name (``None`` for VL samples without a body)
``dataset``        dataset name (its key in the mixture's stats)
``task``           the raw instruction (``None`` for VL samples)
``loss``           ``"action"`` or ``"vl"``: which loss term the sample feeds
``vl_question``    VL samples: the question (else ``None``)
``vl_answer``      VL samples: the answer (else ``None``)
``draw``           the sampler position that produced the sample (``-1`` if none)
=================  ==========================================================================

The chunk label is the frame's ``action_plan`` when the dataset has one (``uvla collect``
records the scripted expert's chunk planned from each frame's state: a function of the state
alone, whatever noise the collection executed), its first ``H_task`` steps all valid. Otherwise
(recorded data, ``uvla data`` sets) it is the next ``H_task`` recorded actions: LeRobot's
``delta_timestamps={"action": [0, 1/fps, ...]}`` gathers them and reports ``action_is_pad`` for
steps past the episode end. LeRobot fills those steps by repeating the last action; we zero
them and mask them out instead, so no repeated action ever reaches the loss.
"""

from __future__ import annotations

import json
import os
import re
import threading
from collections.abc import Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from unified_vla.action_space import pack_actions, pack_state
from unified_vla.data.stats import DatasetStats
from unified_vla.data.writer import ACTION_KEY, ACTION_PLAN_KEY, EMBODIMENT_INFO_KEY, IMAGE_KEY_PREFIX, STATE_KEY, image_key
from unified_vla.embodiment import Embodiment, load_embodiment
from unified_vla.errors import ConfigError

TASK_PLACEHOLDER = "{task}"


def read_info(path: str | os.PathLike, source: str | None = None, field: str = "path") -> dict:
    """``meta/info.json`` of a LeRobot dataset, checked (``check_info``), or a ConfigError naming the file."""
    info_path = Path(path) / "meta" / "info.json"
    if not info_path.is_file():
        raise ConfigError(
            field, str(path),
            "no LeRobot dataset there (meta/info.json missing); create it first, e.g. with `uvla collect ... --out PATH`",
            source=source,
        )
    try:
        info = json.loads(info_path.read_text())
    except UnicodeDecodeError as err:
        raise ConfigError(field, str(info_path), f"is not UTF-8 text ({err.reason} at byte {err.start}); "
                          "write the dataset again", source=source) from None
    except ValueError as err:  # json.JSONDecodeError
        raise ConfigError(field, str(info_path), f"is not valid JSON ({err}); write the dataset again", source=source) from None
    except OSError as err:
        raise ConfigError(field, str(info_path), f"does not read ({err.strerror})", source=source) from None
    check_info(info, info_path, source, field.removesuffix(".path") if source else None)
    return info


MAX_FPS = 1000.0  # a recorded control rate above 1 kHz is a typo (or 1e300): its timestamps would all round to 0


def check_info(info: object, info_path: Path, source: str | None = None, named_by: str | None = None) -> None:
    """What LeRobot and uvla read from ``meta/info.json`` before a frame, checked first: LeRobot would otherwise
    fail deep inside (a traceback), read a v2.1 layout wrongly, or take ``total_episodes: 0`` as "not downloaded
    yet" and call the hub. Each error names the file and the field (``source`` / ``named_by``: the mixture file
    and entry that named the dataset, added to the message)."""
    def bad(name: str, value: object, allowed: str) -> ConfigError:
        return _info_error(name, value, allowed, info_path, source, named_by)

    if not isinstance(info, dict):
        raise bad("(top level)", type(info).__name__, "meta/info.json must hold a JSON object (LeRobot's info), "
                  f"not a JSON {type(info).__name__}; write the dataset again")
    version = info.get("codebase_version")
    major = re.fullmatch(r"v?(\d+)(\.\d+)*", version) if isinstance(version, str) else None
    if major is None or int(major.group(1)) != 3:
        raise bad("codebase_version", version, "uvla reads LeRobot v3 datasets (codebase_version v3.0); convert an older "
                  "one with lerobot's datasets/v30/convert_dataset_v21_to_v30.py --root DIR --push-to-hub=false")
    fps = info.get("fps")
    if not isinstance(fps, (int, float)) or isinstance(fps, bool) or not 0 < fps <= MAX_FPS:  # NaN fails too
        raise bad("fps", fps, f"the recorded rate in Hz: a number > 0 and <= {MAX_FPS:g}")
    features = info.get("features")
    if not isinstance(features, dict) or not features:
        raise bad("features", features, "an object of the dataset's features (name -> {dtype, shape})")
    for key, feature in features.items():
        if not isinstance(feature, dict):
            raise bad(f"features.{key}", feature, 'a feature is an object with its dtype and shape, e.g. '
                      '{"dtype": "image", "shape": [64, 64, 3]}')
        if not isinstance(feature.get("dtype"), str):
            raise bad(f"features.{key}.dtype", feature.get("dtype"), "a dtype name, e.g. float32, image, video")
        shape = feature.get("shape")
        if not isinstance(shape, (list, tuple)) or not shape or not all(
                isinstance(n, int) and not isinstance(n, bool) and n > 0 for n in shape):
            raise bad(f"features.{key}.shape", shape, "each feature needs a shape: a list of sizes > 0")
    counts = {name: info.get(name) for name in ("total_episodes", "total_frames")}
    for name, value in counts.items():
        if not isinstance(value, int) or isinstance(value, bool) or value < 0:
            raise bad(name, value, "a count: an integer >= 0")
    if counts["total_episodes"] == 0 or counts["total_frames"] < counts["total_episodes"]:
        raise bad("total_episodes", counts["total_episodes"], f"with total_frames {counts['total_frames']}: a dataset "
                  "holds at least one episode, each of at least one frame; write the dataset again")


def _info_error(name: str, value: object, allowed: str, info_path: Path, source: str | None,
                named_by: str | None) -> ConfigError:
    """A ConfigError for field ``name`` of ``info_path``, naming the mixture entry that named the dataset, if any."""
    entry = f" (the dataset of {named_by}{' in ' + source if source else ''})" if named_by else ""
    return ConfigError(name, value, allowed + entry, source=str(info_path))


# What LeRobot opens to read a local dataset; when one is missing it asks the Hugging Face Hub for the dataset.
REQUIRED_FILES = (("meta/tasks.parquet", "file"), ("meta/episodes", "parquet folder"), ("data", "parquet folder"))


def check_local_files(path: Path, source: str | None = None, field: str = "path", shown_as: Path | None = None) -> None:
    """Every file LeRobot needs is there, or one line naming the first missing one: LeRobot's answer to a
    missing file is to download the dataset from the hub (``uvla/<folder>``), failing with a connection error."""
    shown = shown_as or path
    for name, kind in REQUIRED_FILES:
        there = (path / name).is_file() if kind == "file" else any((path / name).glob("*/*.parquet"))
        if not there:
            what = "is missing" if kind == "file" or not (path / name).exists() else "holds no chunk-*/file-*.parquet"
            raise ConfigError(field, str(shown / name), f"{what}: this LeRobot dataset is incomplete (uvla never "
                              "downloads one); write it again (a `uvla collect` dataset: collect it again with --overwrite)",
                              source=source)


class _HubCall(Exception):
    """LeRobot tried to reach the Hugging Face Hub (``lerobot_never_downloads``)."""


_guard = threading.Lock()
_guard_depth = 0
_guard_saved: tuple = ()


@contextmanager
def lerobot_never_downloads():
    """While LeRobot opens a dataset, its two ways to the hub (``get_safe_version``, which lists the repo's
    refs, and ``snapshot_download``) raise ``_HubCall`` instead: a local dataset LeRobot finds incomplete
    (fewer episodes in data/ than meta/ records, a missing video) fails here, offline, instead of
    downloading or timing out. Reentrant and thread-safe (the last one out puts LeRobot's functions back)."""
    global _guard_depth, _guard_saved
    import lerobot.datasets.lerobot_dataset as module

    def refuse(*args, **kwargs):
        raise _HubCall()

    with _guard:
        if _guard_depth == 0:
            _guard_saved = (module.get_safe_version, module.snapshot_download)
            module.get_safe_version = module.snapshot_download = refuse
        _guard_depth += 1
    try:
        yield
    finally:
        with _guard:
            _guard_depth -= 1
            if _guard_depth == 0:
                module.get_safe_version, module.snapshot_download = _guard_saved


def open_local_lerobot(path: str | os.PathLike, repo_id: str | None = None, *, cls=None, info: dict | None = None,
                       source: str | None = None, field: str = "path", shown_as: str | os.PathLike | None = None,
                       **kwargs):
    """``cls(repo_id, root=path, **kwargs)`` (default ``LeRobotDataset``) for a dataset on this disk, never the hub:
    its info checked (unless the caller passes the ``info`` it checked), its files checked, and LeRobot opened
    under ``lerobot_never_downloads``. Every problem is one ConfigError naming ``field`` and the file
    (``shown_as``: the path to name, when ``path`` is a copy of it)."""
    path = Path(path)
    shown = Path(shown_as) if shown_as is not None else path
    if info is None:
        info = read_info(path, source, field)
    check_local_files(path, source, field, shown)
    if cls is None:
        from lerobot.datasets.lerobot_dataset import LeRobotDataset as cls
    with unreadable_dataset_is_config_error(shown, source, field):
        try:
            with lerobot_never_downloads():
                dataset = cls(repo_id or f"uvla/{shown.name}", root=path, **kwargs)
        except _HubCall:
            raise ConfigError(field, str(shown), f"LeRobot finds this dataset incomplete ({_what_is_missing(path, info)}) "
                              "and would download it from the Hugging Face Hub, which uvla never does; write it again "
                              "(a `uvla collect` dataset: collect it again with --overwrite)", source=source) from None
        if kwargs.get("episodes") is None:  # a subset of the episodes holds fewer rows than the whole dataset
            dataset._ensure_hf_dataset_loaded()  # every parquet file of data/ opened now
            check_frame_count(info, len(dataset.hf_dataset), shown / "meta" / "info.json", source,
                              field.removesuffix(".path") if source else None)
    return dataset


def check_frame_count(info: dict, stored: int, info_path: Path, source: str | None = None,
                      named_by: str | None = None) -> None:
    """``total_frames`` of ``meta/info.json`` is the number of rows data/ holds: LeRobot believes the info (its
    ``num_frames``, a dataset's length), so a larger count would be sampled past the last row (IndexError; 10**16:
    np.arange asks for PiB) and a smaller one would leave the frames past it silently unused."""
    recorded = info["total_frames"]
    if recorded != stored:
        raise _info_error("total_frames", recorded, f"must equal the {stored} frames its data files (data/*/*.parquet) "
                          "hold; write the dataset again (a `uvla collect` dataset: "
                          "collect it again with --overwrite)", info_path, source, named_by)


def _what_is_missing(path: Path, info: dict) -> str:
    """Why LeRobot wanted the hub for a dataset whose required files are all there (best effort)."""
    import pyarrow.parquet as pq

    try:
        present: set[int] = set()
        for file in path.glob("data/*/*.parquet"):
            present.update(pq.read_table(file, columns=["episode_index"]).column("episode_index").to_pylist())
        wanted = int(info["total_episodes"])
        lost = sorted(set(range(wanted)) - present)
        if lost:
            return (f"meta/info.json records {wanted} episodes, data/ holds {len(present & set(range(wanted)))}: "
                    f"episode {lost[0]}{' and others' if len(lost) > 1 else ''} missing")
        videos = [key for key, feature in info["features"].items() if feature.get("dtype") == "video"]
        if videos:
            episodes = pq.ParquetDataset(sorted(path.glob("meta/episodes/*/*.parquet"))).read().to_pydict()
            for key in videos:
                for chunk, file in zip(episodes[f"videos/{key}/chunk_index"], episodes[f"videos/{key}/file_index"]):
                    name = info["video_path"].format(video_key=key, chunk_index=chunk, file_index=file)
                    if not (path / name).is_file():
                        return f"{name} is missing"
    except Exception:  # noqa: BLE001 - a diagnosis only: the refusal stands whatever it finds
        pass
    return "a file it reads is missing or short"


def resolve_embodiment(info: dict, requested: str | None, source: str | None, field: str) -> Embodiment:
    """The embodiment named by the caller and/or the dataset metadata; they must agree."""
    recorded = info.get(EMBODIMENT_INFO_KEY)
    if requested and recorded and requested != recorded:
        raise ConfigError(field, requested, f"the dataset records embodiment '{recorded}' in meta/info.json", source=source)
    name = requested or recorded
    if not name:
        raise ConfigError(field, None, f"name the embodiment (the dataset has no '{EMBODIMENT_INFO_KEY}' in meta/info.json)", source=source)
    try:
        return load_embodiment(name)
    except ConfigError as err:
        raise ConfigError(field, name, err.allowed, source=source, suggestions=err.suggestions) from None


def fill_template(template: str, task: str) -> str:
    return template.replace(TASK_PLACEHOLDER, task)


@dataclass(frozen=True)
class DatasetFit:
    """What ``check_dataset_fits_prompt`` read from ``meta/info.json`` (no frame is opened)."""

    info: dict
    embodiment: Embodiment
    action_width: int
    state_width: int | None
    image_keys: dict[str, str]  # prompt view -> the dataset's image key
    fps: float


def check_dataset_fits_prompt(path: str | os.PathLike, embodiment: str | None = None, cameras: dict[str, str] | None = None,
                              source: str | None = None, field_prefix: str = "") -> DatasetFit:
    """Does this dataset fit its embodiment prompt (action and state widths, cameras)? Checked from
    ``meta/info.json`` alone, before any training; each error names the prompt file to fix (or the
    mixture entry's field). ``uvla data check`` runs it for every dataset of a mixture."""
    from unified_vla.embodiment import embodiment_files

    def field(name: str) -> str:  # e.g. "datasets[2].path" when named by a mixture file
        return f"{field_prefix}.{name}" if field_prefix else name

    path = Path(path)
    info = read_info(path, source, field("path"))
    body = resolve_embodiment(info, embodiment, source, field("embodiment"))
    prompt_file = embodiment_files().get(body.name, f"prompts/{body.name}.yaml")
    features = info.get("features", {})
    width = _feature_width(features, ACTION_KEY)
    if width is None:
        raise ConfigError(field("path"), str(path), f"the dataset has no '{ACTION_KEY}' feature", source=source)
    if width != body.num_action_channels:
        raise ConfigError(
            field("embodiment"), body.name,
            f"{prompt_file} declares {body.num_action_channels} action channels but the dataset's '{ACTION_KEY}' "
            f"is {width} wide: fix action_channels there (or bind another embodiment)", source=source,
        )
    state_width = _feature_width(features, STATE_KEY)
    if state_width is not None and state_width != body.num_state_channels:
        raise ConfigError(
            field("embodiment"), body.name,
            f"{prompt_file} declares {body.num_state_channels} state channels but the dataset's '{STATE_KEY}' "
            f"is {state_width} wide: fix state_channels there", source=source,
        )
    fps = info["fps"]  # a number in (0, MAX_FPS] (check_info)
    # checked even when no image is loaded (T2A, data stats): a prompt that does not fit fails now
    keys = camera_keys(body, cameras, features, path, source, field("cameras"))
    return DatasetFit(info, body, width, state_width, keys, float(fps))


def declared_range_warnings(path: str | os.PathLike, fit: DatasetFit) -> list[str]:
    """One line per channel whose declared ``range`` its data leave: the data's q01..q99 (the quantiles the
    normaliser uses, over every frame) not inside ``[low, high]``. ``uvla data check`` prints them.

    Why: a policy's outputs are clipped to the declared range, so a range that the data leave -- most often a
    unit mismatch (a gripper declared [0, 1] but recorded 0..100, degrees declared as radians) -- would cut
    every chunk to its edge without a word. A warning, not an error: a range narrower than what was recorded
    may be what the body can do. Reads the action / state columns of ``data/*.parquet`` (no frame decoded),
    and only when the prompt declares a range; ``check_dataset_fits_prompt`` itself reads ``meta/info.json``
    alone, as it runs on every open of the dataset."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    from unified_vla.embodiment import embodiment_files

    body = fit.embodiment
    columns = [(ACTION_KEY, "action", body.action_channels)]
    if fit.state_width is not None:
        columns.append((STATE_KEY, "state", body.state_channels))
    columns = [(key, kind, channels) for key, kind, channels in columns if any(c.range is not None for c in channels)]
    files = sorted(Path(path).glob("data/*/*.parquet"))
    if not columns or not files:
        return []
    prompt_file = embodiment_files().get(body.name, f"prompts/{body.name}.yaml")
    table = pa.concat_tables([pq.read_table(file, columns=[key for key, _, _ in columns]) for file in files])
    lines = []
    for key, kind, channels in columns:
        column = table.column(key).combine_chunks()
        values = column.flatten().to_numpy(zero_copy_only=False).reshape(len(column), -1).astype(np.float64)
        if values.shape[0] == 0:
            continue
        q01, q99 = np.quantile(values, 0.01, axis=0), np.quantile(values, 0.99, axis=0)
        for i, channel in enumerate(channels):
            if channel.range is None:
                continue
            low, high = channel.range
            slack = 1e-6 * max(1.0, abs(low), abs(high))  # float32 storage of a value at the very edge
            if q01[i] < low - slack or q99[i] > high + slack:
                lines.append(f"{kind} channel '{channel.name}': its data (q01..q99 = [{q01[i]:.4g}, {q99[i]:.4g}] "
                             f"{channel.unit}) lie outside its declared range [{low:g}, {high:g}] in {prompt_file}: "
                             "a policy's outputs are clipped to that range; check the channel's unit or its range")
    return lines


class LeRobotSource:
    """Unified samples from one LeRobot dataset, normalised with that dataset's own stats.

    ``source`` / ``field_prefix`` say where the dataset was named (a mixture file and its
    ``datasets[i]``), so every error points at the line the user has to fix.
    """

    loss = "action"

    def __init__(
        self,
        path: str | os.PathLike,
        *,
        name: str | None = None,
        embodiment: str | None = None,
        horizon: int = 16,
        action_dim: int = 32,
        normalization: str = "quantile",
        with_images: bool = True,
        image_size: int | None = None,
        instructions: Sequence[str] = (),
        episode_frames: tuple[int, int] | None = None,
        cameras: dict[str, str] | None = None,
        supervised_horizon: str = "chunk",
        seed: int = 0,
        source: str | None = None,
        field_prefix: str = "",
    ) -> None:
        self.path = Path(path)
        self.name = name or self.path.name
        def field(name: str) -> str:  # e.g. "datasets[2].path" when named by a mixture file
            return f"{field_prefix}.{name}" if field_prefix else name

        fit = check_dataset_fits_prompt(self.path, embodiment, cameras, source, field_prefix)
        info, body, width = fit.info, fit.embodiment, fit.action_width
        self.embodiment = body
        features = info.get("features", {})
        self.fps = fit.fps
        self.synthetic = bool(info.get("uvla_synthetic", False))  # generated, not recorded: say so
        self.has_state = fit.state_width is not None
        self.views = body.cameras
        self.image_keys = fit.image_keys  # view -> the dataset key its frames are stored under
        for i, template in enumerate(instructions):
            if TASK_PLACEHOLDER not in template:
                raise ConfigError(field(f"instructions[{i}]"), template, f"a template must contain {TASK_PLACEHOLDER}", source=source)
        self.instructions = tuple(instructions)
        self.horizon, self.action_dim = int(horizon), int(action_dim)
        if supervised_horizon not in ("chunk", "horizon"):
            raise ConfigError("action.supervised_horizon", supervised_horizon, "one of: chunk, horizon")
        # H_task: the embodiment's chunk (Qwen-VLA), or all H steps (openpi's pi0); with H steps
        # the label is the next H recorded actions and LeRobot's repeat of the last one fills the
        # steps past the episode end (mask 0 there; a "mean" loss trains on them, as openpi does)
        self.fill_past_end = supervised_horizon == "horizon"
        self.steps = self.horizon if self.fill_past_end else min(body.chunk_size, self.horizon)
        plan = features.get(ACTION_PLAN_KEY)
        if plan is not None and plan["shape"][0] < self.steps and self.fill_past_end:
            plan = None  # the recorded plan is one chunk long: train on the recorded actions instead
        self.has_plan = plan is not None
        if self.has_plan and (len(plan["shape"]) != 2 or plan["shape"][0] < self.steps or plan["shape"][1] != width):
            raise ConfigError(
                field("path"), str(path),
                f"its '{ACTION_PLAN_KEY}' is {list(plan['shape'])}; {body.name} needs [>= {self.steps}, {width}]",
                source=source,
            )
        self.with_images = with_images
        self.image_size = image_size
        self.seed = int(seed)
        self.normalization = normalization

        # Video-stored views decode through torchcodec (LeRobot's pyav path calls torchvision's
        # VideoReader, which torchvision 0.29 removed); only the views the prompt feeds are decoded.
        videos = [key for key in self.image_keys.values() if with_images and features[key].get("dtype") == "video"]
        if videos:
            check_video_decoding(self.path / _first_video_file(info, videos[0]), source, field("path"))
        self.lerobot = open_local_lerobot(
            self.path, info.get("repo_id", f"uvla/{self.path.name}"), cls=_selected_videos_class(), info=info,
            source=source, field=field("path"),
            # the chunk of recorded next actions, only when there is no plan to train on instead
            delta_timestamps=None if self.has_plan else {ACTION_KEY: [h / self.fps for h in range(self.steps)]},
            video_backend="torchcodec" if videos else "pyav",  # naming a backend skips LeRobot's probe
        )
        with unreadable_dataset_is_config_error(self.path, source, field("path")):
            self.lerobot._ensure_hf_dataset_loaded()  # every parquet file opened now, not in a worker later
        self.lerobot.decoded_video_keys = tuple(videos)
        if not with_images:  # T2A: never decode an image
            keep = [c for c in self.lerobot.hf_dataset.column_names if not c.startswith(IMAGE_KEY_PREFIX)]
            self.lerobot.hf_dataset = self.lerobot.hf_dataset.select_columns(keep)
        # LeRobot turns each PNG into a float [3, h, w] tensor; we want the uint8 [h, w, 3] it came
        # from, so decode straight to uint8 (same values, no float round trip, ~2x faster at 224).
        self.lerobot.hf_dataset.set_transform(_to_torch_keeping_uint8_images)
        self.stats = self._compute_stats()  # of the whole dataset, also under an episode_frames window
        self.rows = self._rows_in_window(episode_frames, source, field("episode_frames"))  # [N_used] table rows
        self.action_normalizer = self.stats.action_normalizer(normalization)
        self.state_normalizer = self.stats.state_normalizer(normalization)

    # ---- sizes ----------------------------------------------------------------------------
    def __len__(self) -> int:
        return len(self.rows)

    @property
    def num_episodes(self) -> int:
        return self.lerobot.num_episodes

    def _rows_in_window(self, window: tuple[int, int] | None, source: str | None, field: str) -> np.ndarray:
        """The table rows this source samples: all, or those whose in-episode index is in the window."""
        if window is None:
            return np.arange(self.lerobot.num_frames)
        start, stop = window
        table = self.lerobot.hf_dataset.select_columns(["frame_index"]).with_format("arrow")[:]
        in_episode = table.column("frame_index").to_numpy()  # [N], the index inside its episode
        rows = np.flatnonzero((in_episode >= start) & (in_episode < stop))
        if len(rows) == 0:
            raise ConfigError(field, [start, stop], f"no frame of {self.path} lies in it (its longest episode has "
                              f"{int(in_episode.max()) + 1} frames)", source=source)
        return rows

    # ---- stats ----------------------------------------------------------------------------
    def raw_column(self, key: str) -> np.ndarray:
        """The native ``[N, width]`` float64 column, straight from the Arrow table."""
        table = self.lerobot.hf_dataset.select_columns([key]).with_format("arrow")[:]  # no image is decoded
        column = table.column(key).combine_chunks()
        values = column.flatten().to_numpy(zero_copy_only=False)
        return values.reshape(len(column), -1).astype(np.float64)

    def _compute_stats(self) -> DatasetStats:
        return DatasetStats.from_arrays(
            self.name, self.embodiment.name, self.raw_column(ACTION_KEY),
            self.raw_column(STATE_KEY) if self.has_state else None, self.num_episodes, fps=self.fps,
        )

    # ---- samples --------------------------------------------------------------------------
    def instruction(self, task: str, draw: int) -> str:
        """The frame's task, or one of the mixture's templates chosen by the draw (reproducible)."""
        if not self.instructions or draw < 0:
            return task
        pick = int(np.random.default_rng([self.seed, draw, 7]).integers(len(self.instructions)))
        return fill_template(self.instructions[pick], task)

    def sample(self, index: int, draw: int = -1) -> dict:
        item = self.lerobot[int(self.rows[index])]
        if self.has_plan:
            native = item[ACTION_PLAN_KEY].numpy()[: self.steps]  # [H_task, c], planned from this state
            is_pad = np.zeros(self.steps, bool)
        else:
            native = item[ACTION_KEY].numpy()  # [H_task, c] (LeRobot repeats the last action past the end)
            is_pad = item[f"{ACTION_KEY}_is_pad"].numpy()  # [H_task]
        valid = int((~is_pad).sum())
        if valid == 0 or is_pad[:valid].any():
            raise RuntimeError(f"{self.name}[{index}]: padding must be trailing, got {is_pad.tolist()}")
        kept = native if self.fill_past_end else native[:valid]  # [H_task or valid, c]
        normalised = self.action_normalizer.normalize(kept).astype(np.float32)
        actions, action_mask = pack_actions(normalised, self.horizon, self.action_dim)  # [H, K] x2
        action_mask[valid:] = False  # steps past the episode end are never valid data
        if self.has_state:
            state_native = item[STATE_KEY].numpy()[None]  # [1, c_s]
            state, state_mask = pack_state(self.state_normalizer.normalize(state_native)[0].astype(np.float32), self.action_dim)
        else:
            state, state_mask = np.zeros(self.action_dim, np.float32), np.zeros(self.action_dim, bool)
        task = item["task"]
        images = []
        if self.with_images:
            images = [(view, to_uint8_image(item[self.image_keys[view]], self.image_size)) for view in self.views]
        return {
            "prompt": self.embodiment.render_prompt(self.instruction(task, draw), fps=self.fps, chunk_size=self.steps),
            "images": images,
            "state": state,
            "state_mask": state_mask,
            "actions": actions,
            "action_mask": action_mask,
            "embodiment": self.embodiment.name,
            "dataset": self.name,
            "task": task,
            "loss": "action",
            "vl_question": None,
            "vl_answer": None,
            "draw": int(draw),
        }

    def __getitem__(self, index: int) -> dict:
        return self.sample(index)


def _to_torch_keeping_uint8_images(batch: dict) -> dict:
    """LeRobot's ``hf_transform_to_torch``, except images stay uint8 ``[h, w, 3]`` numpy arrays."""
    import torch
    from PIL import Image

    for key, values in batch.items():
        first = values[0]
        if isinstance(first, Image.Image):
            batch[key] = [np.array(image.convert("RGB")) for image in values]
        elif first is not None:
            batch[key] = [v if isinstance(v, str) else torch.tensor(v) for v in values]
    return batch


def to_uint8_image(image, size: int | None = None) -> np.ndarray:
    """A uint8 ``[h, w, 3]`` array (or LeRobot's float ``[3, h, w]`` in [0, 1]) -> uint8 ``[size, size, 3]``.

    The float form is ``uint8 / 255``, so rounding back is exact. A non-square frame keeps its
    aspect ratio: resized to fit, then padded with black (``letterbox_geometry``, as openpi's
    ``resize_with_pad``), exactly as the processor does with a frame it is handed at inference.
    """
    from unified_vla.images import letterbox_geometry

    array = image.numpy() if hasattr(image, "numpy") else np.asarray(image)
    if array.dtype != np.uint8:
        array = np.clip(np.rint(array * 255.0), 0, 255).astype(np.uint8).transpose(1, 2, 0)  # [h, w, 3]
    if size is not None and array.shape[:2] != (size, size):
        from PIL import Image

        height, width, top, left = letterbox_geometry(array.shape[0], array.shape[1], size)
        resized = np.asarray(Image.fromarray(array).resize((width, height), Image.BILINEAR))
        if (height, width) == (size, size):
            array = resized
        else:
            array = np.zeros((size, size, 3), np.uint8)
            array[top: top + height, left: left + width] = resized
    return np.require(array, requirements=["C", "W"])  # PIL gives read-only views; torch wants writable


def camera_keys(body: Embodiment, cameras: dict[str, str] | None, features: dict, path: Path,
                source: str | None, field: str) -> dict[str, str]:
    """Each prompt view -> the dataset's image key (the mixture's ``cameras`` map, else
    ``observation.images.<view>``); an error that names the prompt file and the mixture entry."""
    from unified_vla.embodiment import embodiment_files

    prompt_file = embodiment_files().get(body.name, f"prompts/{body.name}.yaml")
    stored = [key for key, feature in features.items() if feature.get("dtype") in ("image", "video")]
    cameras = dict(cameras or {})
    for view, key in cameras.items():
        if view not in body.cameras:
            raise ConfigError(f"{field}.{view}", key, f"'{view}' is not a camera of {body.name} ({prompt_file} names "
                              f"{list(body.cameras)}); map the prompt's views", source=source)
        full = key if key in features else image_key(key) if image_key(key) in features else None
        if full is None or full not in stored:
            raise ConfigError(f"{field}.{view}", key, f"{path} has no image feature of that name; its cameras: "
                              f"{stored or 'none'}", source=source)
        cameras[view] = full
    keys = {view: cameras.get(view, image_key(view)) for view in body.cameras}
    missing = [view for view, key in keys.items() if key not in stored]
    if missing:
        example = ", ".join(f"{v}: {k}" for v, k in zip(missing, [k for k in stored if k not in keys.values()]))
        raise ConfigError(
            field, cameras or None,
            f"{prompt_file} names cameras {list(body.cameras)} but {path} has no {[keys[v] for v in missing]} "
            f"(its cameras: {stored or 'none'}); rename the prompt's cameras after the dataset's, or map them "
            f"in this mixture entry: cameras: {{{example or missing[0] + ': observation.images.NAME'}}}",
            source=source,
        )
    return keys


@contextmanager
def unreadable_dataset_is_config_error(path: Path, source: str | None, field: str):
    """A truncated or corrupt parquet / metadata file becomes one line naming the dataset and what to do."""
    import pyarrow
    from datasets.exceptions import DatasetsError

    try:
        yield
    except ConfigError:
        raise
    except (pyarrow.ArrowException, DatasetsError, OSError, ValueError, KeyError) as err:
        cause = err.__cause__ if isinstance(err, DatasetsError) and err.__cause__ is not None else err
        first = (str(cause).splitlines() or [""])[0][:200]
        raise ConfigError(field, str(path), f"a file of this LeRobot dataset does not read ({type(cause).__name__}: "
                          f"{first}); it was not written completely or is damaged: write it again (a "
                          "`uvla collect` dataset: collect it again with --overwrite)", source=source) from None


def _first_video_file(info: dict, video_key: str) -> str:
    """The path (relative to the dataset root) of the first file of a video key, per info.json's pattern."""
    pattern = info.get("video_path", "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4")
    return pattern.format(video_key=video_key, chunk_index=0, file_index=0, episode_chunk=0, episode_index=0)


def check_video_decoding(video_file: Path, source: str | None, field: str) -> None:
    """Open one video with torchcodec now, so a missing FFmpeg is one clear line, not a traceback in a worker."""
    try:
        from torchcodec.decoders import VideoDecoder

        VideoDecoder(str(video_file))  # not LeRobot's cached decoder: a DataLoader worker forked later must open its own
    except ImportError as err:
        raise ConfigError(field, str(video_file), f"a video dataset needs torchcodec ({err}); run `make setup`", source=source) from None
    except RuntimeError as err:
        if "libtorchcodec" in str(err) or "FFmpeg" in str(err):
            raise ConfigError(field, str(video_file), "decoding video needs the FFmpeg libraries: "
                              f"apt-get install {FFMPEG_PACKAGES} (make setup installs them when run as root)",
                              source=source) from None
        raise ConfigError(field, str(video_file), f"this video does not decode: {str(err).splitlines()[0]}", source=source) from None


# The Debian 12 packages of FFmpeg 5 that torchcodec loads (any of FFmpeg 4-8 works).
FFMPEG_PACKAGES = "libavutil57 libavcodec59 libavformat59 libavdevice59 libavfilter8 libswscale6 libswresample4"


def _selected_videos_class():
    if "SelectedVideosDataset" in globals():
        return globals()["SelectedVideosDataset"]
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    class SelectedVideosDataset(LeRobotDataset):
        """LeRobot's dataset, decoding only the video keys the prompt feeds (none for T2A): LeRobot
        decodes every video key of every frame it is asked for."""

        decoded_video_keys: tuple[str, ...] = ()

        def _get_query_timestamps(self, current_ts, query_indices=None):
            wanted = super()._get_query_timestamps(current_ts, query_indices)
            return {key: stamps for key, stamps in wanted.items() if key in self.decoded_video_keys}

    SelectedVideosDataset.__module__ = __name__  # picklable by name (module __getattr__ below)
    globals()["SelectedVideosDataset"] = SelectedVideosDataset
    return SelectedVideosDataset


def __getattr__(name: str):
    """``SelectedVideosDataset`` is made on first use: importing lerobot costs seconds."""
    if name == "SelectedVideosDataset":
        return _selected_videos_class()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")



def _feature_width(features: dict, key: str) -> int | None:
    if key not in features:
        return None
    shape = features[key]["shape"]
    return int(shape[0]) if len(shape) == 1 else int(np.prod(shape))
