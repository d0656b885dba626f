"""Scripted-expert demonstrations written as a LeRobot (v3) dataset (the engine of ``uvla collect``).

Layout (the one ``unified_vla.data`` reads): ``observation.images.<view>`` (dtype ``image``,
not video), ``observation.state``, ``action`` (native channels), ``action_plan`` (the expert's chunk
planned from the frame's state, ``[chunk_size, c]``), the instruction as the frame's task, ``next.reward`` / ``next.done`` / ``next.success``; ``meta/info.json`` records
``uvla_embodiment``, the env id, split, resolution, expert noise and each episode's seed.

Diversity without label noise (DART-style): with ``--noise s`` the *executed* action is the
expert's plus Gaussian noise of ``s`` times each channel's half-range (gripper channels
excepted), while the *recorded* action is the expert's clean action for the state visited, and the
recorded plan is the chunk the expert would execute from there. The plan is the chunk label: the
next actions *recorded along the noisy path* depend on noise still to come (measured at noise 0.3
on MobileNav: their turn differs from the plan's by 0.10 rad rms, as much as the turns vary
inside a chunk; at 0.1 on the tabletop the gripper differs by 0.43 rms), so as labels they
would teach noise. Without noise the two agree. Only successful episodes
are kept unless ``--keep-failures``. Episodes are written in seed order, so the dataset is the
same for any ``--num-envs``.
"""

from __future__ import annotations

import json
import os
import shutil
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from unified_vla.disk_space import disk_full, free_text
from unified_vla.errors import ConfigError

FRAME_EXTRA_FEATURES = {
    "next.reward": {"dtype": "float32", "shape": (1,), "names": None},
    "next.done": {"dtype": "bool", "shape": (1,), "names": None},
    "next.success": {"dtype": "bool", "shape": (1,), "names": None},
}
ENV_INFO_KEY = "uvla_env"
SEEDS_INFO_KEY = "uvla_episode_seeds"
PAIRED_INFO_KEY = "uvla_paired"  # collected with --paired: every room once per target
TARGETS_INFO_KEY = "uvla_episode_targets"  # per episode, the target index its reset named (paired only)


@dataclass
class CollectSummary:
    root: Path
    env_id: str
    embodiment: str
    episodes_written: int
    frames_written: int
    attempts: int
    successes: int
    seeds: list[int] = field(default_factory=list)
    targets: list[int | None] = field(default_factory=list)  # per written episode (None: not paired)

    @property
    def expert_success_rate(self) -> float:
        return self.successes / max(self.attempts, 1)


def collected_episodes(root: str | Path) -> int | None:
    """Episodes of the finished collection at ``root``; None if there is none or it was interrupted.

    ``collect`` writes the episode seeds near the end, so a dataset without them did not finish;
    its file manifest (``MANIFEST_FILE``, written last) says whether every file is still whole.
    """
    try:
        info = json.loads((Path(root) / "meta" / "info.json").read_text())
    except (OSError, ValueError):  # missing or torn: not a finished collection
        return None
    seeds = info.get(SEEDS_INFO_KEY) if isinstance(info, dict) else None
    return len(seeds) if isinstance(seeds, list) else None


