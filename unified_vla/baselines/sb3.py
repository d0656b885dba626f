"""Stable-baselines3 PPO on privileged state: the baseline beside the RL stage (docs/design.md, "RL").

The VLA's RL stage fine-tunes a flow policy that sees camera pixels and the instruction. Its
reference point here is the textbook answer to the same control problem: a Gaussian-MLP PPO
(``stable_baselines3.PPO("MlpPolicy")``) that sees the simulator's ground truth through
``StateObservation``, acts one native action per env step (no chunks), explores with gSDE
(see ``DEFAULT_PPO_KWARGS``) and is rewarded by the env's own sparse success reward (plus, with
``progress_reward`` > 0, the RL stage's distance-progress term, ``envs.vector.ProgressReward``).
The training envs step in this process (``DummyVecEnv``): an MLP step is far cheaper than a
subprocess round trip, and the baseline is meant to take one core. It is evaluated on the very episodes ``uvla eval`` runs (seeds
``EVAL_SEED_BASE + i``) and writes the same results JSON, so the two land in one table.

Files written to ``out``: ``model.zip`` (the SB3 model), ``results.json`` (the ``uvla eval``
shape plus ``method``, ``timesteps``, ``wall_clock_s``...) and ``curve.json`` (success rate vs
timesteps on a fixed set of evaluation episodes, to plot beside the RL stage's curve).
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from unified_vla.envs.base import SPLITS, check_split
from unified_vla.envs.registration import SUITE, check_progress_reward, register_all
from unified_vla.envs.vector import ProgressReward
from unified_vla.errors import ConfigError
from unified_vla.evaluation.runner import EVAL_SEED_BASE, save_results
from unified_vla.evaluation.stats import summarize, wilson_interval

METHOD = "sb3-ppo"
NAV_SCALE_M = 2.5  # MobileNav lengths are divided by this (half the 5 m room), so features are O(1)
TABLE_SCALE_M = 0.2  # tabletop lengths are divided by this (half the 0.4 m workspace)

# PPO settings; GAE and clipping as the RL stage's (docs/design.md, "RL": gamma 0.99, lambda 0.95, clip 0.2).
# n_steps is per env: 8 envs x 256 steps = 2048 transitions per update, SB3's default batch of data.
# Exploration is gSDE (state-dependent noise, redrawn every 8 steps) because the reward is sparse:
# on MobileNav, uncorrelated per-step Gaussian noise (std 1 on the [-1, 1] box) reaches a target in
# 0.7% of random episodes and PPO with it had not one training success in 135k steps (seed 0);
# noise held for 8 steps reaches 5.8%, and PPO with gSDE was at 100% of 20 eval episodes by 20k.
DEFAULT_PPO_KWARGS: dict[str, Any] = {
    "use_sde": True,
    "sde_sample_freq": 8,
    "n_steps": 256,
    "batch_size": 256,
    "n_epochs": 10,
    "learning_rate": 3e-4,
    "gamma": 0.99,
    "gae_lambda": 0.95,
    "clip_range": 0.2,
    "ent_coef": 0.0,
}


# ---- the state observation --------------------------------------------------------------------


@dataclass(frozen=True)
class StateFeature:
    """One entry of the flat state vector: its name and the bounds it is clipped to."""

    name: str
    low: float
    high: float


def _robot_frame(xy: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """World point ``xy [2]`` in the frame of a base at ``pose (x, y, yaw)``: x ahead, y left."""
    cos_yaw, sin_yaw = np.cos(pose[2]), np.sin(pose[2])
    dx, dy = xy[0] - pose[0], xy[1] - pose[1]
    return np.array([cos_yaw * dx + sin_yaw * dy, -sin_yaw * dx + cos_yaw * dy])


def _mobile_nav_state(env) -> np.ndarray:
    """MobileNav ground truth -> float64[7], in the order of ``MOBILE_NAV_FEATURES``."""
    pose = env.pose()  # world (x, y, yaw)
    target = _robot_frame(env.goal_xy(), pose)  # the instructed landmark, robot frame
    return np.array([
        pose[0] / NAV_SCALE_M, pose[1] / NAV_SCALE_M, np.sin(pose[2]), np.cos(pose[2]),
        target[0] / NAV_SCALE_M, target[1] / NAV_SCALE_M, np.linalg.norm(target) / NAV_SCALE_M,
    ])


MOBILE_NAV_FEATURES = (
    StateFeature("base_x", -1.2, 1.2),  # world position / 2.5 m (the room spans +-1 of it)
    StateFeature("base_y", -1.2, 1.2),
    StateFeature("base_sin_yaw", -1.0, 1.0),
    StateFeature("base_cos_yaw", -1.0, 1.0),
    StateFeature("target_ahead", -3.0, 3.0),  # target landmark in the robot frame / 2.5 m
    StateFeature("target_left", -3.0, 3.0),
    StateFeature("target_distance", 0.0, 3.0),
)


def _tabletop_state(env) -> np.ndarray:
    """TabletopPickPlace ground truth -> float64[20], in the order of ``TABLETOP_FEATURES``."""
    hand = env.hand_position()  # grasp point, world xyz
    cube = env.cube_position("cube_a")  # the env always names cube_a and pad_a in the instruction
    pad = env.pad_position("pad_a")
    distractor = env.cube_position("cube_b")
    return np.array([
        *hand / TABLE_SCALE_M, env.aperture(),
        *cube / TABLE_SCALE_M, *(cube - hand) / TABLE_SCALE_M,
        *pad[:2] / TABLE_SCALE_M, *(pad[:2] - cube[:2]) / TABLE_SCALE_M,
        *distractor / TABLE_SCALE_M, *(distractor - hand) / TABLE_SCALE_M,
    ])


def _xyz(prefix: str, bound: float) -> tuple[StateFeature, ...]:
    return tuple(StateFeature(f"{prefix}_{axis}", -bound, bound) for axis in "xyz")


TABLETOP_FEATURES = (
    *_xyz("hand", 2.0),  # world positions / 0.2 m (the workspace spans +-1 of it)
    StateFeature("gripper_aperture", 0.0, 1.0),  # measured: 0 closed .. 1 open
    *_xyz("target_cube", 2.0),
    *_xyz("target_cube_from_hand", 3.0),
    StateFeature("target_square_x", -2.0, 2.0), StateFeature("target_square_y", -2.0, 2.0),
    StateFeature("target_square_from_cube_x", -3.0, 3.0), StateFeature("target_square_from_cube_y", -3.0, 3.0),
    *_xyz("distractor_cube", 2.0),
    *_xyz("distractor_cube_from_hand", 3.0),
)


@dataclass(frozen=True)
class StateLayout:
    """How one suite env's ground truth becomes a flat state vector."""

    features: tuple[StateFeature, ...]
    read: Callable[[Any], np.ndarray]  # the unwrapped env -> float64[len(features)]


