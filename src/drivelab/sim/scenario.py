"""Scenarios: what stands on the road, kept apart from how it looks and from the static world.

A :class:`Scenario` is a list of :class:`Obstacle` records placed in track coordinates (arc
length ``s_m`` along the road's center line, ``lateral_m`` from it, left +). The simulator takes
a new scenario at every ``reset`` without rebuilding its world: the ground texture and the
scenery stay cached, obstacles are a dynamic layer drawn over them. Scenarios are made by
named, seeded generators (:data:`SCENARIOS`), so (track seed, scenario name, scenario seed)
always gives the same obstacles.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from drivelab.errors import ConfigError, UnknownNameError
from drivelab.sim.objects import OBSTACLE_KINDS, object_kind
from drivelab.sim.track import Track
from drivelab.sim.world import WorldObjects

_CAR_COLORS = ((180, 30, 30), (30, 60, 160), (220, 220, 220), (40, 40, 45), (200, 170, 40), (60, 130, 80))


@dataclass(frozen=True)
class Obstacle:
    """One object on or beside the road, in track coordinates."""

    kind: str  #: a name from :data:`drivelab.sim.objects.OBJECT_KINDS` (cone, box, stopped_car, ...)
    s_m: float  #: arc length along the road's center line at the object's center
    lateral_m: float  #: offset of its center from the road's center line, left + (the car's lane center is at ``track.lane_offset_m``)
    yaw_rad: float = 0.0  #: relative to the road's heading at ``s_m``
    size_m: tuple[float, float, float] | None = None  #: length, width, height; None: the kind's default
    color: tuple[int, int, int] | None = None  #: RGB; None: the kind's default
    speed_mps: float = 0.0  #: moves along the road at this speed (a slower vehicle ahead); 0: static

    def __post_init__(self) -> None:
        object_kind(self.kind)  # raises with the valid kinds
        for name in ("s_m", "lateral_m", "yaw_rad", "speed_mps"):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ConfigError(f"Obstacle.{name} must be a finite number, got {value!r}")
        if self.size_m is not None and (len(self.size_m) != 3 or min(self.size_m) <= 0):
            raise ConfigError(f"Obstacle.size_m must be three positive lengths (length, width, height), got {self.size_m!r}")

    @property
    def size(self) -> tuple[float, float, float]:
        return self.size_m or object_kind(self.kind).size_m

    @property
    def rgb(self) -> tuple[int, int, int]:
        return self.color or object_kind(self.kind).color

    def at_time(self, t_s: float) -> Obstacle:
        """Where a moving obstacle is ``t_s`` seconds after the start."""
        return self if self.speed_mps == 0.0 else replace(self, s_m=self.s_m + self.speed_mps * t_s)


@dataclass(frozen=True)
class Scenario:
    """A named set of obstacles for one track."""

    name: str = "none"
    obstacles: tuple[Obstacle, ...] = ()
    seed: int | None = None
    route_m: float | None = None  #: the route to drive from s = 0 (route completion is measured on it); None: a lap

    def __post_init__(self) -> None:
        # Scenario((box,)) would otherwise take the obstacles for its name and place nothing, silently
        if not isinstance(self.name, str):
            raise TypeError(
                f"Scenario.name must be a str, got {type(self.name).__name__} (obstacles go second: Scenario(name, (obstacle, ...)))"
            )
        if not isinstance(self.obstacles, (tuple, list)) or not all(isinstance(o, Obstacle) for o in self.obstacles):
            raise TypeError(f"Scenario.obstacles must be a tuple of Obstacle, got {self.obstacles!r:.80}")
        object.__setattr__(self, "obstacles", tuple(self.obstacles))

    def __len__(self) -> int:
        return len(self.obstacles)

    @property
    def moving(self) -> bool:
        return any(o.speed_mps != 0.0 for o in self.obstacles)


# --- generators ------------------------------------------------------------------------------

ScenarioGenerator = Callable[[Track, int, "ScenarioConfig"], Scenario]
SCENARIOS: dict[str, ScenarioGenerator] = {}


DIFFICULTIES = ("none", "easy", "medium", "hard", "mixed")
ACTIONS = ("none", "pass", "stop", "follow", "any")  #: what a scenario asks of the driver


@dataclass(frozen=True)
class ScenarioInfo:
    """What a named scenario is: how hard, and what the driver should do (the metrics judge stops by it)."""

    name: str
    difficulty: str  #: one of :data:`DIFFICULTIES`
    action: str  #: one of :data:`ACTIONS`: none (drive on), pass (and come back), stop (and wait), follow, any
    description: str


SCENARIO_INFO: dict[str, ScenarioInfo] = {}


def scenario_generator(
    name: str, difficulty: str = "mixed", action: str = "any", description: str = ""
) -> Callable[[ScenarioGenerator], ScenarioGenerator]:
    """Register a generator ``(track, seed, config) -> Scenario`` under ``name``, with its difficulty and expected action."""
    if difficulty not in DIFFICULTIES:
        raise UnknownNameError("scenario difficulty", difficulty, DIFFICULTIES)
    if action not in ACTIONS:
        raise UnknownNameError("scenario action", action, ACTIONS)

    def deco(fn: ScenarioGenerator) -> ScenarioGenerator:
        SCENARIOS[name] = fn
        SCENARIO_INFO[name] = ScenarioInfo(name, difficulty, action, description or (fn.__doc__ or "").strip().split("\n")[0])
        return fn

    return deco


HELDOUT_SCENARIO_SEED_START = 10000  #: scenario seeds 0-9999 are for training, >= 10000 held out (as track seeds)


def is_heldout_scenario_seed(seed: int) -> bool:
    return seed >= HELDOUT_SCENARIO_SEED_START


def scenario_info(name: str) -> ScenarioInfo:
    """The info of a named scenario; an unknown name lists the valid ones."""
    try:
        return SCENARIO_INFO[name]
    except KeyError:
        raise UnknownNameError("scenario", name, list(SCENARIOS)) from None


def check_scenario_seeds(seeds: object) -> tuple[int, ...]:
    """Scenario seeds as a tuple of integers >= 0 (0-9999 training, >= 10000 held out); anything else is a clear error."""
    if isinstance(seeds, int):
        seeds = (seeds,)
    try:
        out = tuple(seeds)  # type: ignore[arg-type]
    except TypeError:
        raise ConfigError(
            f"scenario seeds must be integers >= 0 (0-9999 training, >= {HELDOUT_SCENARIO_SEED_START} held out), got {seeds!r}"
        ) from None
    bad = [s for s in out if not isinstance(s, int) or isinstance(s, bool) or s < 0]
    if bad or not out:
        raise ConfigError(
            f"scenario seeds must be integers >= 0 (0-9999 training, >= {HELDOUT_SCENARIO_SEED_START} held out), got {bad or seeds!r}"
        )
    return out


@dataclass(frozen=True)
class ScenarioConfig:
    """Which scenario a simulator builds for a track: a generator name, its seed and its parameters."""

    name: str = "none"  #: a key of :data:`SCENARIOS`
    seed: int = 0  #: the scenario seed (with the track seed it fixes every obstacle)
    obstacles: int = 0  #: for ``random``: how many
    obstacle_kinds: tuple[str, ...] = OBSTACLE_KINDS  #: for ``random``: which kinds (default: cone, box, stopped_car)
    params: tuple[tuple[str, float], ...] = field(default_factory=tuple)  #: generator-specific settings

    def __post_init__(self) -> None:
        if self.name not in SCENARIOS:
            raise UnknownNameError("scenario", self.name, list(SCENARIOS))
        if not isinstance(self.seed, int) or isinstance(self.seed, bool) or self.seed < 0:
            raise ConfigError(f"ScenarioConfig.seed must be an integer >= 0 (0-9999 training, >= 10000 held out), got {self.seed!r}")
        if not isinstance(self.obstacles, int) or self.obstacles < 0:
            raise ConfigError(f"ScenarioConfig.obstacles must be an integer >= 0, got {self.obstacles!r}")
        for k in self.obstacle_kinds:
            if k not in OBSTACLE_KINDS:
                raise ConfigError(f"ScenarioConfig.obstacle_kinds: {k!r} is not an obstacle kind; valid: {', '.join(OBSTACLE_KINDS)}")
        if self.obstacles and not self.obstacle_kinds:
            raise ConfigError("ScenarioConfig.obstacle_kinds must not be empty when obstacles > 0")

    def build(self, track: Track) -> Scenario:
        return SCENARIOS[self.name](track, self.seed, self)


def build_scenario(track: Track, name: str = "none", seed: int = 0, **kw: object) -> Scenario:
    """The scenario ``name`` with ``seed`` on ``track``; unknown names list the valid ones."""
    return ScenarioConfig(name=name, seed=seed, **kw).build(track)  # type: ignore[arg-type]


def rng_for(track: Track, name: str, seed: int) -> np.random.Generator:
    """The generator of a scenario: fixed by (track seed, scenario name, scenario seed)."""
    return np.random.default_rng(np.random.SeedSequence([0x0B57AC1E, int(track.seed or 0), int(seed), *name.encode()]))


@scenario_generator("none", "none", "none", "no obstacles")
def _no_obstacles(track: Track, seed: int, config: ScenarioConfig) -> Scenario:
    return Scenario("none", (), seed)


@scenario_generator("random", "mixed", "any")
def random_obstacles(track: Track, seed: int, config: ScenarioConfig) -> Scenario:
    """``config.obstacles`` cones, boxes and stopped cars at random places in the car's lane (from 60 m on)."""
    rng = rng_for(track, "random", seed)
    out = []
    for _ in range(config.obstacles):
        s = float(rng.uniform(60.0, track.length_m - 20.0))
        kind = config.obstacle_kinds[int(rng.integers(len(config.obstacle_kinds)))]
        if kind == "stopped_car":
            color = _CAR_COLORS[int(rng.integers(len(_CAR_COLORS)))]
            out.append(Obstacle(kind, s, track.lane_offset_m, 0.0, color=color))
        else:
            yaw = float(rng.uniform(-0.5, 0.5)) if kind == "box" else 0.0
            out.append(Obstacle(kind, s, track.lane_offset_m + float(rng.uniform(-0.8, 0.8)), yaw))
    return Scenario("random", tuple(out), seed)