def collect(
    env_id: str,
    episodes: int,
    out: str | Path,
    seed: int | None = None,
    noise: float = 0.0,
    split: str = "train",
    resolution: int = 64,
    num_envs: int = 1,
    overwrite: bool = False,
    append: bool = False,
    keep_failures: bool = False,
    rerun: str | Path | None = None,
    repo_id: str | None = None,
    show_progress: bool = False,
    paired: bool = False,
) -> CollectSummary:
    """Run the env's expert for ``episodes`` kept episodes and write them to ``out``.

    ``paired``: every room (episode seed) is collected once per target its split may name (``reset(options=
    {"target": k})``: the same layout, start pose and wording, another landmark / cube and square), so no room
    is seen with one instruction only and the image alone never predicts the demonstration.

    ``append`` is transactional: the episodes are added to a copy of the dataset beside it, which replaces
    it in one atomic rename once complete (info, seeds and stats written). Killed at any point, the
    dataset is the one before; the next collect on it removes the copy (``roll_back_interrupted_appends``).
    The dataset folder is locked for the whole write, copy and swap included (``dataset_write_lock``): a second
    writer is refused in one line naming the folder and the first one's PID, never left to lose episodes.
    """
    from unified_vla.data.writer import ACTION_KEY, ACTION_PLAN_KEY, STATE_KEY, dataset_write_lock, image_key
    from unified_vla.embodiment import load_embodiment
    from unified_vla.envs import suite_spec
    from unified_vla.envs.base import TARGETED_ENVS, check_split
    from unified_vla.envs.rendering import check_resolution

    spec = suite_spec(env_id)
    body = load_embodiment(spec.embodiment)
    if paired and env_id not in TARGETED_ENVS:
        raise ConfigError("--paired", env_id, f"its instruction names no target among alternatives; envs with "
                          f"paired collection: {', '.join(TARGETED_ENVS)}")
    if episodes < 1:
        raise ConfigError("episodes", episodes, "at least 1")
    if not 0.0 <= noise <= 1.0:
        raise ConfigError("noise", noise, "a fraction of each channel's half-range, in [0, 1]")
    check_split(split)
    height, width = check_resolution(resolution)
    root = Path(out)
    repo_id = repo_id or f"uvla/{root.name}"

    features: dict[str, Any] = {
        image_key(view): {"dtype": "image", "shape": (height, width, 3), "names": ["height", "width", "channel"]}
        for view in body.cameras
    }
    features[STATE_KEY] = {"dtype": "float32", "shape": (body.num_state_channels,), "names": [c.name for c in body.state_channels]}
    features[ACTION_KEY] = {"dtype": "float32", "shape": (body.num_action_channels,), "names": list(body.action_names)}
    features[ACTION_PLAN_KEY] = {"dtype": "float32", "shape": (body.chunk_size, body.num_action_channels), "names": None}
    features.update(FRAME_EXTRA_FEATURES)

    if root.exists() and not root.is_dir():
        raise ConfigError("--out", str(root), "is a file, not a dataset folder; choose a folder path")
    # one writer per dataset, from the first look inside to the swap: two appends each copied the same dataset
    # and the second swap threw the first's episodes away; two fresh collects kept only the last one
    with dataset_write_lock(root):
        return _collect_locked(root, env_id, episodes, seed, noise, split, height, width, num_envs, overwrite, append,
                               keep_failures, rerun, repo_id, show_progress, features, body, paired)


