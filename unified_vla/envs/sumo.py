"""SUMO through libsumo: drive a described route through a grid town with background traffic.

"turn left at the second junction and stop at the end of the street": the ego starts on a
street, the instruction names one manoeuvre (left / right / straight at the first or second
junction), the goal is the street after it; success is stopping in its last 15 m, failure a
collision, a wrong street, leaving the road, or the time limit. The ego is placed with
``vehicle.moveToXY`` from (dx, dy, dtheta) waypoints of its front bumper (SUMO's vehicle
position); SUMO drives the background cars and they react to the ego. The image is an
ego-centred, heading-up raster of roads and vehicles drawn from the network geometry.

libsumo runs the simulation inside the calling process and holds one per process: a second
env in the same process is refused (vectorised SUMO envs are subprocesses, see ``vector.py``).
The simulation is closed on ``close()``, when ``reset`` or ``step`` raise, and at interpreter
exit, so no SUMO state outlives its env.
"""

from __future__ import annotations

import atexit
from functools import lru_cache
from typing import Any

import numpy as np

from unified_vla.envs.base import InstructionSet, TaskEnv, action_space, asset_path, observation_space
from unified_vla.envs.rendering import DEFAULT_RESOLUTION, check_resolution
from unified_vla.errors import ConfigError

STEP_LENGTH = 0.5  # s per SUMO step = per waypoint (2 Hz, as prompts/sumo_car.yaml says)
MAX_WAYPOINT = np.array([7.0, 1.5, 0.8])  # |dx|, |dy| m, |dtheta| rad per step (14 m/s at most)
CAR_LENGTH = 5.0
STOP_ZONE = 15.0  # m at the end of the goal street where the car must stop
STOP_SPEED = 0.5  # m/s
COLLISION_DISTANCE = 3.0  # m between car centres
OFF_ROAD_DISTANCE = 4.0  # m from the nearest lane centre line
BACKGROUND_VEHICLES = 8
WARMUP_STEPS = 20
VIEW_METRES = 48.0
MANOEUVRES = {"left": "turn left", "right": "turn right", "straight": "go straight"}
ORDINALS = ("first", "second")

INSTRUCTIONS = InstructionSet(
    train_templates=(
        "{manoeuvre} at the {ordinal} junction and stop at the end of the street",
        "at the {ordinal} junction {manoeuvre}, then stop at the end of the road",
        "{manoeuvre} at the {ordinal} intersection and park at the end of that street",
    ),
    heldout_templates=("drive on, {manoeuvre} when you reach the {ordinal} crossing and stop before the next one",),
    heldout_pairs=frozenset({("right", "second"), ("straight", "first")}),
)

_OWNER: list[Any] = []  # the env holding this process's libsumo simulation, if any


def _libsumo():
    """``import libsumo``, with its import-time pyarrow-version notice sent to stderr.

    libsumo prints that (harmless here) notice on stdout, which would corrupt the JSON that
    benchmarks and tools print there.
    """
    import contextlib
    import sys

    with contextlib.redirect_stdout(sys.stderr):
        import libsumo
    return libsumo


def _close_simulation() -> None:
    """Close libsumo's simulation of this process (safe to call twice)."""
    libsumo = _libsumo()

    try:
        libsumo.close()
    except Exception:  # noqa: BLE001  (nothing loaded, or already closed)
        pass
    _OWNER.clear()


atexit.register(_close_simulation)


@lru_cache(maxsize=2)
def _network(path: str):
    import sumolib

    return sumolib.net.readNet(path, withInternal=True)


def _direction(edge) -> np.ndarray:
    shape = np.asarray(edge.getLane(0).getShape())
    vector = shape[-1] - shape[0]
    return vector / np.linalg.norm(vector)


def classify_turn(edge, following) -> str:
    """'left' / 'right' / 'straight' from ``edge`` onto ``following`` (by the angle between them)."""
    a, b = _direction(edge), _direction(following)
    cross, dot = a[0] * b[1] - a[1] * b[0], float(a @ b)
    if dot > 0.7:
        return "straight"
    return "left" if cross > 0 else "right"


def plan_route(edge, manoeuvre: str, ordinal: str) -> list | None:
    """Edges from ``edge`` to the goal street, or None if the grid has no such manoeuvre there."""
    route = [edge]
    junctions = 2 if ordinal == "second" else 1
    for junction in range(junctions):
        wanted = manoeuvre if junction == junctions - 1 else "straight"
        options = [e for e in route[-1].getOutgoing() if classify_turn(route[-1], e) == wanted]
        if not options:
            return None
        route.append(options[0])
    return route


