"""Episodes in Rerun (the engine of ``uvla view`` and of ``collect --rerun``): log an episode (images per view, state and action curves,
trajectory, task and success), saved to an ``.rrd`` file offline or shown in a spawned viewer.

Entity layout: ``camera/<view>`` images, ``state/<channel>`` and ``action/<channel>`` scalar
series named after the embodiment YAML, ``trajectory`` (the EEF path of an arm, or the
ground path of a base, from the state channels of family ``eef_position`` / ``base_pose``),
``task`` text and ``success`` scalar, all on the ``step`` timeline with episode ``episode``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from unified_vla.errors import ConfigError


class RerunEpisodeLogger:
    """Writes episodes of one embodiment into one Rerun recording."""

    def __init__(self, path: Path | None, body, application: str = "uvla-view", spawn: bool = False) -> None:
        import rerun as rr

        self.rr = rr
        self.body = body
        self.stream = rr.RecordingStream(application)
        if path is not None:
            self.path = Path(path)
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self.stream.save(str(self.path))
        elif spawn:
            self.stream.spawn()
        self._step = 0  # a global step so several episodes follow one another
        position_families = ("eef_position", "base_pose")
        self._trajectory_channels = [
            i for i, c in enumerate(body.state_channels)
            if c.family in position_families and c.name in ("x", "y", "z")
        ]

    def log_episode(
        self,
        episode_index: int,
        images: dict[str, list[Any]],
        states: list[Any],
        actions: list[Any],
        task: str,
        success: bool,
    ) -> None:
        import numpy as np

        rr, stream = self.rr, self.stream
        states = np.asarray(states, dtype=np.float64)  # [T, c_s]
        actions = np.asarray(actions, dtype=np.float64)  # [T, c]
        stream.set_time("step", sequence=self._step)
        stream.log("task", rr.TextDocument(f"episode {episode_index}: {task}"))
        for t in range(actions.shape[0]):
            stream.set_time("step", sequence=self._step + t)
            stream.set_time("episode", sequence=episode_index)
            for view, frames in images.items():
                stream.log(f"camera/{view}", rr.Image(np.asarray(frames[t], dtype=np.uint8)))
            for k, channel in enumerate(self.body.state_channels):
                stream.log(f"state/{channel.name}", rr.Scalars(states[t, k]))
            for k, channel in enumerate(self.body.action_channels):
                stream.log(f"action/{channel.name}", rr.Scalars(actions[t, k]))
            if self._trajectory_channels:
                path = states[: t + 1, self._trajectory_channels]
                if path.shape[1] == 2:
                    path = np.concatenate([path, np.zeros((path.shape[0], 1))], axis=1)
                stream.log("trajectory", rr.LineStrips3D([path]))
        stream.set_time("step", sequence=self._step + actions.shape[0] - 1)
        stream.log("success", rr.Scalars(1.0 if success else 0.0))
        self._step += actions.shape[0]

    def close(self) -> None:
        self.stream.flush()
        self.stream.disconnect()


def save_episode_figure(path: Path, body, images: dict[str, list[Any]], states, actions, task: str, success: bool, columns: int = 6) -> Path:
    """A PNG contact sheet of one episode: frames of every view over time, action and state curves.

    For machines with no display, where the Rerun viewer cannot open.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    states, actions = np.asarray(states, dtype=np.float64), np.asarray(actions, dtype=np.float64)
    steps = actions.shape[0]
    picks = np.linspace(0, steps - 1, num=min(columns, steps)).round().astype(int)
    views = list(images)
    figure = plt.figure(figsize=(2.0 * len(picks), 2.0 * len(views) + 4.5))
    grid = figure.add_gridspec(len(views) + 2, len(picks), height_ratios=[1] * len(views) + [1.1, 1.1])
    for row, view in enumerate(views):
        for col, t in enumerate(picks):
            axis = figure.add_subplot(grid[row, col])
            axis.imshow(np.asarray(images[view][t], dtype=np.uint8))
            axis.set_xticks([]), axis.set_yticks([])
            if row == 0:
                axis.set_title(f"step {t}", fontsize=8)
            if col == 0:
                axis.set_ylabel(view, fontsize=8)
    for row, (values, channels, label) in enumerate(
        [(actions, body.action_channels, "action"), (states, body.state_channels, "state")]
    ):
        axis = figure.add_subplot(grid[len(views) + row, :])
        if values.ndim == 2 and values.shape[1] == len(channels):
            for k, channel in enumerate(channels):
                axis.plot(values[:, k], label=f"{channel.name} [{channel.unit}]")
            axis.legend(fontsize=6, ncol=min(len(channels), 8), loc="upper left")
        axis.set_ylabel(label, fontsize=8)
        axis.set_xlim(0, max(steps - 1, 1))
    figure.suptitle(f"{body.name}: {task}  ({'success' if success else 'failure'}, {steps} steps)", fontsize=9)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, dpi=90, bbox_inches="tight")
    plt.close(figure)
    return path


def view_dataset(root: Path, episodes: list[int] | None, save: Path | None, spawn: bool = False, figure: Path | None = None) -> list[int]:
    """Log episodes of a LeRobot dataset written by ``uvla collect`` (default: episode 0);
    optionally also draw the first of them as a PNG ``figure``."""
    import numpy as np

    from unified_vla.data.dataset import open_local_lerobot
    from unified_vla.data.writer import ACTION_KEY, EMBODIMENT_INFO_KEY, IMAGE_KEY_PREFIX, STATE_KEY
    from unified_vla.embodiment import load_embodiment

    root = Path(root)
    if not (root / "meta" / "info.json").is_file():
        raise ConfigError("DATASET", str(root), "not a LeRobot dataset (no meta/info.json)")
    dataset = open_local_lerobot(root, field="DATASET")
    name = dataset.meta.info.get(EMBODIMENT_INFO_KEY) or dataset.meta.robot_type
    body = load_embodiment(name)
    episodes = [0] if episodes is None else episodes
    total = dataset.meta.total_episodes
    for index in episodes:
        if not 0 <= index < total:
            raise ConfigError("--episode", index, f"the dataset has episodes 0..{total - 1}")
    logger = RerunEpisodeLogger(save, body, spawn=spawn) if (save is not None or spawn) else None
    try:
        ends = np.cumsum([dataset.meta.episodes[i]["length"] for i in range(total)])
        for index in episodes:
            start, stop = (0 if index == 0 else int(ends[index - 1])), int(ends[index])
            frames = [dataset[i] for i in range(start, stop)]
            views = [key.removeprefix(IMAGE_KEY_PREFIX) for key in dataset.meta.camera_keys]
            images = {
                view: [(f[IMAGE_KEY_PREFIX + view].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8) for f in frames]
                for view in views
            }
            success = bool(frames[-1]["next.success"].item()) if "next.success" in frames[-1] else False
            episode = dict(
                images=images,
                states=[f[STATE_KEY].numpy() for f in frames] if STATE_KEY in frames[0] else [[]] * len(frames),
                actions=[f[ACTION_KEY].numpy() for f in frames], task=frames[0]["task"], success=success,
            )
            if logger is not None:
                logger.log_episode(index, **episode)
            if figure is not None and index == episodes[0]:
                save_episode_figure(figure, body, **episode)
    finally:
        if logger is not None:
            logger.close()
    return episodes