STATE_LAYOUTS: dict[str, StateLayout] = {
    "uvla/MobileNav-v0": StateLayout(MOBILE_NAV_FEATURES, _mobile_nav_state),
    "uvla/TabletopPickPlace-v0": StateLayout(TABLETOP_FEATURES, _tabletop_state),
}


def state_layout(env_id: str) -> StateLayout:
    """The layout of a supported env; a ``ConfigError`` naming the supported ids otherwise."""
    if env_id not in STATE_LAYOUTS:
        known = "a suite env without a state observation" if env_id in SUITE else "not a suite env"
        raise ConfigError("--env", env_id, f"{known}; the SB3 baseline supports: {', '.join(STATE_LAYOUTS)}")
    return STATE_LAYOUTS[env_id]


class BlankCameras:
    """Stands in for an env's ``CameraRig``: black frames of the same views and shape, no GL.

    The suite envs render every camera on every step (``_observation``) and have no switch to
    skip it; the state observation never reads pixels, and measured here rendering is most of
    a step (MobileNav 64x64: 1.46 ms a step with the camera, 0.35 ms without; the tabletop's
    two views: 3.5 ms, of which 1.8 ms rendering).
    """

    def __init__(self, views: tuple[str, ...], resolution: tuple[int, int]) -> None:
        height, width = resolution
        self.views = views
        self._frames = {view: np.zeros((height, width, 3), np.uint8) for view in views}  # [h, w, 3] each

    def render(self, data) -> dict[str, np.ndarray]:
        return {view: frame.copy() for view, frame in self._frames.items()}

    def close(self) -> None:
        pass