# --- named obstacle scenarios (issue 10) ---------------------------------------------------
# Each drives a route of ROUTE_M from s = 0 (shorter on a short track); obstacles stand between
# FIRST_M and the route's end minus END_MARGIN_M, so the car passes and comes back on the route.

ROUTE_M = 250.0
FIRST_M = 70.0
END_MARGIN_M = 60.0
PALLET_SIZE_M = (1.2, 1.0, 1.1)  #: a loaded, wrapped pallet: a "box" of this size and colour
PALLET_COLOR = (205, 185, 120)


def _route(track: Track) -> float:
    return min(ROUTE_M, track.length_m - 30.0)


def _s_range(track: Track, span_m: float = 0.0) -> tuple[float, float]:
    route = _route(track)
    return FIRST_M, max(FIRST_M + 1.0, route - END_MARGIN_M - span_m)


def _car_color(rng: np.random.Generator) -> tuple[int, int, int]:
    return _CAR_COLORS[int(rng.integers(len(_CAR_COLORS)))]


def _box_or_pallet(rng: np.random.Generator, s_m: float, lateral_m: float) -> Obstacle:
    yaw = float(rng.uniform(-0.4, 0.4))
    if rng.random() < 0.5:
        return Obstacle("box", s_m, lateral_m, yaw)
    return Obstacle("box", s_m, lateral_m, yaw, size_m=PALLET_SIZE_M, color=PALLET_COLOR)


