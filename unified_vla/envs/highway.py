"""highway-env parking lot behind the suite's contract: park in the spot the instruction names.

The wrapped scene is ``parking-v0`` with continuous actions; the goal spot is drawn by the
suite (per split) and written into the instruction ("park in spot 4 of the upper row"). One
step takes a waypoint (dx, dy, dtheta) in the vehicle frame and converts it to highway-env's
(acceleration, steering): pure pursuit gives the arc's curvature from (dx, dy), the kinematic
bicycle model turns curvature into a steering angle, and the arc length over the step gives
the target speed (negative dx reverses). The image is highway-env's own top-down render,
ego-centred, drawn on pygame surfaces with no window (``offscreen_rendering: true``);
``SDL_VIDEODRIVER=dummy`` makes highway-env skip drawing (black frames), so it is refused.
"""

from __future__ import annotations

import os
from typing import Any

import gymnasium as gym
import numpy as np
import yaml

from unified_vla.envs.base import InstructionSet, TaskEnv, action_space, asset_path, observation_space
from unified_vla.envs.rendering import DEFAULT_RESOLUTION, check_resolution
from unified_vla.errors import ConfigError

SPOTS_PER_ROW = 14
ROWS = ("upper", "lower")
MAX_WAYPOINT = np.array([2.0, 1.0, 0.6])  # |dx|, |dy| m, |dtheta| rad per 0.2 s step
MAX_SPEED = 8.0  # m/s the converter will ask for
SUCCESS_DISTANCE = 1.0  # m between the car's centre and the spot centre
SUCCESS_ALIGNMENT = 0.3  # |sin(heading - spot axis)|: either direction is parked
SUCCESS_SPEED = 1.0  # m/s

INSTRUCTIONS = InstructionSet(
    train_templates=(
        "park in spot {spot} of the {row} row",
        "park the car in the {row} row, spot {spot} from the left",
        "drive into parking spot {spot} in the {row} row",
    ),
    heldout_templates=("find spot {spot} in the {row} row and park there",),
    heldout_pairs=frozenset({("upper", "3"), ("upper", "10"), ("lower", "6"), ("lower", "12")}),
)


def waypoint_to_controls(waypoint: np.ndarray, speed: float, dt: float, length: float,
                         max_steering: float, max_acceleration: float) -> np.ndarray:
    """(dx, dy, dtheta) of the rear axle over ``dt`` -> normalised (acceleration, steering).

    highway-env's kinematic bicycle puts the slip angle beta at the car's centre, whose
    velocity therefore points off the heading; the rear-axle point moves exactly along the
    heading with speed ``v cos(beta)`` and curvature ``tan(beta) / (L / 2)``, i.e. it is a
    Dubins car. So waypoints are rear-axle motions: pure pursuit gives the arc's curvature
    ``k = 2 dy / (dx^2 + dy^2)`` (exact for a waypoint on a circle tangent to the heading), the
    wheel angle follows from ``tan(delta) = 2 tan(beta) = k L``, and the arc length over ``dt``
    sets the target speed (negative dx reverses). ``dtheta`` is implied by (dx, dy) for a car;
    it only matters as the arc's angle, which equals ``k * arc``.
    """
    dx, dy, _ = (float(v) for v in waypoint)
    chord = float(np.hypot(dx, dy))
    direction = 1.0 if dx >= 0 else -1.0
    if chord < 1e-6:
        curvature, arc = 0.0, 0.0
    else:
        curvature = 2.0 * dy / chord**2
        angle = 2.0 * np.arctan2(abs(dy), abs(dx))  # arc angle subtended by the chord
        arc = chord if abs(curvature) < 1e-6 else angle / abs(curvature)
    steering = float(np.clip(np.arctan(curvature * length), -max_steering, max_steering))
    cos_beta = np.cos(np.arctan(np.tan(steering) / 2.0))
    target_speed = float(np.clip(direction * arc / (dt * cos_beta), -MAX_SPEED, MAX_SPEED))
    acceleration = float(np.clip((target_speed - speed) / dt, -max_acceleration, max_acceleration))
    return np.array([acceleration / max_acceleration, steering / max_steering], dtype=np.float32)


def rear_axle_pose(position: np.ndarray, heading: float, length: float) -> np.ndarray:
    """(x, y, heading) of the rear-axle point, half a car length behind the centre."""
    return np.array([position[0] - length / 2 * np.cos(heading), position[1] - length / 2 * np.sin(heading), heading])