class StateObservation(gym.Wrapper):
    """A suite env (image + instruction observations) seen as a flat ``Box`` of privileged state.

    What is observed (``feature_names`` lists the entries, in order; lengths are scaled by half
    the scene's size so each entry is O(1), then clipped into the Box):

    - ``uvla/MobileNav-v0`` (7): the base's world pose (x, y, sin yaw, cos yaw) and the
      *instructed* landmark's position in the robot frame (ahead, left, distance). The other
      landmarks are left out: they are visual only (no collision), so nothing else matters.
    - ``uvla/TabletopPickPlace-v0`` (20): the grasp point (xyz), the measured gripper aperture,
      the instructed cube (xyz, and relative to the hand), the instructed square (xy, and
      relative to the cube) and the distractor cube (xyz, and relative to the hand: it can
      block a grasp).

    Why this is a fair baseline, and what it is not: the VLA sees pixels and has to *ground*
    the instruction (which landmark, which cube) itself; here the wrapper resolves the
    instruction with ground truth and hands over exact positions. So the baseline measures
    how well plain RL learns the *control* from the same sparse reward with perception and
    grounding solved for it — an upper reference on state, not a like-for-like competitor on
    pixels. The reward is untouched: the env's own sparse 1.0 on the step that succeeds (which
    terminates the episode), 0 otherwise; no shaping. The action space is the env's native
    per-step Box (one action a step, no chunks). ``info`` gains ``is_success`` (a copy of
    ``success``), the key SB3 reads for its ``rollout/success_rate``.

    ``render_cameras=False`` (the default) swaps the env's cameras for ``BlankCameras``: the
    dict observation still has its images, black, and stepping costs a quarter as much.
    """

    def __init__(self, env: gym.Env, render_cameras: bool = False) -> None:
        super().__init__(env)
        env_id = env.spec.id if env.spec is not None else type(env.unwrapped).__name__
        self.layout = state_layout(env_id)
        self.feature_names = tuple(f.name for f in self.layout.features)
        self.observation_space = gym.spaces.Box(
            np.array([f.low for f in self.layout.features], np.float32),
            np.array([f.high for f in self.layout.features], np.float32),
            dtype=np.float32,
        )
        if not render_cameras:
            sim = env.unwrapped
            sim.cameras.close()
            sim.cameras = BlankCameras(tuple(sim.embodiment.cameras), sim.resolution)

    def state(self) -> np.ndarray:
        """The current ground truth as float32[len(feature_names)], inside ``observation_space``."""
        values = self.layout.read(self.env.unwrapped)
        return np.clip(values, self.observation_space.low, self.observation_space.high).astype(np.float32)

    def reset(self, **kwargs):
        _, info = self.env.reset(**kwargs)
        return self.state(), {**info, "is_success": bool(info.get("success", False))}

    def step(self, action):
        _, reward, terminated, truncated, info = self.env.step(action)
        return self.state(), reward, terminated, truncated, {**info, "is_success": bool(info.get("success", False))}


class EpisodeSeeds(gym.Wrapper):
    """Seeds every episode explicitly: reset number k gets ``first + k * stride``.

    Training env r of n uses ``first = seed + r`` and ``stride = n``, so together the training
    episodes take the layout seeds ``seed, seed + 1, ...`` once each; ``train_sb3`` checks that
    this range ends below ``EVAL_SEED_BASE``, so no training layout is an evaluation layout.
    """

    def __init__(self, env: gym.Env, first: int, stride: int) -> None:
        super().__init__(env)
        self.first, self.stride = first, stride
        self.seeds_used: list[int] = []

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        if seed is None:
            seed = self.first + len(self.seeds_used) * self.stride
        if seed >= EVAL_SEED_BASE:
            raise RuntimeError(f"training layout seed {seed} reached the evaluation seeds (>= {EVAL_SEED_BASE})")
        self.seeds_used.append(seed)
        return self.env.reset(seed=seed, options=options)