def _collect_locked(root: Path, env_id, episodes, seed, noise, split, height, width, num_envs, overwrite, append,
                    keep_failures, rerun, repo_id, show_progress, features, body, paired) -> CollectSummary:
    """``collect`` once it holds the dataset's lock: decide fresh / overwrite / append, write beside the
    dataset, swap the result in."""
    from unified_vla.data.dataset import check_info, open_local_lerobot

    previous_seeds: list[int] = []
    previous_targets: list[int] = []
    dataset = None
    target = root  # where the dataset ends up; an append writes a copy (root) and swaps it in at the end
    roll_back_interrupted_appends(root)
    if root.exists() and any(root.iterdir()):
        if overwrite and append:
            raise ConfigError("--overwrite/--append", "both", "choose one")
        info_path = root / "meta" / "info.json"
        if not info_path.is_file():
            raise ConfigError("--out", str(root), "exists and is not a LeRobot dataset; refusing to touch it")
        try:
            info = json.loads(info_path.read_text())
        except (OSError, ValueError) as err:
            raise ConfigError("--out", str(info_path), f"is not readable JSON ({err}); refusing to touch the dataset") from None
        if overwrite:  # the old dataset stays in place until the new one is complete
            root = _staging_folder(target)
        elif append:
            check_info(info, info_path)
            _check_appendable(info, root, env_id, body.name, features)
            if bool(info.get(PAIRED_INFO_KEY, False)) != paired:
                raise ConfigError("--paired", paired, f"the dataset at {root} was collected "
                                  f"{'with' if info.get(PAIRED_INFO_KEY) else 'without'} --paired; append the same way")
            previous_targets = list(info.get(TARGETS_INFO_KEY, []))
            if collected_episodes(root) is None:
                raise ConfigError("--append", str(root), f"the dataset is an interrupted collection (no {SEEDS_INFO_KEY} "
                                  "in meta/info.json): collect it again with --overwrite")
            previous_seeds = list(info.get(SEEDS_INFO_KEY, []))
            try:
                root = _staging_copy(target)
            except OSError as err:  # shutil.Error too: the copy filled the disk, or could not be made
                full = _disk_full_error(err, target)
                shutil.rmtree(_staging_path(target), ignore_errors=True)
                if full is None:
                    raise
                raise full from None
            try:  # the copy is read as the dataset: a missing file is named as the dataset's, never downloaded
                dataset = open_local_lerobot(root, repo_id, info=info, field="--append", shown_as=target)
            except BaseException:
                shutil.rmtree(root, ignore_errors=True)
                raise
        else:
            raise ConfigError("--out", str(root), "the dataset exists already; pass --overwrite or --append")
    else:
        if root.exists():
            root.rmdir()  # an empty folder: the finished dataset is renamed to it
        # a fresh collection is written beside its --out and renamed into place once complete, so a
        # killed one leaves no half dataset behind (its folder is removed by the next collect)
        root = _staging_folder(target)
    try:
        summary = _collect_into(root, dataset, env_id, episodes, seed, noise, split, height, width, num_envs,
                                keep_failures, rerun, repo_id, show_progress, features, previous_seeds, body,
                                paired, previous_targets)
    except BaseException as err:
        full = _disk_full_error(err, target)
        if root != target:  # the append's copy: the dataset at target was never touched
            shutil.rmtree(root, ignore_errors=True)
        if full is not None:
            raise full from None
        raise
    if root != target:
        _swap_in(root, target)
        summary.root = target
    return summary


_STAGING = ".uvla-append-"  # .<name>.uvla-append-<pid>: what a collection writes, beside the dataset
_REPLACED = ".uvla-replaced-"  # .<name>.uvla-replaced-<pid>: the old dataset while the copy is renamed in


def _disk_full_error(err: BaseException, target: Path) -> ConfigError | None:
    """The one line for a collection that filled the disk (None when ``err`` is not that): the dataset's path, the
    free space (measured before the partial files are removed: what the disk had left when the write failed) and
    that a dataset already at ``target`` is unchanged (an append or overwrite: its episodes are intact) or that
    nothing was left there. LeRobot's image writer threads print their error and go on, so the first error raised
    may be another OSError (an image read back missing or torn), told by the few bytes left free."""
    where = target.parent  # the staging folder beside the dataset: the same file system
    if not isinstance(err, OSError) or not disk_full(err, where):
        return None
    kept = (f"the dataset at {target} is unchanged (its episodes are intact)" if target.exists() else
            f"nothing was left at {target}")
    return ConfigError("--out", str(target), f"the collection ran out of disk space (No space left on device; "
                       f"{free_text(where)}): {kept} and the partial files were removed; free some space and "
                       "collect again")


def _staging_path(root: Path) -> Path:
    return root.parent / f".{root.name}{_STAGING}{os.getpid()}"


def _staging_copy(root: Path) -> Path:
    """A full copy of ``root`` beside it (same file system, so it can be renamed into place); LeRobot
    rewrites its last data file in place when appending, so the original is never opened for writing."""
    staging = _staging_path(root)
    shutil.rmtree(staging, ignore_errors=True)
    shutil.copytree(root, staging, symlinks=True)
    return staging


def _staging_folder(target: Path) -> Path:
    """Where a fresh or overwriting collection writes (LeRobotDataset.create makes the folder)."""
    target.parent.mkdir(parents=True, exist_ok=True)
    staging = target.parent / f".{target.name}{_STAGING}{os.getpid()}"
    shutil.rmtree(staging, ignore_errors=True)
    return staging