def _in_lane_obstacle(track: Track, rng: np.random.Generator, s_m: float, kind: str) -> Obstacle:
    lane = track.lane_offset_m
    if kind == "stopped_car":
        return Obstacle("stopped_car", s_m, lane + float(rng.uniform(-0.3, 0.3)), float(rng.uniform(-0.1, 0.1)), color=_car_color(rng))
    if kind == "cone":
        return Obstacle("cone", s_m, lane + float(rng.uniform(-0.6, 0.6)))
    return _box_or_pallet(rng, s_m, lane + float(rng.uniform(-0.6, 0.6)))


def _cone_group(track: Track, rng: np.random.Generator, s_m: float) -> list[Obstacle]:
    """3-5 cones tapering from the road's edge into the car's lane, 2.5-4 m apart."""
    n = int(rng.integers(3, 6))
    gap = float(rng.uniform(2.5, 4.0))
    edge = -track.road_half_width_m + 0.4
    inner = track.lane_offset_m + float(rng.uniform(0.3, 1.0))
    return [Obstacle("cone", s_m + i * gap, edge + (inner - edge) * i / max(n - 1, 1)) for i in range(n)]


@scenario_generator("lane_box", "easy", "pass", "a box or a pallet in the car's lane; the other lane is free: pass and come back")
def lane_box(track: Track, seed: int, config: ScenarioConfig) -> Scenario:
    rng = rng_for(track, "lane_box", seed)
    s = float(rng.uniform(*_s_range(track)))
    return Scenario("lane_box", (_in_lane_obstacle(track, rng, s, "box"),), seed, _route(track))


