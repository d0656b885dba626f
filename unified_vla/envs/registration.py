"""Gymnasium ids of the suite; importing ``unified_vla.envs`` registers them.

Entry points are strings, so registering imports neither mujoco, highway-env nor libsumo.
"""

from __future__ import annotations

from dataclasses import dataclass

import gymnasium as gym

from unified_vla.errors import ConfigError, unknown_name_error


@dataclass(frozen=True)
class EnvSpec:
    id: str
    entry_point: str
    embodiment: str
    family: str  # manipulation | navigation
    max_episode_steps: int
    vector_mode: str  # "async" for simulators that want a process each (MuJoCo GL, libsumo)
    # Receding horizon at evaluation: actions executed from each predicted chunk before the policy
    # re-plans from a new observation; None: half the chunk. Measured on the make-results
    # checkpoints (README, Results): the tabletop at SFT step 2000 succeeded in 11 / 16 / 21 / 11
    # of the same 30 episodes executing 8 / 4 / 2 / 1 of its 16 steps; navigation executes 4 of 8.
    replan_every: int | None = None
    # info["distance"] (metres to the instruction's goal) at reset and every step: what the RL stage's
    # progress_reward reads (envs.vector.ProgressReward)
    goal_distance: bool = False

    def execute_steps(self, chunk_steps: int) -> int:
        """The default number of actions to execute per predicted chunk of ``chunk_steps``."""
        steps = self.replan_every if self.replan_every is not None else chunk_steps // 2
        return max(1, min(steps, chunk_steps))


SUITE: dict[str, EnvSpec] = {
    spec.id: spec
    for spec in (
        EnvSpec("uvla/TabletopPickPlace-v0", "unified_vla.envs.tabletop:TabletopPickPlaceEnv", "sim_arm", "manipulation", 60, "async", replan_every=2),
        EnvSpec("uvla/BimanualHandover-v0", "unified_vla.envs.bimanual:BimanualHandoverEnv", "sim_dual_arm", "manipulation", 80, "async"),
        EnvSpec("uvla/BimanualLiftBar-v0", "unified_vla.envs.bimanual:BimanualLiftBarEnv", "sim_dual_arm", "manipulation", 60, "async"),
        EnvSpec("uvla/MobileNav-v0", "unified_vla.envs.mobile_nav:MobileNavEnv", "sim_base", "navigation", 40, "async", replan_every=4, goal_distance=True),
        EnvSpec("uvla/HighwayParking-v0", "unified_vla.envs.highway:HighwayParkingEnv", "sim_car", "navigation", 150, "sync"),
        EnvSpec("uvla/SumoDrive-v0", "unified_vla.envs.sumo:SumoDriveEnv", "sumo_car", "navigation", 120, "async"),
        # held out of every pretraining mixture: the new robot of `uvla transfer` (the MobileNav room, a diff-drive base)
        EnvSpec("uvla/MobileNavDiffDrive-v0", "unified_vla.envs.mobile_nav_diff_drive:MobileNavDiffDriveEnv", "sim_diff_drive",
                "navigation", 20, "async", replan_every=2, goal_distance=True),
    )
}


def register_all() -> None:
    for spec in SUITE.values():
        if spec.id not in gym.registry:
            gym.register(id=spec.id, entry_point=spec.entry_point, max_episode_steps=spec.max_episode_steps)


def suite_spec(env_id: str) -> EnvSpec:
    """The suite's record of an env id; a ``ConfigError`` with close names if unknown."""
    if env_id not in SUITE:
        raise unknown_name_error("env", env_id, SUITE)
    return SUITE[env_id]


def available_envs() -> list[str]:
    """Ids whose implementation module exists in this checkout."""
    import importlib.util

    out = []
    for spec in SUITE.values():
        module = spec.entry_point.split(":")[0]
        if importlib.util.find_spec(module) is not None:
            out.append(spec.id)
    return out


def check_progress_reward(env_id: str, progress_reward: float) -> None:
    """Refuse a progress term the env cannot give, before any env process starts (RL config, SB3, vector envs)."""
    if progress_reward < 0:
        raise ConfigError("progress_reward", progress_reward, "must be >= 0 (0: the sparse task reward alone)")
    if progress_reward and not suite_spec(env_id).goal_distance:
        with_distance = [spec.id for spec in SUITE.values() if spec.goal_distance]
        raise ConfigError("progress_reward", progress_reward, f"{env_id} reports no distance to its goal; the "
                          f"progress term needs one of {', '.join(with_distance)} (or 0: the sparse reward alone)")