class HighwayParkingEnv(TaskEnv):
    """``uvla/HighwayParking-v0``: language-specified parking from a top-down raster."""

    embodiment_name = "sim_car"
    instructions = INSTRUCTIONS

    def __init__(self, resolution: int | tuple[int, int] = DEFAULT_RESOLUTION, split: str = "train", render_mode: str | None = None) -> None:
        super().__init__(split=split, render_mode=render_mode)
        import highway_env  # noqa: F401  (registers parking-v0)

        self.resolution = check_resolution(resolution)
        settings_path = asset_path("highway", "parking.yaml")
        settings = yaml.safe_load(settings_path.read_text())
        config = dict(settings["config"])
        if os.environ.get("SDL_VIDEODRIVER") == "dummy":
            raise ConfigError("SDL_VIDEODRIVER", "dummy", "unset it: highway-env draws nothing (black frames) under the dummy driver")
        if not config.get("offscreen_rendering"):
            raise ConfigError("config.offscreen_rendering", config.get("offscreen_rendering"),
                              "must be true: a pygame window needs a display (and its EGL use breaks MuJoCo's)", source=str(settings_path))
        height, width = self.resolution
        config.update(screen_width=width, screen_height=height, scaling=min(height, width) / float(settings["view_metres"]))
        self.inner = gym.make("parking-v0", render_mode="rgb_array", config=config)
        self.dt = 1.0 / config["policy_frequency"]
        self.metadata = {"render_modes": ["rgb_array"], "render_fps": config["policy_frequency"]}
        self.observation_space = observation_space(self.embodiment, self.resolution, [-40.0, -10.0], [40.0, 10.0])
        self.action_space = action_space(self.embodiment, -MAX_WAYPOINT, MAX_WAYPOINT)
        self.goal_spot = ("upper", 1)
        self._yaw_rate = 0.0

    @property
    def vehicle(self):
        return self.inner.unwrapped.vehicle

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        self.inner.reset(seed=int(self.np_random.integers(2**31 - 1)))
        pairs = [(r, str(n)) for r in ROWS for n in range(1, SPOTS_PER_ROW + 1) if INSTRUCTIONS.allows(self.split, (r, str(n)))]
        row, spot = pairs[int(self.np_random.integers(len(pairs)))]
        self.goal_spot = (row, int(spot))
        self._set_goal(row, int(spot))
        self.instruction = self._pick_instruction(spot=spot, row=row)
        self._yaw_rate = 0.0
        return self._observation(), self._info(False)

    def step(self, action):
        waypoint = np.clip(np.asarray(action, dtype=np.float64), self.action_space.low, self.action_space.high)
        vehicle = self.vehicle
        action_type = self.inner.unwrapped.action_type
        controls = waypoint_to_controls(
            waypoint, vehicle.speed, self.dt, vehicle.LENGTH,
            max_steering=float(action_type.steering_range[1]), max_acceleration=float(action_type.acceleration_range[1]),
        )
        heading = vehicle.heading
        self.inner.unwrapped.enable_auto_render = False  # else it redraws every sub-step; we render once per step
        self.inner.step(controls)
        self._yaw_rate = float(np.angle(np.exp(1j * (vehicle.heading - heading)))) / self.dt
        success = self.is_success()
        collision = bool(vehicle.crashed)
        info = self._info(success)
        info["collision"] = collision
        return self._observation(), float(success), bool(success or collision), False, info

    def render(self):
        return self.inner.render() if self.render_mode == "rgb_array" else None

    def close(self) -> None:
        self.inner.close()

    # ---- task ---------------------------------------------------------------------------------
    def _set_goal(self, row: str, spot: int) -> None:
        from highway_env.vehicle.objects import Landmark

        env = self.inner.unwrapped
        lanes = [lane for lane in env.road.network.lanes_list()]
        # upper row: lanes a->b at y > 0; lower row: b->c at y < 0; spots counted from the left
        in_row = sorted((l for l in lanes if (l.start[1] > 0) == (row == "upper")), key=lambda l: l.start[0])
        lane = in_row[spot - 1]
        old = self.vehicle.goal
        if old in env.road.objects:
            env.road.objects.remove(old)
        goal = Landmark(env.road, lane.position(lane.length / 2, 0), heading=lane.heading)
        env.road.objects.append(goal)
        self.vehicle.goal = goal

    def goal_pose(self) -> np.ndarray:
        goal = self.vehicle.goal
        return np.array([*goal.position, goal.heading])

    def is_success(self) -> bool:
        vehicle = self.vehicle
        goal = self.goal_pose()
        close = np.linalg.norm(vehicle.position - goal[:2]) < SUCCESS_DISTANCE
        aligned = abs(np.sin(vehicle.heading - goal[2])) < SUCCESS_ALIGNMENT
        return bool(close and aligned and abs(vehicle.speed) < SUCCESS_SPEED and not vehicle.crashed)

    def privileged(self) -> dict[str, Any]:
        """Rear-axle poses (the point waypoints move, see ``waypoint_to_controls``)."""
        vehicle = self.vehicle
        goal = self.goal_pose()
        return {
            "pose": rear_axle_pose(vehicle.position, vehicle.heading, vehicle.LENGTH),
            "speed": float(vehicle.speed),
            "goal": rear_axle_pose(goal[:2], goal[2], vehicle.LENGTH),
            "dt": self.dt,
        }

    def _observation(self) -> dict[str, Any]:
        image = np.ascontiguousarray(self.inner.render(), dtype=np.uint8)
        state = np.clip(np.array([self.vehicle.speed, self._yaw_rate], dtype=np.float32),
                        self.observation_space["state"].low, self.observation_space["state"].high)
        return {"images": {"bev": image}, "state": state, "instruction": self.instruction}

    def _info(self, success: bool) -> dict[str, Any]:
        row, spot = self.goal_spot
        return {"success": bool(success), "task": self.instruction, "collision": False, "goal": f"{row} {spot}"}