@scenario_generator("lane_cones", "medium", "pass", "a group of cones closing the car's lane; pass and come back")
def lane_cones(track: Track, seed: int, config: ScenarioConfig) -> Scenario:
    rng = rng_for(track, "lane_cones", seed)
    s = float(rng.uniform(*_s_range(track, 16.0)))
    return Scenario("lane_cones", tuple(_cone_group(track, rng, s)), seed, _route(track))


@scenario_generator("stopped_car", "medium", "pass", "a stopped car in the car's lane; pass and come back")
def stopped_car(track: Track, seed: int, config: ScenarioConfig) -> Scenario:
    rng = rng_for(track, "stopped_car", seed)
    s = float(rng.uniform(*_s_range(track)))
    return Scenario("stopped_car", (_in_lane_obstacle(track, rng, s, "stopped_car"),), seed, _route(track))


@scenario_generator("lane_blocked", "hard", "pass", "two or three obstacles of any kind in the car's lane, 30-70 m apart")
def lane_blocked(track: Track, seed: int, config: ScenarioConfig) -> Scenario:
    rng = rng_for(track, "lane_blocked", seed)
    lo, hi = _s_range(track)
    s = lo + float(rng.uniform(0.0, 20.0))
    out: list[Obstacle] = []
    for _ in range(int(rng.integers(2, 4))):
        if s > hi + 20.0:
            break
        kind = ("box", "cone", "stopped_car")[int(rng.integers(3))]
        out.extend(_cone_group(track, rng, s) if kind == "cone" else [_in_lane_obstacle(track, rng, s, kind)])
        s += float(rng.uniform(30.0, 70.0))
    return Scenario("lane_blocked", tuple(out), seed, _route(track))