def _swap_in(staging: Path, target: Path) -> None:
    """Make the finished copy the dataset in one atomic exchange (``renameat2(RENAME_EXCHANGE)``), then
    delete the old version; without it, two renames that ``roll_back_interrupted_appends`` can undo.
    With no dataset at ``target`` yet (a fresh collection), one rename."""
    if not target.exists():
        os.rename(staging, target)
        return
    if _exchange(staging, target):
        shutil.rmtree(staging, ignore_errors=True)  # now the old version
        return
    replaced = target.parent / f".{target.name}{_REPLACED}{os.getpid()}"
    os.rename(target, replaced)
    os.rename(staging, target)
    shutil.rmtree(replaced, ignore_errors=True)


def _exchange(a: Path, b: Path) -> bool:
    import ctypes
    import sys

    if not sys.platform.startswith("linux"):
        return False
    try:
        renameat2 = ctypes.CDLL(None, use_errno=True).renameat2
    except (OSError, AttributeError):
        return False
    at_fdcwd, rename_exchange = -100, 2
    return renameat2(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), rename_exchange) == 0


def roll_back_interrupted_appends(root: str | Path) -> list[Path]:
    """Undo what an append killed midway left beside ``root`` (its copy; or, killed between the two
    renames of ``_swap_in``'s fallback, the old dataset moved aside): the dataset is then the one
    before that append. Copies of a running append (its process alive) are left alone."""
    root = Path(root)
    undone: list[Path] = []
    if not root.parent.is_dir():
        return undone
    for path in sorted(root.parent.glob(f".{root.name}.uvla-*-*")):
        kind, _, pid = path.name[len(root.name) + 1:].rpartition("-")
        if kind not in (_STAGING.strip("-"), _REPLACED.strip("-")) or not pid.isdigit() or _pid_alive(int(pid)):
            continue
        if kind == _REPLACED.strip("-") and not root.exists():
            os.rename(path, root)  # the old dataset back in place; the copy goes below
        else:
            shutil.rmtree(path, ignore_errors=True)
        undone.append(path)
    return undone