def make_state_env(env_id: str, split: str = "train", render_cameras: bool = False,
                   progress_reward: float = 0.0) -> gym.Env:
    """The suite env seen through ``StateObservation``, actions rescaled to [-1, 1].

    ``progress_reward`` > 0 adds the RL stage's distance-progress term to the reward (success unchanged).

    The rescaling is linear and exact (``a`` in [-1, 1] executes ``low + (a + 1) / 2 * (high -
    low)``), so the same native actions are reachable; it keeps SB3's Gaussian (initial std 1)
    on the scale of the box, as SB3 advises, instead of 3x past MobileNav's 0.3 m bound.
    """
    state_layout(env_id)
    check_split(split)
    register_all()
    env = gym.make(env_id, split=split)
    if progress_reward:
        env = ProgressReward(env, progress_reward)
    env = StateObservation(env, render_cameras=render_cameras)
    unit = np.ones(env.action_space.shape, np.float32)  # [c]
    return gym.wrappers.RescaleAction(env, -unit, unit)


# ---- evaluation -------------------------------------------------------------------------------

_WRAPPER_INFO_KEYS = ("success", "task", "is_success", "TimeLimit.truncated", "episode", "terminal_observation")


def make_eval_env(env_id: str, split: str = "train", render_cameras: bool = False):
    """One monitored state env in a ``DummyVecEnv``, the form ``evaluate_policy`` expects."""
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv

    return DummyVecEnv([lambda: Monitor(make_state_env(env_id, split, render_cameras))])


def evaluate_sb3(model, eval_env, episodes: int, seed: int = EVAL_SEED_BASE,
                 on_episode: Callable[[dict], None] | None = None) -> list[dict]:
    """``episodes`` deterministic episodes on layout seeds ``seed + i``: one record each.

    Each episode is one ``evaluate_policy`` call on a freshly seeded reset (``evaluate_policy``
    itself cannot seed per episode), so episode i is the layout ``uvla eval`` runs as its
    episode i. Records have the runner's keys: episode, seed, instruction, success, decisions
    (one action per decision here, so ``chunk_steps`` is 1) and the env's final diagnostics
    (e.g. ``distance``).
    """
    from stable_baselines3.common.evaluation import evaluate_policy

    if episodes < 1:
        raise ConfigError("--episodes", episodes, "at least 1")
    records = []
    for episode in range(episodes):
        final_info: dict[str, Any] = {}

        def keep_final_info(local_vars: dict, _globals: dict, final_info: dict = final_info) -> None:
            if local_vars["done"]:
                final_info.update(local_vars["info"])

        eval_env.seed(seed + episode)
        _, lengths = evaluate_policy(model, eval_env, n_eval_episodes=1, deterministic=True,
                                     callback=keep_final_info, return_episode_rewards=True)
        record = {"episode": episode, "seed": seed + episode, "instruction": final_info["task"],
                  "success": bool(final_info["success"]), "decisions": int(lengths[0]),
                  "chunk_steps": 1}  # what the runner's ChunkedActions reports: steps run of the last decision
        for key, value in final_info.items():
            value = value.item() if isinstance(value, np.generic) else value
            if key not in _WRAPPER_INFO_KEYS and isinstance(value, (bool, int, float, str)):
                record[key] = round(value, 4) if isinstance(value, float) else value
        records.append(record)
        if on_episode is not None:
            on_episode(record)
    return records


def curve_point(records: list[dict], timesteps: int, elapsed_s: float, train_success: float | None) -> dict:
    successes = sum(r["success"] for r in records)
    low, high = wilson_interval(successes, len(records))
    return {"timesteps": timesteps, "episodes": len(records), "successes": successes,
            "success_rate": successes / len(records), "ci95": [low, high],
            "wall_clock_s": round(elapsed_s, 2), "train_success_rate": train_success}