class SumoDriveEnv(TaskEnv):
    """``uvla/SumoDrive-v0``: language-specified route following in SUMO traffic."""

    embodiment_name = "sumo_car"
    instructions = INSTRUCTIONS
    metadata = {"render_modes": ["rgb_array"], "render_fps": int(1 / STEP_LENGTH)}

    def __init__(self, resolution: int | tuple[int, int] = DEFAULT_RESOLUTION, split: str = "train",
                 render_mode: str | None = None, background_vehicles: int = BACKGROUND_VEHICLES) -> None:
        super().__init__(split=split, render_mode=render_mode)
        self.resolution = check_resolution(resolution)
        if not 0 <= background_vehicles <= 50:
            raise ConfigError("background_vehicles", background_vehicles, "between 0 and 50")
        self.background_vehicles = background_vehicles
        self.net_path = str(asset_path("sumo", "grid.net.xml"))
        self.net = _network(self.net_path)
        self.streets = [e for e in self.net.getEdges() if not e.getID().startswith(":")]
        self.observation_space = observation_space(self.embodiment, self.resolution, [-1.0, -3.0], [MAX_WAYPOINT[0] / STEP_LENGTH + 1, 3.0])
        self.action_space = action_space(self.embodiment, -MAX_WAYPOINT, MAX_WAYPOINT)
        self._lane_polylines = [np.asarray(lane.getShape()) for e in self.net.getEdges() for lane in e.getLanes()]
        self._segment_starts = np.concatenate([line[:-1] for line in self._lane_polylines])  # [S, 2]
        self._segment_vectors = np.concatenate([np.diff(line, axis=0) for line in self._lane_polylines])  # [S, 2]
        self._junction_polygons = [np.asarray(n.getShape()) for n in self.net.getNodes() if len(n.getShape()) >= 3]
        # every road point once, so a frame transforms them in one matrix product
        shapes = self._junction_polygons + self._lane_polylines
        self._road_points = np.concatenate(shapes)  # [P, 2]
        self._road_slices = np.cumsum([0] + [len(shape) for shape in shapes])
        self._road_centres = np.array([shape.mean(0) for shape in shapes])
        self._road_radii = np.array([np.max(np.linalg.norm(shape - shape.mean(0), axis=1)) for shape in shapes])
        self.route: list = []
        self.pose = np.zeros(3)  # front bumper x, y, heading (rad, CCW from east)
        self.speed = 0.0
        self.yaw_rate = 0.0
        self._background_count = 0
        self._loaded = False

    # ---- simulation lifetime -----------------------------------------------------------------
    def _start(self, seed: int) -> None:
        libsumo = _libsumo()

        if _OWNER and _OWNER[0] is not self:
            raise ConfigError(
                "SumoDriveEnv", "a second instance in one process",
                "libsumo holds one simulation per process; close the other env or use make_vector_env (subprocesses)",
            )
        args = ["-n", self.net_path, "--step-length", str(STEP_LENGTH), "--seed", str(seed),
                "--no-step-log", "true", "--no-warnings", "true", "--collision.action", "none",
                "--time-to-teleport", "-1", "--random", "false"]
        if self._loaded:
            libsumo.load(args)
        else:
            libsumo.start(["sumo", *args])
            _OWNER[:] = [self]
            self._loaded = True

    def close(self) -> None:
        if self._loaded and _OWNER and _OWNER[0] is self:
            _close_simulation()
        self._loaded = False

    # ---- gymnasium API -------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        try:
            return self._reset()
        except Exception:
            self.close()
            raise

    def _reset(self):
        libsumo = _libsumo()

        rng = self.np_random
        self._start(int(rng.integers(2**31 - 1)))
        self._background_count = 0
        for _ in range(self.background_vehicles):
            self._add_background_vehicle()
        for _ in range(WARMUP_STEPS):
            libsumo.simulationStep()
        pairs = [(m, o) for m in MANOEUVRES for o in ORDINALS if INSTRUCTIONS.allows(self.split, (m, o))]
        while True:
            manoeuvre, ordinal = pairs[int(rng.integers(len(pairs)))]
            edge = self.streets[int(rng.integers(len(self.streets)))]
            route = plan_route(edge, manoeuvre, ordinal)
            if route is None:
                continue
            start = np.asarray(edge.getLane(0).getShape())
            direction = _direction(edge)
            front = start[0] + direction * (CAR_LENGTH + 3.0)
            if self._clear_of_traffic(front, radius=15.0):
                break
        self.route = route
        self.goal = route[-1]
        self.manoeuvre = (manoeuvre, ordinal)
        self.instruction = self._pick_instruction(manoeuvre=MANOEUVRES[manoeuvre], ordinal=ordinal)
        libsumo.route.add("ego_route", [e.getID() for e in route])
        libsumo.vehicle.add("ego", "ego_route", departPos=str(CAR_LENGTH + 3.0), departSpeed="0")
        libsumo.vehicle.setColor("ego", (0, 220, 255, 255))
        libsumo.vehicle.setSpeedMode("ego", 0)
        libsumo.simulationStep()
        heading = float(np.arctan2(direction[1], direction[0]))
        self.pose = np.array([*front, heading])
        self._place_ego()
        libsumo.simulationStep()
        self.speed, self.yaw_rate = 0.0, 0.0
        self.road = self.route[0].getID()
        return self._observation(), self._info(False, {})

    def step(self, action):
        try:
            return self._step(action)
        except Exception:
            self.close()
            raise

    def _step(self, action):
        libsumo = _libsumo()

        waypoint = np.clip(np.asarray(action, dtype=np.float64), self.action_space.low, self.action_space.high)
        x, y, heading = self.pose
        c, s = np.cos(heading), np.sin(heading)
        self.pose = np.array([x + c * waypoint[0] - s * waypoint[1], y + s * waypoint[0] + c * waypoint[1],
                              float(np.angle(np.exp(1j * (heading + waypoint[2]))))])
        self.speed = float(np.hypot(waypoint[0], waypoint[1]) * np.sign(waypoint[0] or 1.0) / STEP_LENGTH)
        self.yaw_rate = float(waypoint[2] / STEP_LENGTH)
        self._place_ego()
        libsumo.simulationStep()
        if len(libsumo.vehicle.getIDList()) - 1 < self.background_vehicles:
            self._add_background_vehicle()
        events = self._events()
        success = (
            self.road == self.goal.getID()
            and self._lane_position() >= self.goal.getLength() - STOP_ZONE
            and abs(self.speed) < STOP_SPEED
        )
        failed = any(events.values())
        return self._observation(), float(success), bool(success or failed), False, self._info(success, events)

    def render(self):
        return self._raster() if self.render_mode == "rgb_array" else None

    # ---- task ---------------------------------------------------------------------------------
    def _place_ego(self) -> None:
        libsumo = _libsumo()

        x, y, heading = self.pose
        angle = (90.0 - np.degrees(heading)) % 360.0  # SUMO: degrees, 0 = north, clockwise
        libsumo.vehicle.moveToXY("ego", "", -1, float(x), float(y), float(angle), 2)

    def _lane_position(self) -> float:
        """Metres travelled along the ego's current street (by projection on its lane)."""
        lane = self.net.getEdge(self.road).getLane(0) if not self.road.startswith(":") else None
        if lane is None:
            return 0.0
        shape = np.asarray(lane.getShape())
        return float((self.pose[:2] - shape[0]) @ _direction(self.net.getEdge(self.road)))

    def _events(self) -> dict[str, bool]:
        libsumo = _libsumo()

        road = libsumo.vehicle.getRoadID("ego")
        if road and not road.startswith(":"):
            self.road = road
        route_ids = [e.getID() for e in self.route]
        centre = self._centre(self.pose)
        collision = any(
            np.linalg.norm(self._centre(self._vehicle_pose(v)) - centre) < COLLISION_DISTANCE
            for v in libsumo.vehicle.getIDList() if v != "ego"
        )
        return {
            "collision": bool(collision),
            "wrong_street": self.road not in route_ids,
            "off_road": self._distance_to_road(self.pose[:2]) > OFF_ROAD_DISTANCE,
        }

    def _distance_to_road(self, point: np.ndarray) -> float:
        """Distance to the nearest lane centre line."""
        a, ab = self._segment_starts, self._segment_vectors
        t = np.clip(np.einsum("ij,ij->i", point - a, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-9), 0, 1)
        return float(np.min(np.linalg.norm(a + t[:, None] * ab - point, axis=1)))

    @staticmethod
    def _centre(pose: np.ndarray) -> np.ndarray:
        return pose[:2] - CAR_LENGTH / 2 * np.array([np.cos(pose[2]), np.sin(pose[2])])

    @staticmethod
    def _vehicle_pose(vehicle: str) -> np.ndarray:
        libsumo = _libsumo()

        x, y = libsumo.vehicle.getPosition(vehicle)
        return np.array([x, y, np.radians(90.0 - libsumo.vehicle.getAngle(vehicle))])

    def _clear_of_traffic(self, point: np.ndarray, radius: float) -> bool:
        libsumo = _libsumo()

        return all(np.linalg.norm(np.asarray(libsumo.vehicle.getPosition(v)) - point) > radius
                   for v in libsumo.vehicle.getIDList())

    def _add_background_vehicle(self) -> None:
        libsumo = _libsumo()

        rng = self.np_random
        for _ in range(10):
            a, b = (self.streets[int(i)] for i in rng.integers(len(self.streets), size=2))
            route = libsumo.simulation.findRoute(a.getID(), b.getID())
            if len(route.edges) >= 2:
                break
        else:
            return
        name = f"bg{self._background_count}"
        self._background_count += 1
        libsumo.route.add(f"{name}_route", list(route.edges))
        libsumo.vehicle.add(name, f"{name}_route", departPos=f"{rng.uniform(0, a.getLength() - 10):.1f}", departSpeed="max")
        libsumo.vehicle.setColor(name, (240, 200, 40, 255))

    def privileged(self) -> dict[str, Any]:
        libsumo = _libsumo()

        polyline = []
        for edge, following in zip(self.route, [*self.route[1:], None]):
            polyline.extend(edge.getLane(0).getShape())
            if following is not None:
                via = edge.getConnections(following)[0].getViaLaneID()
                if via:
                    polyline.extend(self.net.getLane(via).getShape())
        others = [self._vehicle_pose(v) for v in libsumo.vehicle.getIDList() if v != "ego"]
        goal_shape = np.asarray(self.goal.getLane(0).getShape())
        return {
            "pose": self.pose.copy(),
            "speed": self.speed,
            "path": np.asarray(polyline, dtype=np.float64),
            "stop_point": goal_shape[-1] - _direction(self.goal) * (STOP_ZONE / 2),
            "others": np.asarray(others).reshape(-1, 3),
            "dt": STEP_LENGTH,
        }

    # ---- observation --------------------------------------------------------------------------
    def _raster(self) -> np.ndarray:
        """Ego-centred bird's-eye view, heading up: roads grey, cars yellow, the ego cyan."""
        libsumo = _libsumo()
        from PIL import Image, ImageDraw

        height, width = self.resolution
        scale = min(height, width) / VIEW_METRES  # pixels per metre
        x0, y0, heading = self.pose
        rotation = np.pi / 2 - heading  # world -> ego frame, heading pointing up

        c, s = np.cos(rotation), np.sin(rotation)

        def to_pixels(points: np.ndarray) -> np.ndarray:  # [n, 2] world -> [n, 2] pixels
            p = np.asarray(points, dtype=np.float64) - (x0, y0)
            ex, ey = c * p[:, 0] - s * p[:, 1], s * p[:, 0] + c * p[:, 1]
            return np.stack([width / 2 + ex * scale, height * 0.65 - ey * scale], axis=1)

        image = Image.new("RGB", (width, height), (34, 64, 34))
        draw = ImageDraw.Draw(image)
        pixels = to_pixels(self._road_points)
        visible = np.linalg.norm(self._road_centres - (x0, y0), axis=1) < self._road_radii + VIEW_METRES
        lane_px = max(int(round(3.2 * scale)), 1)
        junctions = len(self._junction_polygons)
        for k in np.flatnonzero(visible):
            points = [tuple(p) for p in pixels[self._road_slices[k] : self._road_slices[k + 1]]]
            if k < junctions:
                draw.polygon(points, fill=(96, 96, 96))
            else:
                draw.line(points, fill=(96, 96, 96), width=lane_px)
        for vehicle in libsumo.vehicle.getIDList():
            pose = self.pose if vehicle == "ego" else self._vehicle_pose(vehicle)
            forward = np.array([np.cos(pose[2]), np.sin(pose[2])])
            left = np.array([-forward[1], forward[0]])
            front, back = pose[:2], pose[:2] - CAR_LENGTH * forward
            corners = np.array([front + 0.9 * left, front - 0.9 * left, back - 0.9 * left, back + 0.9 * left])
            draw.polygon([tuple(p) for p in to_pixels(corners)], fill=(0, 220, 255) if vehicle == "ego" else (240, 200, 40))
        return np.asarray(image, dtype=np.uint8)

    def _observation(self) -> dict[str, Any]:
        state = np.clip(np.array([self.speed, self.yaw_rate], dtype=np.float32),
                        self.observation_space["state"].low, self.observation_space["state"].high)
        return {"images": {"bev": self._raster()}, "state": state, "instruction": self.instruction}

    def _info(self, success: bool, events: dict[str, bool]) -> dict[str, Any]:
        return {"success": bool(success), "task": self.instruction, "road": self.road,
                "collision": bool(events.get("collision", False)), "wrong_street": bool(events.get("wrong_street", False)),
                "off_road": bool(events.get("off_road", False))}