def _pid_alive(pid: int) -> bool:
    if pid == os.getpid():
        return False  # this process is not (yet) appending: anything of its PID is a leftover
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _collect_into(root, dataset, env_id, episodes, seed, noise, split, height, width, num_envs, keep_failures,
                  rerun, repo_id, show_progress, features, previous_seeds, body, paired=False,
                  previous_targets=()) -> CollectSummary:
    import datasets
    import numpy as np
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from unified_vla.data.writer import ACTION_KEY, EMBODIMENT_INFO_KEY, STATE_KEY, update_info
    from unified_vla.envs.vector import make_vector_env, reset_envs

    # LeRobot's save_episode runs a `datasets` map per episode, each with its own progress bar: 3000 episodes
    # wrote 6000 bar lines into make results' log around the one bar of this collection
    datasets.disable_progress_bars()

    if dataset is None:
        dataset = LeRobotDataset.create(
            repo_id, fps=int(round(body.control_frequency_hz)), features=features, root=root,
            robot_type=body.name, use_videos=False, image_writer_threads=2,
        )
    if seed is None:
        seed = max(previous_seeds) + 1 if previous_seeds else 0

    envs = make_vector_env(env_id, num_envs, expert=True, split=split, resolution=(height, width))
    low, high = envs.single_action_space.low, envs.single_action_space.high
    # gripper commands stay clean: a jittered "open" never reads as released (aperture > 0.9)
    half_range = (high - low) / 2 * np.array([c.family != "gripper" for c in body.action_channels], dtype=np.float32)
    recorder = _RerunEpisodes(rerun, body) if rerun else None
    summary = CollectSummary(root, env_id, body.name, 0, 0, 0, 0)
    counter = _TargetCounter(env_id, split, (height, width)) if paired else None
    jobs = _Jobs(seed, 2 * episodes + 10, counter)
    running: list[int | None] = [None] * num_envs  # job index per worker (None: idle)
    buffers: list[list[dict]] = [[] for _ in range(num_envs)]
    finished: dict[int, tuple[list[dict], bool]] = {}  # job index -> (frames, success)
    write_job = 0  # episodes are written in job order: (seed, target) order, whatever --num-envs

    def launch(mask: np.ndarray) -> tuple[dict, dict]:
        seeds, options = [], []
        for index in np.flatnonzero(mask):
            running[index] = jobs.take()
            job = jobs.at(running[index]) if running[index] is not None else (None, None)
            seeds.append(job[0])
            options.append(None if job[1] is None else {"target": job[1]})
            buffers[index] = []
        return reset_envs(envs, mask, seeds, options if paired else None)

    def noise_rng(index: int) -> np.random.Generator:
        if running[index] is None:
            return np.random.default_rng([0, 1])
        episode_seed, target = jobs.at(running[index])
        return np.random.default_rng([episode_seed, 1] if target is None else [episode_seed, 1, target])

    progress = _progress(show_progress, episodes)
    try:
        obs, info = launch(np.ones(num_envs, dtype=bool))
        current = _split_batch(obs, info, num_envs)
        rngs = {i: noise_rng(i) for i in range(num_envs)}
        while summary.episodes_written < episodes and (any(r is not None for r in running) or finished):
            actions = np.zeros((num_envs, *low.shape), np.float32)
            for i, (o, inf) in enumerate(current):
                expert = np.asarray(inf["expert_action"], np.float32)
                executed = expert
                if noise > 0:
                    executed = np.clip(expert + noise * half_range * rngs[i].standard_normal(expert.shape), low, high)
                actions[i] = executed
                buffers[i].append({"obs": o, "action": expert, "plan": np.asarray(inf["expert_plan"], np.float32)})
            obs, reward, terminated, truncated, info = envs.step(actions)
            stepped = _split_batch(obs, info, num_envs)
            done = np.logical_or(terminated, truncated)
            for i in range(num_envs):
                frame = buffers[i][-1]
                frame.update(reward=float(reward[i]), done=bool(done[i]), success=bool(stepped[i][1]["success"]))
                if done[i] and running[i] is not None:
                    finished[running[i]] = (buffers[i], frame["success"])
            current = stepped
            if done.any():
                obs, info = launch(done)
                relaunched = _split_batch(obs, info, num_envs)
                for i in np.flatnonzero(done):
                    current[i] = relaunched[i]
                    rngs[i] = noise_rng(i)
            while write_job in finished and summary.episodes_written < episodes:
                frames, success = finished.pop(write_job)
                summary.attempts += 1
                summary.successes += int(success)
                if success or keep_failures:
                    _write_episode(dataset, frames, body)
                    if recorder is not None:
                        recorder.log(frames, summary.episodes_written, success)
                    summary.episodes_written += 1
                    summary.frames_written += len(frames)
                    episode_seed, target = jobs.at(write_job)
                    summary.seeds.append(episode_seed)
                    summary.targets.append(target)
                write_job += 1
                progress.update(summary)
            if jobs.exhausted and all(r is None for r in running) and write_job not in finished:
                break
    finally:
        progress.close()
        envs.close()
        if counter is not None:
            counter.close()
        dataset.finalize()
        if recorder is not None:
            recorder.close()
    if summary.episodes_written < episodes:
        raise ConfigError(
            "episodes", episodes,
            f"the expert succeeded in only {summary.successes} of {summary.attempts} attempts; wrote {summary.episodes_written}",
        )
    update_info(root, {
        EMBODIMENT_INFO_KEY: body.name,
        ENV_INFO_KEY: env_id,
        "uvla_split": split,
        "uvla_resolution": [height, width],
        "uvla_expert_noise": noise,
        SEEDS_INFO_KEY: previous_seeds + summary.seeds,
        **({PAIRED_INFO_KEY: True, TARGETS_INFO_KEY: [*previous_targets, *summary.targets]} if paired else {}),
    })
    write_exact_stats(root, [ACTION_KEY, STATE_KEY])
    write_file_manifest(root)  # last: it covers everything above
    return summary