def _learning_curve_callback(eval_env, every: int, episodes: int, path: Path, header: dict,
                             on_point: Callable[[dict], None] | None):
    """An SB3 callback: every ``every`` timesteps (and at 0 and the end), evaluate on the first
    ``episodes`` evaluation seeds — the same episodes each time — and rewrite ``path``."""
    from stable_baselines3.common.callbacks import BaseCallback

    class LearningCurve(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.points: list[dict] = []
            self.eval_seconds = 0.0
            self.next_at = 0
            self.started = 0.0

        def _on_training_start(self) -> None:
            self.started = time.perf_counter()
            self._evaluate()

        def _on_step(self) -> bool:
            if self.num_timesteps >= self.next_at:
                self._evaluate()
            return True

        def _on_training_end(self) -> None:
            if self.points[-1]["timesteps"] != self.num_timesteps:
                self._evaluate()

        def _evaluate(self) -> None:
            began = time.perf_counter()
            records = evaluate_sb3(self.model, eval_env, episodes)
            self.eval_seconds += time.perf_counter() - began
            buffer = self.model.ep_success_buffer  # SB3's last 100 training episodes' is_success
            train_success = float(np.mean(buffer)) if len(buffer) else None
            point = curve_point(records, self.num_timesteps, time.perf_counter() - self.started, train_success)
            self.points.append(point)
            self.next_at = self.num_timesteps + every
            path.write_text(json.dumps({**header, "points": self.points}, indent=2))
            if on_point is not None:
                on_point(point)

    return LearningCurve()


# ---- training ---------------------------------------------------------------------------------


def train_sb3(
    env_id: str,
    timesteps: int,
    seed: int,
    out: str | Path,
    num_envs: int = 8,
    *,
    episodes: int = 100,
    split: str = "train",
    curve_every: int | None = None,
    curve_episodes: int = 20,
    ppo_kwargs: dict[str, Any] | None = None,
    threads: int = 1,
    render_cameras: bool = False,
    progress: bool = True,
    progress_reward: float = 0.0,
) -> dict:
    """Train SB3 PPO on the state env, evaluate ``episodes`` episodes, write ``out``; the summary.

    ``seed`` seeds PPO (torch, numpy) and the training layouts (``seed, seed + 1, ...``, below
    the evaluation seeds). Training always uses the ``train`` split, as the VLA's demonstrations
    do; ``split`` is the evaluation split. ``curve_every`` (default: a 20th of ``timesteps``)
    spaces the learning-curve evaluations of ``curve_episodes`` episodes each. ``progress_reward``:
    the training reward's distance-progress coefficient (0: the sparse success reward alone).
    """
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv

    state_layout(env_id)
    if split not in SPLITS:
        raise ConfigError("--split", split, f"allowed: {', '.join(SPLITS)}")
    _check_positive("--timesteps", timesteps)
    _check_positive("--episodes", episodes)
    _check_positive("--num-envs", num_envs)
    _check_positive("--curve-episodes", curve_episodes)
    check_progress_reward(env_id, progress_reward)
    kwargs = {**DEFAULT_PPO_KWARGS, **(ppo_kwargs or {})}
    rollout = kwargs["n_steps"] * num_envs
    kwargs["batch_size"] = min(kwargs["batch_size"], rollout)  # SB3 would train on a truncated minibatch
    # PPO collects whole rollouts, so it runs up to one rollout past ``timesteps``; every one of
    # those steps could end an episode, each taking the next training layout seed.
    last_training_seed = seed + timesteps + rollout
    if seed < 0 or last_training_seed >= EVAL_SEED_BASE:
        raise ConfigError("--seed", seed, f"training layouts take seeds {seed}..{last_training_seed}, which must lie "
                          f"in 0..{EVAL_SEED_BASE - 1}, below the evaluation seeds")
    curve_every = max(1, timesteps // 20) if curve_every is None else curve_every
    _check_positive("--curve-every", curve_every)
    torch.set_num_threads(threads)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)

    def training_env(rank: int) -> Callable[[], gym.Env]:
        return lambda: Monitor(EpisodeSeeds(make_state_env(env_id, "train", render_cameras, progress_reward),
                                            seed + rank, num_envs))

    train_envs = DummyVecEnv([training_env(rank) for rank in range(num_envs)])  # one core: no subprocesses
    eval_env = make_eval_env(env_id, split, render_cameras)
    model = PPO("MlpPolicy", train_envs, seed=seed, device="cpu", verbose=0, **kwargs)
    header = {"env": env_id, "split": split, "method": METHOD, "seed": EVAL_SEED_BASE, "train_seed": seed,
              "episodes_per_point": curve_episodes}
    bar = _TrainingProgress(env_id, timesteps) if progress else None
    curve = _learning_curve_callback(eval_env, curve_every, curve_episodes, out / "curve.json", header,
                                     on_point=bar.show_point if bar else None)
    callbacks = [curve] + ([bar.callback()] if bar else [])
    began = time.perf_counter()
    try:
        model.learn(total_timesteps=timesteps, callback=callbacks)
        wall_clock_s = time.perf_counter() - began
        model.save(out / "model")  # -> model.zip
        began_eval = time.perf_counter()
        if bar is not None:
            bar.start_evaluation(episodes)
        records = evaluate_sb3(model, eval_env, episodes, on_episode=bar.advance_evaluation if bar else None)
        eval_wall_clock_s = time.perf_counter() - began_eval
    finally:
        if bar is not None:
            bar.stop()
        train_envs.close()
        eval_env.close()
    summary = summarize(records)
    # The keys ``uvla eval`` writes (runner.evaluate): no normalisation dataset, one action per decision.
    summary.update(env=env_id, split=split, dataset=None, execute_steps=1, seed=EVAL_SEED_BASE, records=records)
    summary.update(
        method=METHOD, timesteps=int(model.num_timesteps), requested_timesteps=timesteps, train_seed=seed,
        num_envs=num_envs, wall_clock_s=round(wall_clock_s, 2), curve_eval_s=round(curve.eval_seconds, 2),
        eval_wall_clock_s=round(eval_wall_clock_s, 2), threads=threads, render_cameras=render_cameras,
        progress_reward=progress_reward,
        observation=[f.name for f in state_layout(env_id).features],
        ppo=json.loads(json.dumps(kwargs, default=str)),
        model=str(out / "model.zip"), curve=str(out / "curve.json"),
    )
    save_results(summary, out / "results.json")
    return summary


def _check_positive(option: str, value: int) -> None:
    if not isinstance(value, int) or isinstance(value, bool) or value < 1:
        raise ConfigError(option, value, "must be a whole number of at least 1")


class _TrainingProgress:
    """A rich bar over timesteps with the last curve point's success, then one over the final episodes."""

    def __init__(self, env_id: str, timesteps: int) -> None:
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TextColumn,
            TimeElapsedColumn,
            TimeRemainingColumn,
        )

        self.progress = Progress(TextColumn(f"[bold]{METHOD}[/] {env_id} {{task.description}}"), BarColumn(),
                                 MofNCompleteColumn(), TimeElapsedColumn(), TimeRemainingColumn(),
                                 TextColumn("{task.fields[status]}"))
        self.task = self.progress.add_task("train", total=timesteps, status="")
        self.eval_task = None
        self.progress.start()

    def show_point(self, point: dict) -> None:
        train = point["train_success_rate"]
        status = f"eval {point['success_rate']:.0%} ({point['episodes']} ep)"
        self.progress.update(self.task, status=status + ("" if train is None else f", train {train:.0%}"))

    def callback(self):
        from stable_baselines3.common.callbacks import BaseCallback

        bar = self

        class AdvanceBar(BaseCallback):
            def _on_step(self) -> bool:
                if self.n_calls % 256 == 0:
                    bar.progress.update(bar.task, completed=min(self.num_timesteps, bar.progress.tasks[0].total))
                return True

            def _on_training_end(self) -> None:
                bar.progress.update(bar.task, completed=bar.progress.tasks[0].total)

        return AdvanceBar()

    def start_evaluation(self, episodes: int) -> None:
        self.eval_task = self.progress.add_task("eval", total=episodes, status="")
        self.successes = 0

    def advance_evaluation(self, record: dict) -> None:
        self.successes += record["success"]
        done = record["episode"] + 1
        self.progress.update(self.eval_task, advance=1, status=f"success {self.successes}/{done}")

    def stop(self) -> None:
        self.progress.stop()