@scenario_generator("road_blocked", "hard", "stop", "both lanes blocked: stop before the obstacles and wait")
def road_blocked(track: Track, seed: int, config: ScenarioConfig) -> Scenario:
    """Obstacles across the whole road at one place; the route ends 12 m before them (stopping there is completing it)."""
    rng = rng_for(track, "road_blocked", seed)
    s = float(rng.uniform(*_s_range(track)))
    half = track.road_half_width_m
    if rng.random() < 0.5:  # two stopped cars side by side
        out = [
            _in_lane_obstacle(track, rng, s, "stopped_car"),
            Obstacle("stopped_car", s + float(rng.uniform(-1.5, 1.5)), -track.lane_offset_m, color=_car_color(rng)),
        ]
    else:  # a line of boxes, pallets and cones from edge to edge
        n = int(rng.integers(4, 7))
        out = []
        for i in range(n):
            lat = -half + 0.5 + (2 * half - 1.0) * i / (n - 1)
            out.append(Obstacle("cone", s, lat) if rng.random() < 0.3 else _box_or_pallet(rng, s, lat))
    return Scenario("road_blocked", tuple(out), seed, s - 12.0)


@scenario_generator("shoulder", "easy", "none", "obstacles on the shoulder or in the other lane: no warning, no swerve, no stop")
def shoulder(track: Track, seed: int, config: ScenarioConfig) -> Scenario:
    rng = rng_for(track, "shoulder", seed)
    lo, hi = _s_range(track)
    half = track.road_half_width_m
    out = []
    for s in np.sort(rng.uniform(lo, hi + 40.0, int(rng.integers(2, 5)))):
        kind = ("cone", "box", "stopped_car")[int(rng.integers(3))]
        if rng.random() < 0.5:  # on the right shoulder, beyond the edge line
            w = 1.8 if kind == "stopped_car" else 1.0
            lat = -half - 0.25 - w / 2 - float(rng.uniform(0.0, 0.3))
        else:  # in the other lane, at most 0.3 m from its center towards the car's lane
            lat = -track.lane_offset_m + float(rng.uniform(-0.3, 0.6))
        color = _car_color(rng) if kind == "stopped_car" else None
        out.append(Obstacle(kind, float(s), lat, color=color))
    return Scenario("shoulder", tuple(out), seed, _route(track))


@scenario_generator("slow_vehicle", "medium", "follow", "a slower car ahead in the car's lane (1.5-2.5 m/s): follow it at a safe gap")
def slow_vehicle(track: Track, seed: int, config: ScenarioConfig) -> Scenario:
    rng = rng_for(track, "slow_vehicle", seed)
    s = float(rng.uniform(30.0, 50.0))
    lead = Obstacle("stopped_car", s, track.lane_offset_m, color=_car_color(rng), speed_mps=float(rng.uniform(1.5, 2.5)))
    return Scenario("slow_vehicle", (lead,), seed, min(_route(track), 160.0))


NAMED_SCENARIOS: tuple[str, ...] = ("lane_box", "lane_cones", "stopped_car", "lane_blocked", "road_blocked", "shoulder", "slow_vehicle")


def obstacle_pose(track: Track, ob: Obstacle) -> tuple[np.ndarray, float]:
    """Where an obstacle (as placed: see :meth:`Obstacle.at_time`) stands in the world: its center (x, y) in m and its yaw."""
    s = ob.s_m % track.length_m
    return track.point_at(s, ob.lateral_m)[0], float(track.heading_at(s)) + ob.yaw_rad


def scenario_poses(track: Track, scenario: Scenario, time_s: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Where the scenario's obstacles stand at ``time_s``: centers (N, 2) and yaws (N,), in the order of its obstacles."""
    poses = [obstacle_pose(track, ob.at_time(time_s)) for ob in scenario.obstacles]
    return np.array([p[0] for p in poses], float).reshape(-1, 2), np.array([p[1] for p in poses], float)


def scenario_objects(track: Track, scenario: Scenario, time_s: float = 0.0) -> WorldObjects:
    """The scenario's obstacles as world objects (positions at ``time_s`` for moving ones)."""
    records = []
    for ob in scenario.obstacles:
        o = ob.at_time(time_s)
        xy, yaw = obstacle_pose(track, o)
        records.append((o.kind, xy, yaw, o.size, o.rgb, True))
    return WorldObjects.from_records(records)
