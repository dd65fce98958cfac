"""The simulator: a track, a world, a car and a camera rig, stepped at a fixed rate.

It knows nothing of learning: it takes controls (throttle, steering, brake), advances the
car, reports ground truth and renders camera frames on request. The car follows either a
closed track (a loop) or a route through a town; on a route, a car that takes another lane
than the route's at a junction has made a wrong turn, and the route is planned again from
where it is to the same goal.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass, field

import numpy as np

from drivelab import _validate as v
from drivelab.sim.camera import Camera, CameraConfig, select_cameras, udacity_rig, validate_rig
from drivelab.sim.render import CameraRenderer, TopDownRenderer
from drivelab.sim.route import Route, replan
from drivelab.sim.scenario import Scenario, ScenarioConfig, scenario_objects, scenario_poses
from drivelab.sim.scene import SceneMesh
from drivelab.sim.town import Town, TownConfig
from drivelab.sim.track import Track, TrackConfig
from drivelab.sim.vehicle import Vehicle, VehicleConfig
from drivelab.sim.world import World, WorldConfig, WorldObjects, build_town_world, build_world

SIM_VERSION = "0.2.0"  #: 0.2: obstacles are a per-episode scenario layer (placed by their own seeded generators)


@dataclass(frozen=True)
class SimConfig:
    track: TrackConfig = field(default_factory=TrackConfig)
    town: TownConfig = field(default_factory=TownConfig)  #: the towns of routes
    vehicle: VehicleConfig = field(default_factory=VehicleConfig)
    world: WorldConfig = field(default_factory=WorldConfig)
    cameras: tuple[CameraConfig, ...] = field(default_factory=udacity_rig)
    dt_s: float = 1.0 / 30.0  #: fixed step (the paper records at 30 fps)
    scenario: ScenarioConfig = field(default_factory=ScenarioConfig)  #: what stands on the road (per reset, see ``reset(scenario=)``)

    def __post_init__(self) -> None:
        validate_rig(self.cameras)
        v.in_range("SimConfig", "dt_s", self.dt_s, 1e-3, 0.5)


@dataclass(frozen=True)
class GroundTruth:
    """What the simulator knows about the car after a step. Signs: left +, counter-clockwise +."""

    time_s: float
    x_m: float
    y_m: float
    yaw_rad: float
    speed_mps: float
    lateral_offset_m: float  #: distance to the lane center, positive = car left of it
    heading_error_rad: float  #: car yaw minus lane heading, positive = car points left
    lane_curvature_inv_m: float  #: of the lane at the car, positive = bends left
    s_m: float  #: arc length along the track
    progress_m: float  #: distance driven along the track since reset (negative when reversing)
    lap: int  #: completed laps
    off_road: bool  #: a wheel is beyond the road edge
    collision: bool  #: the body overlaps an object's footprint
    steering: float  #: applied steering command, positive = right
    throttle: float
    brake: float
    collision_index: int = -1  #: index in ``sim.scenario.obstacles`` of the obstacle the body overlaps (-1: none)
    command: str = "follow"  #: on a route, what to do at the next junction (CARLA's: follow, left, right, straight)
    wrong_turns: int = 0  #: on a route, junctions left by another lane than the route's since reset

    def as_dict(self) -> dict[str, float | int | bool]:
        return dict(self.__dict__)


_WORLD_CACHE: OrderedDict[tuple, World] = OrderedDict()
_WORLD_CACHE_SIZE = 2


def load_world(seed: int, track_config: TrackConfig | TownConfig, world_config: WorldConfig) -> World:
    """Build (or reuse) the world of a track seed, or of a town seed with a ``TownConfig``; the last few stay cached since
    a build takes ~1 s."""
    key = (int(seed), track_config, world_config)
    if key in _WORLD_CACHE:
        _WORLD_CACHE.move_to_end(key)
        return _WORLD_CACHE[key]
    if isinstance(track_config, TownConfig):
        world = build_town_world(Town.generate(int(seed), track_config), world_config)
    else:
        world = build_world(Track.generate(int(seed), track_config), world_config)
    _WORLD_CACHE[key] = world
    while len(_WORLD_CACHE) > _WORLD_CACHE_SIZE:
        _WORLD_CACHE.popitem(last=False)
    return world


class Simulator:
    def __init__(
        self,
        track_seed: int,
        config: SimConfig | None = None,
        track: Track | None = None,
        scenario: Scenario | ScenarioConfig | None = None,
        route: Route | None = None,
    ) -> None:
        """The simulator of track ``track_seed``; or of a given ``track`` (e.g. :meth:`Track.circle`); or, with a
        ``route`` (``track_seed`` is then its town's seed), of that route through its town.

        ``scenario``: the obstacles on the road (default: ``config.scenario`` built for this track).
        """
        self.config = config or SimConfig()
        self.track_seed = int(track_seed)
        self.planned_route = self.route = route
        if route is not None:
            if route.town_seed != self.track_seed:
                raise ValueError(f"the route is in town {route.town_seed}, not in town {self.track_seed}")
            self.world = load_world(self.track_seed, self.config.town, self.config.world)
            self.track = route.track
        else:
            self.world = (
                build_world(track, self.config.world)
                if track is not None
                else load_world(self.track_seed, self.config.track, self.config.world)
            )
            self.track = self.world.track
        self.cameras = {c.name: Camera(c) for c in self.config.cameras}
        self._camera_renderers: dict[str, CameraRenderer] | None = None  # built on the first frame (an RL env may never render)
        self._topdown: dict[tuple[int, float], TopDownRenderer] = {}
        self.vehicle = Vehicle(self.config.vehicle)
        self._static = self._collision_set(self.world.objects)
        self._static_grid = _object_grid(self.world.objects.xy, self._static[2] + self._car_reach_m)
        self.set_scenario(scenario if scenario is not None else self.config.scenario)
        self.reset()

    def set_route(self, route: Route) -> GroundTruth:
        """Drive ``route`` from now on (a route in this simulator's town; the world and the cameras stay), reset to its
        start."""
        if self.planned_route is None or route.town_seed != self.track_seed:
            raise ValueError(f"set_route takes a route in this simulator's town ({self.track_seed}), got town {route.town_seed}")
        self.planned_route = self.route = route
        self.track = route.track
        return self.reset()

    @property
    def _renderers(self) -> dict[str, CameraRenderer]:
        """The cameras' renderers, with the static scenery's mesh and the world's pictures, made when first asked for."""
        if self._camera_renderers is None:
            mesh = SceneMesh(self.world.objects, self.world.sun_dir)
            self._camera_renderers = {n: CameraRenderer(c, self.world, mesh) for n, c in self.cameras.items()}
        return self._camera_renderers

    # --- scenario: the dynamic layer ----------------------------------------------------------
    def set_scenario(self, scenario: Scenario | ScenarioConfig | None) -> Scenario:
        """Place a scenario's obstacles (the static world stays as it is); None: no obstacles."""
        if scenario is None:
            scenario = Scenario()
        elif isinstance(scenario, ScenarioConfig):
            scenario = scenario.build(self.track)
        elif not isinstance(scenario, Scenario):
            raise TypeError(f"scenario must be a Scenario, a ScenarioConfig or None, got {type(scenario).__name__}")
        self.scenario = scenario
        self._place_obstacles(0.0)
        return scenario

    def _place_obstacles(self, time_s: float) -> None:
        self.obstacles = scenario_objects(self.track, self.scenario, time_s)
        if self.world.brightness != 1.0:  # lit like the world around them
            self.obstacles.color = np.clip(self.obstacles.color * self.world.brightness, 0, 255).astype(np.uint8)
        self._dynamic = self._collision_set(self.obstacles)
        self._mesh: SceneMesh | None = None  # built when a camera first needs it: a moving obstacle moves every step

    @property
    def _dynamic_mesh(self) -> SceneMesh | None:
        """The obstacles' mesh for the cameras (None: no obstacles), built once per placement, only if a camera renders."""
        if self._mesh is None and len(self.obstacles):
            self._mesh = SceneMesh(self.obstacles, self.world.sun_dir)
        return self._mesh

    def _move_obstacles(self, time_s: float) -> None:
        """Moving obstacles to where they are at ``time_s``: new positions, the same mesh moved (nothing rebuilt)."""
        xy, yaw = scenario_poses(self.track, self.scenario, time_s)
        self.obstacles.xy, self.obstacles.yaw = xy, yaw  # new arrays: earlier ground truth keeps its own
        if self._mesh is not None:  # else built where they are when a camera first needs it
            self._mesh.move(xy, yaw)

    @staticmethod
    def _collision_set(o: WorldObjects) -> tuple[WorldObjects, np.ndarray, np.ndarray]:
        half = o.footprint_half_extents()
        return o, half, np.hypot(half[:, 0], half[:, 1]) if len(o) else np.zeros(0)

    # --- stepping ---------------------------------------------------------------------------
    def reset(
        self,
        s_m: float = 0.0,
        lateral_offset_m: float = 0.0,
        heading_offset_rad: float = 0.0,
        speed_mps: float = 0.0,
        scenario: Scenario | ScenarioConfig | None = None,
    ) -> GroundTruth:
        """Put the car on the lane at arc length ``s_m`` (at rest by default); a ``scenario`` replaces the obstacles.

        On a route, ``s_m`` is along the route as planned (a wrong turn's new plan is forgotten)."""
        if self.planned_route is not None:
            self.route, self.track = self.planned_route, self.planned_route.track
        if scenario is not None:
            self.set_scenario(scenario)
        elif self.scenario.moving:
            self._move_obstacles(0.0)
        x, y, yaw = self.track.lane_pose(s_m, lateral_offset_m)
        self.vehicle.reset(x, y, yaw + heading_offset_rad, speed_mps)
        self.time_s = 0.0
        self._hint = None
        self._s_prev = None
        self._progress = 0.0
        self.wrong_turns = 0
        self.ground_truth = self._measure()
        return self.ground_truth

    @property
    def route_remaining_m(self) -> float:
        """On a route: the distance along the (current) route from the car to the goal; inf on a loop."""
        if self.route is None:
            return math.inf
        return self.route.goal_s_m - self.ground_truth.s_m

    @property
    def goal_reached(self) -> bool:
        return self.route is not None and self.route_remaining_m <= 0.0

    def place_on_lane_center(self, max_advance_m: float = 40.0) -> GroundTruth:
        """Put the car back on the lane center, aligned with the lane (a safety driver's intervention).

        Where the lane center is occupied (the car hit something standing in the lane), the car is
        put down just past it, in steps of 0.5 m up to ``max_advance_m`` ahead, as a safety driver
        would steer around it; the distance skipped does not count as progress.
        """
        gt = self.ground_truth
        st = self.vehicle.state
        for ahead in np.arange(0.0, max_advance_m + 1e-9, 0.5):
            st.x_m, st.y_m, st.yaw_rad = self.track.lane_pose(gt.s_m + float(ahead))
            if not self._collides():
                break
        self._hint = None
        self.ground_truth = self._measure(keep_progress=True)
        return self.ground_truth

    def step(self, throttle: float, steering: float, brake: float) -> GroundTruth:
        for name, val in (("throttle", throttle), ("steering", steering), ("brake", brake)):
            if not math.isfinite(val):
                raise ValueError(f"control {name} must be a finite number, got {val!r}")
        self.vehicle.step(float(throttle), float(steering), float(brake), self.config.dt_s)
        self.time_s += self.config.dt_s
        if self.scenario.moving:
            self._move_obstacles(self.time_s)
        self.ground_truth = self._measure()
        return self.ground_truth

    def _measure(self, keep_progress: bool = False) -> GroundTruth:
        st, tr = self.vehicle.state, self.track
        i, s, road_off, heading, k = tr.project_point(st.x_m, st.y_m, self._hint)
        if self.route is not None and abs(road_off - tr.lane_offset_m) > _WRONG_TURN_CHECK_M and self._took_another_lane():
            tr = self.track  # planned again from the lane the car is on
            i, s, road_off, heading, k = tr.project_point(st.x_m, st.y_m)
            self._s_prev = None  # progress goes on from the new route's arc length
        self._hint = i
        if self.route is not None:
            off_road = not self.world.on_road(self.vehicle.wheels())
        else:
            half = tr.road_half_width_m
            off_road = False
            for wx, wy in self.vehicle.wheels():
                if not tr.offset_within(wx, wy, i, half):
                    off_road = True
                    break
        if self._s_prev is not None and not keep_progress:
            ds = s - self._s_prev
            self._progress += (ds + tr.length_m / 2) % tr.length_m - tr.length_m / 2 if tr.closed else ds
        self._s_prev = s
        hit = self._obstacle_hit()
        collision = hit >= 0 or self._hits_static()
        return GroundTruth(
            time_s=self.time_s,
            x_m=st.x_m,
            y_m=st.y_m,
            yaw_rad=st.yaw_rad,
            speed_mps=st.speed_mps,
            lateral_offset_m=road_off - tr.lane_offset_m,
            heading_error_rad=(st.yaw_rad - heading + math.pi) % (2 * math.pi) - math.pi,
            lane_curvature_inv_m=float(k / (1.0 - k * tr.lane_offset_m)),
            s_m=s,
            progress_m=self._progress,
            lap=int(math.floor(self._progress / tr.length_m)) if self._progress > 0 and tr.closed else 0,
            off_road=off_road,
            collision=collision,
            collision_index=hit,
            steering=st.steering,
            throttle=st.throttle,
            brake=st.brake,
            command=self.route.command_at(s) if self.route is not None else "follow",
            wrong_turns=self.wrong_turns,
        )

    def _took_another_lane(self) -> bool:
        """Whether the car, off its route's lane, is on a lane the route does not take (then: a wrong turn, planned
        again from there; the route becomes the new plan)."""
        assert self.route is not None
        st = self.vehicle.state
        town = self.world.town
        try:
            lane_id, lane_s, lane_offset_m = town.locate(st.x_m, st.y_m, st.yaw_rad)
        except ValueError:  # on no lane: off the road, for the safety driver
            return False
        if lane_id in self.route.lane_ids or abs(lane_offset_m) > town.config.lane_width_m / 2:
            return False
        # the oncoming lane (passing an obstacle) is no turn: a wrong turn's lane points the car's way
        if abs((st.yaw_rad - float(town.lanes[lane_id].path.heading_at(lane_s)) + math.pi) % (2 * math.pi) - math.pi) > math.pi / 3:
            return False
        self.route = replan(self.world.town, self.route, st.x_m, st.y_m, st.yaw_rad)
        self.track = self.route.track
        self.wrong_turns += 1
        return True

    def _collides(self) -> bool:
        return self._collides_with(*self._dynamic) or self._hits_static()

    def _obstacle_hit(self) -> int:
        """Index of the first scenario obstacle the car's body overlaps, -1 when none (no cost without obstacles)."""
        o, _, reach = self._dynamic
        if len(o) == 0:
            return -1
        # most steps no obstacle is near: a few float operations say so (1e-6 m wider than the test's circles, so they
        # never skip what it would test) instead of its array operations
        st, car_m = self.vehicle.state, self._car_reach_m + 1e-6
        x, y = st.x_m, st.y_m
        if all((ox - x) ** 2 + (oy - y) ** 2 >= (r + car_m) ** 2 for (ox, oy), r in zip(o.xy.tolist(), reach.tolist(), strict=True)):
            return -1
        return self._first_hit(*self._dynamic)

    @property
    def _car_reach_m(self) -> float:
        return math.hypot(self.vehicle.config.length_m, self.vehicle.config.width_m) / 2

    def _hits_static(self) -> bool:
        """Whether the car's body overlaps scenery: only the objects of the car's grid cell are tested."""
        st = self.vehicle.state
        near = self._static_grid.get((math.floor(st.x_m / _GRID_M), math.floor(st.y_m / _GRID_M)))
        return bool(near) and self._first_hit(*self._static, candidates=near) >= 0

    def _collides_with(self, o: WorldObjects, half: np.ndarray, reach: np.ndarray) -> bool:
        return self._first_hit(o, half, reach) >= 0

    def _first_hit(self, o: WorldObjects, half: np.ndarray, reach: np.ndarray, candidates: list[int] | None = None) -> int:
        if len(o) == 0:
            return -1
        st, cfg = self.vehicle.state, self.vehicle.config
        if candidates is None:
            d = np.hypot(o.xy[:, 0] - st.x_m, o.xy[:, 1] - st.y_m)
            near = np.nonzero(d < reach + self._car_reach_m)[0]
        else:
            near = [i for i in candidates if math.hypot(o.xy[i, 0] - st.x_m, o.xy[i, 1] - st.y_m) < reach[i] + self._car_reach_m]
        for i in near:  # separating-axis test between two rectangles
            if _rects_overlap(
                (st.x_m, st.y_m),
                st.yaw_rad,
                cfg.length_m / 2,
                cfg.width_m / 2,
                o.xy[i],
                float(o.yaw[i]),
                float(half[i, 0]),
                float(half[i, 1]),
            ):
                return int(i)
        return -1

    # --- rendering --------------------------------------------------------------------------
    @property
    def camera_names(self) -> list[str]:
        return list(self.cameras)

    def render(self, names: list[str] | tuple[str, ...] | None = None) -> dict[str, np.ndarray]:
        """Frames (H, W, 3) RGB uint8 of the named cameras (all by default) at the car's pose."""
        names = list(self.cameras) if names is None else [c.name for c in select_cameras(self.config.cameras, names)]
        st = self.vehicle.state
        return {n: self._renderers[n].render(st.x_m, st.y_m, st.yaw_rad, dynamic=self._dynamic_mesh) for n in names}

    def render_camera(self, name: str, out: np.ndarray | None = None) -> np.ndarray:
        if name not in self._renderers:
            select_cameras(self.config.cameras, [name])  # raises with the valid names
        st = self.vehicle.state
        return self._renderers[name].render(st.x_m, st.y_m, st.yaw_rad, out=out, dynamic=self._dynamic_mesh)

    def render_pose(self, name: str, x_m: float, y_m: float, yaw_rad: float) -> np.ndarray:
        """A frame of one camera with the car at an arbitrary pose (for augmentation checks)."""
        select_cameras(self.config.cameras, [name])
        return self._renderers[name].render(x_m, y_m, yaw_rad, dynamic=self._dynamic_mesh)

    def render_topdown(self, size_px: int = 320, span_m: float = 60.0, trail_xy: np.ndarray | None = None) -> np.ndarray:
        key = (size_px, span_m)
        if key not in self._topdown:
            self._topdown[key] = TopDownRenderer(self.world, size_px, span_m)
        st, cfg = self.vehicle.state, self.vehicle.config
        return self._topdown[key].render(st.x_m, st.y_m, st.yaw_rad, (cfg.length_m, cfg.width_m), trail_xy, dynamic=self.obstacles)


_GRID_M = 16.0  #: cell size of the scenery's collision grid
_WRONG_TURN_CHECK_M = 0.6  #: on a route, the car is looked up in the town's lanes once this far from the route's lane


def _object_grid(xy: np.ndarray, radius_m: np.ndarray) -> dict[tuple[int, int], list[int]]:
    """Grid cell -> the objects (ascending) whose circle of ``radius_m`` around their center reaches into the cell."""
    grid: dict[tuple[int, int], list[int]] = {}
    for i, ((x, y), r) in enumerate(zip(np.asarray(xy).tolist(), np.asarray(radius_m).tolist(), strict=True)):
        for gx in range(math.floor((x - r) / _GRID_M), math.floor((x + r) / _GRID_M) + 1):
            for gy in range(math.floor((y - r) / _GRID_M), math.floor((y + r) / _GRID_M) + 1):
                grid.setdefault((gx, gy), []).append(i)
    return grid


def _corners(c: tuple[float, float] | np.ndarray, yaw: float, hl: float, hw: float) -> np.ndarray:
    """(4, 2) corners of a rectangle, in order around it."""
    ax, ay = math.cos(yaw), math.sin(yaw)
    local = np.array([(hl, hw), (-hl, hw), (-hl, -hw), (hl, -hw)])
    return np.column_stack((c[0] + local[:, 0] * ax - local[:, 1] * ay, c[1] + local[:, 0] * ay + local[:, 1] * ax))


def _points_to_edges_m(points: np.ndarray, poly: np.ndarray) -> float:
    """The shortest distance from any of ``points`` (N, 2) to any edge of the closed polygon ``poly`` (M, 2)."""
    a, b = poly, np.roll(poly, -1, axis=0)
    ab = b - a  # (M, 2)
    ap = points[:, None, :] - a[None, :, :]  # (N, M, 2)
    t = np.clip((ap * ab).sum(-1) / (ab * ab).sum(-1), 0.0, 1.0)
    return float(np.hypot(*(ap - t[..., None] * ab).transpose(2, 0, 1)).min())


def rects_gap_m(c1: tuple[float, float], yaw1: float, hl1: float, hw1: float, c2: np.ndarray, yaw2: float, hl2: float, hw2: float) -> float:
    """The shortest distance between two rectangles (center, yaw, half length, half width), 0 where they overlap.

    For two convex polygons apart, the nearest points include a corner of one of them, so the corners of each against
    the edges of the other give it exactly.
    """
    if _rects_overlap(c1, yaw1, hl1, hw1, c2, yaw2, hl2, hw2):
        return 0.0
    p1, p2 = _corners(c1, yaw1, hl1, hw1), _corners(c2, yaw2, hl2, hw2)
    return min(_points_to_edges_m(p1, p2), _points_to_edges_m(p2, p1))


def _rects_overlap(
    c1: tuple[float, float], yaw1: float, hl1: float, hw1: float, c2: np.ndarray, yaw2: float, hl2: float, hw2: float
) -> bool:
    dx, dy = float(c2[0]) - c1[0], float(c2[1]) - c1[1]
    axes = [
        (math.cos(yaw1), math.sin(yaw1)),
        (-math.sin(yaw1), math.cos(yaw1)),
        (math.cos(yaw2), math.sin(yaw2)),
        (-math.sin(yaw2), math.cos(yaw2)),
    ]
    a1, b1, a2, b2 = axes
    for ax, ay in axes:
        r1 = hl1 * abs(a1[0] * ax + a1[1] * ay) + hw1 * abs(b1[0] * ax + b1[1] * ay)
        r2 = hl2 * abs(a2[0] * ax + a2[1] * ay) + hw2 * abs(b2[0] * ax + b2[1] * ay)
        if abs(dx * ax + dy * ay) > r1 + r2:
            return False
    return True