class _Jobs:
    """The episodes to attempt, in write order: ``(episode seed, target)``, target None unless paired (then every
    target of a seed's room, counted by ``count_targets(seed)``, before the next seed). At most ``limit``."""

    def __init__(self, first_seed: int, limit: int, count_targets=None) -> None:
        self.next_seed, self.limit, self.count_targets = first_seed, limit, count_targets
        self.jobs: list[tuple[int, int | None]] = []
        self.taken = 0

    def take(self) -> int | None:
        if self.taken >= self.limit:
            return None
        while self.taken >= len(self.jobs):
            if self.count_targets is None:
                self.jobs.append((self.next_seed, None))
            else:
                self.jobs += [(self.next_seed, k) for k in range(self.count_targets(self.next_seed))]
            self.next_seed += 1
        self.taken += 1
        return self.taken - 1

    def at(self, index: int) -> tuple[int, int | None]:
        return self.jobs[index]

    @property
    def exhausted(self) -> bool:
        return self.taken >= self.limit


class _TargetCounter:
    """``seed -> how many targets that room's split admits`` (``info["targets"]`` of a plain reset), from an env
    of its own: known before the room is launched, so the jobs' order never depends on ``--num-envs``."""

    def __init__(self, env_id: str, split: str, resolution: tuple[int, int]) -> None:
        from unified_vla.envs.vector import make_vector_env

        self.probe = make_vector_env(env_id, 1, mode="sync", split=split, resolution=resolution)

    def __call__(self, seed: int) -> int:
        _, info = self.probe.reset(seed=[seed])
        return int(info["targets"][0])

    def close(self) -> None:
        self.probe.close()


MANIFEST_FILE = "meta/uvla_files.json"  # every file of a finished collection -> its size in bytes


def write_file_manifest(root: Path) -> None:
    files = {str(p.relative_to(root)): p.stat().st_size for p in sorted(root.rglob("*"))
             if p.is_file() and str(p.relative_to(root)) != MANIFEST_FILE}
    tmp = root / (MANIFEST_FILE + ".tmp")
    tmp.write_text(json.dumps(files, indent=0))
    tmp.replace(root / MANIFEST_FILE)


def manifest_mismatch(root: str | Path) -> str | None:
    """What differs between a finished collection's files and its manifest (None: all there, same
    sizes; also None for a dataset written before manifests existed)."""
    root = Path(root)
    path = root / MANIFEST_FILE
    if not path.is_file():
        return None
    try:
        recorded = json.loads(path.read_text())
    except (OSError, ValueError) as err:
        return f"{MANIFEST_FILE} does not read ({err})"
    for name, size in recorded.items():
        file = root / name
        if not file.is_file():
            return f"{name} is missing"
        if file.stat().st_size != size:
            return f"{name} is {file.stat().st_size} bytes, {size} when written"
    return None


def write_exact_stats(root: Path, keys: list[str]) -> None:
    """Replace LeRobot's per-episode-aggregated stats of ``keys`` by numpy's over all frames.

    LeRobot merges episode quantiles by weighted means (an approximation); a normaliser
    wants the dataset's true q01/q99, so ``meta/stats.json`` gets the exact values.
    """
    import numpy as np
    import pyarrow.parquet as pq

    columns: dict[str, list] = {key: [] for key in keys}
    for path in sorted((root / "data").rglob("*.parquet")):
        part = pq.read_table(path, columns=keys)
        for key in keys:
            columns[key].extend(part.column(key).to_pylist())
    stats_path = root / "meta" / "stats.json"
    stats = json.loads(stats_path.read_text())
    for key in keys:
        values = np.asarray(columns[key], dtype=np.float64)  # [N, c]
        entry = stats.setdefault(key, {})
        entry.update(
            min=values.min(0).tolist(), max=values.max(0).tolist(), mean=values.mean(0).tolist(),
            std=values.std(0).tolist(), count=[int(values.shape[0])],
        )
        for q in (1, 10, 50, 90, 99):
            entry[f"q{q:02d}"] = np.quantile(values, q / 100, axis=0).tolist()
    tmp = stats_path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(stats, indent=4))
    tmp.replace(stats_path)


def _check_appendable(info: dict, root: Path, env_id: str, embodiment: str, features: dict) -> None:
    from unified_vla.data.writer import EMBODIMENT_INFO_KEY

    if info.get(EMBODIMENT_INFO_KEY) != embodiment or info.get(ENV_INFO_KEY) != env_id:
        raise ConfigError(
            "--append", str(root),
            f"the dataset holds {info.get(ENV_INFO_KEY)} / {info.get(EMBODIMENT_INFO_KEY)}, not {env_id} / {embodiment}",
        )
    for key, feature in features.items():
        have = info.get("features", {}).get(key)
        if have is None or tuple(have["shape"]) != tuple(feature["shape"]):
            raise ConfigError("--append", str(root), f"feature {key} differs ({have and have['shape']} vs {feature['shape']}); same --resolution?")


def _split_batch(obs: dict, info: dict, num_envs: int) -> list[tuple[dict, dict]]:
    """A batched (obs, info) -> one (obs, info) per env."""
    out = []
    for i in range(num_envs):
        single = {
            "images": {view: batch[i] for view, batch in obs["images"].items()},
            "state": obs["state"][i],
            "instruction": obs["instruction"][i],
        }
        out.append((single, {k: v[i] for k, v in info.items() if not k.startswith("_") and not isinstance(v, dict)}))
    return out


def _write_episode(dataset, frames: list[dict], body) -> None:
    import numpy as np

    from unified_vla.data.writer import ACTION_KEY, ACTION_PLAN_KEY, STATE_KEY, image_key

    for frame in frames:
        obs = frame["obs"]
        row = {image_key(view): obs["images"][view] for view in body.cameras}
        row[STATE_KEY] = np.asarray(obs["state"], np.float32)
        row[ACTION_KEY] = np.asarray(frame["action"], np.float32)
        row[ACTION_PLAN_KEY] = frame["plan"]
        row["next.reward"] = np.array([frame["reward"]], np.float32)
        row["next.done"] = np.array([frame["done"]], bool)
        row["next.success"] = np.array([frame["success"]], bool)
        row["task"] = str(obs["instruction"])
        dataset.add_frame(row)
    with warnings.catch_warnings():
        # LeRobot's histogram of the bool columns warns per episode, and `datasets` encodes each [1]-shaped reward /
        # done / success value (the shape LeRobot requires) with float(array), which NumPy >= 1.25 flags per frame.
        warnings.filterwarnings("ignore", message="Converting input from bool", category=RuntimeWarning)
        warnings.filterwarnings("ignore", message="Conversion of an array with ndim > 0 to a scalar", category=DeprecationWarning)
        dataset.save_episode()


class _RerunEpisodes:
    """``--rerun out.rrd``: every written episode, logged as it is written."""

    def __init__(self, path: str | Path, body) -> None:
        from unified_vla.data.viewing import RerunEpisodeLogger

        self.logger = RerunEpisodeLogger(Path(path), body, application="uvla-collect")

    def log(self, frames: list[dict], episode_index: int, success: bool) -> None:
        self.logger.log_episode(
            episode_index,
            images={view: [f["obs"]["images"][view] for f in frames] for view in frames[0]["obs"]["images"]},
            states=[f["obs"]["state"] for f in frames],
            actions=[f["action"] for f in frames],
            task=str(frames[0]["obs"]["instruction"]),
            success=success,
        )

    def close(self) -> None:
        self.logger.close()


class _progress:
    """A rich progress bar (or nothing, for library calls and tests)."""

    def __init__(self, enabled: bool, total: int) -> None:
        self.bar = None
        if enabled:
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

            self.bar = Progress(
                TextColumn("collect"), BarColumn(), MofNCompleteColumn(), TextColumn("{task.fields[detail]}"),
                TimeElapsedColumn(),
            )
            self.task = self.bar.add_task("collect", total=total, detail="")
            self.bar.start()

    def update(self, summary: CollectSummary) -> None:
        if self.bar is not None:
            self.bar.update(
                self.task, completed=summary.episodes_written,
                detail=f"expert success {summary.successes}/{summary.attempts}, {summary.frames_written} frames",
            )

    def close(self) -> None:
        if self.bar is not None:
            self.bar.stop()
