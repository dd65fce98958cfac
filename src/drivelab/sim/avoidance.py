"""An expert that knows the obstacles (ground truth) and plans around them: pass, stop or follow.

The plan lives in track coordinates. For the static obstacles of a scenario it builds, once, a
lateral reference profile ``d_ref(s)`` (lane-relative, left +): zero along the lane, a plateau
beside each group of obstacles that block the car's lane — at the free position nearest the
lane center that keeps ``clearance_m`` between the car's body and every obstacle — reached and
left again over raised-cosine ramps. Where no position across the road is free, the road is
blocked: the profile stays at zero and a speed limit brings the car to a stop ``stop_gap_m``
before the first obstacle. A moving obstacle ahead in the lane (a slower vehicle) sets a
following speed with a time gap. The car then tracks ``d − d_ref`` with the lane expert's
control law (:class:`~drivelab.sim.expert.ExpertDriver`) and its speed controller, so on a
road without obstacles it drives exactly as the lane expert.

:func:`obstacles_ahead` is the ground truth that the recorder's labels, the ground-truth
warning estimator and the metrics share: for each obstacle, its distance ahead of the car's
front bumper along the road and whether it stands on the car's lane (the route).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from drivelab import _validate as v
from drivelab.sim.expert import ExpertConfig, ExpertDriver
from drivelab.sim.objects import object_kind
from drivelab.sim.scenario import Obstacle, Scenario, obstacle_pose
from drivelab.sim.simulator import GroundTruth, rects_gap_m
from drivelab.sim.track import Track
from drivelab.sim.vehicle import VehicleConfig
from drivelab.types import MPH_TO_MPS, Controls


@dataclass(frozen=True)
class AvoidanceConfig:
    clearance_m: float = 0.5  #: lateral gap kept between the car's body and an obstacle's footprint
    tracking_margin_m: float = 0.25  #: added to the clearance for the controller's tracking error
    edge_margin_m: float = 0.15  #: the wheels stay this far inside the road's edge
    ramp_s: float = 2.2  #: a lateral move takes this long at the set speed ...
    ramp_min_m: float = 8.0  #: ... but at least this far
    ramp_max_m: float = 30.0  #: ... and at most this far
    before_m: float = 1.5  #: the plateau starts this far before the car's front reaches the obstacle
    after_m: float = 0.5  #: and ends this far after the car's rear has passed it
    stop_gap_m: float = 3.0  #: a blocked road: stop with the front bumper this far before the obstacle
    decel_mps2: float = 2.0  #: comfortable deceleration for planned stops
    follow_gap_m: float = 5.0  #: following: bumper-to-bumper gap at standstill ...
    follow_time_gap_s: float = 1.5  #: ... plus this many seconds at the lead's speed
    lookahead_m: float = 80.0  #: obstacles farther ahead are ignored by the speed planner

    def __post_init__(self) -> None:
        o = "AvoidanceConfig"
        for f in ("clearance_m", "ramp_s", "ramp_min_m", "ramp_max_m", "stop_gap_m", "decel_mps2", "follow_gap_m", "lookahead_m"):
            v.positive(o, f, getattr(self, f))
        for f in ("tracking_margin_m", "edge_margin_m", "before_m", "after_m", "follow_time_gap_s"):
            v.non_negative(o, f, getattr(self, f))
        if self.ramp_max_m < self.ramp_min_m:
            raise ValueError(f"{o}.ramp_max_m must be >= ramp_min_m ({self.ramp_min_m}), got {self.ramp_max_m}")


#: the car of the queries below when none is given (built once: a VehicleConfig's checks cost more than a query)
_DEFAULT_CAR = VehicleConfig()


def _body_half(ob: Obstacle) -> tuple[float, float]:
    """Half length and half width of an obstacle's collision footprint in its own frame (as the simulator's test has it)."""
    h = object_kind(ob.kind).collision_half_m
    return (h, h) if h is not None else (ob.size[0] / 2, ob.size[1] / 2)


def footprint_half(ob: Obstacle) -> tuple[float, float]:
    """Half extents of an obstacle's collision footprint along the road and across it (yaw included)."""
    hl, hw = _body_half(ob)
    c, s = abs(math.cos(ob.yaw_rad)), abs(math.sin(ob.yaw_rad))
    return c * hl + s * hw, s * hl + c * hw


def body_gap_m(track: Track, ob: Obstacle, gt: GroundTruth, vehicle: VehicleConfig | None = None) -> float:
    """The shortest distance (m) between the car's body at ``gt`` and the collision footprint of ``ob`` (where it is at
    ``gt.time_s``), 0 where they touch: the clearance as a tape would measure it, the car's yaw included."""
    car = vehicle or _DEFAULT_CAR
    o = ob.at_time(gt.time_s)
    xy, yaw = obstacle_pose(track, o)
    return rects_gap_m((gt.x_m, gt.y_m), gt.yaw_rad, car.length_m / 2, car.width_m / 2, xy, yaw, *_body_half(o))


@dataclass(frozen=True)
class ObstacleAhead:
    """Ground truth of one obstacle relative to the car."""

    index: int  #: in ``scenario.obstacles``
    kind: str
    distance_m: float  #: from the car's front bumper to the obstacle's near edge, along the road (negative: beside or behind)
    lateral_m: float  #: the obstacle's center relative to the car's lane center, left +
    in_lane: bool  #: its footprint reaches into the car's lane corridor (the car's width plus the clearance)
    speed_mps: float
    in_path: bool = False  #: its footprint reaches into the corridor ahead of the car where it is now (what a forward warning watches)
    in_other_lane: bool = False  #: its footprint reaches into the other lane's corridor (the car's lane on a mirrored view)


def obstacles_ahead(
    track: Track, scenario: Scenario, gt: GroundTruth, vehicle: VehicleConfig | None = None, clearance_m: float = 0.5
) -> list[ObstacleAhead]:
    """Every obstacle of ``scenario`` at the time of ``gt``, relative to the car (nearest first).

    Worked out once per ground truth: the parts of a drive step (the warning, its estimator, the scenario metrics, an
    RL pilot's observation, an env's passing zone) ask for the same; the last answer is kept with its arguments (the
    same objects: a ground truth is frozen) and handed out again as a new list."""
    global _LAST_AHEAD
    car = vehicle or _DEFAULT_CAR
    last = _LAST_AHEAD
    if last is not None:
        (t, sc, g, c, cl), kept = last
        if t is track and sc is scenario and g is gt and cl == clearance_m and (c is car or c == car):
            return list(kept)
    out = _obstacles_ahead(track, scenario, gt, car, clearance_m)
    _LAST_AHEAD = ((track, scenario, gt, car, clearance_m), tuple(out))
    return out


#: obstacles_ahead's last arguments and answer
_LAST_AHEAD: tuple[tuple[Track, Scenario, GroundTruth, VehicleConfig, float], tuple[ObstacleAhead, ...]] | None = None


def _obstacles_ahead(track: Track, scenario: Scenario, gt: GroundTruth, car: VehicleConfig, clearance_m: float) -> list[ObstacleAhead]:
    L, lane, t = track.length_m, track.lane_offset_m, gt.time_s
    corridor, half_length = car.width_m / 2 + clearance_m, car.length_m / 2
    out = []
    for i, ob in enumerate(scenario.obstacles):
        hs, hw = footprint_half(ob)  # as at any time: a moving obstacle moves along the road only
        s_m = ob.s_m if ob.speed_mps == 0.0 else ob.s_m + ob.speed_mps * t  # where Obstacle.at_time(t) puts it
        ahead = (s_m - gt.s_m + L / 2) % L - L / 2  # center to center, wrapped to (-L/2, L/2]
        rel = ob.lateral_m - lane
        in_lane = abs(rel) - hw < corridor
        in_path = abs(rel - gt.lateral_offset_m) - hw < corridor
        in_other = abs(rel + 2 * lane) - hw < corridor  # the other lane's center lies 2 lane offsets across
        out.append(ObstacleAhead(i, ob.kind, ahead - hs - half_length, rel, in_lane, ob.speed_mps, in_path, in_other))
    out.sort(key=lambda o: o.distance_m)
    return out


def nearest_in_path(
    track: Track, scenario: Scenario, gt: GroundTruth, vehicle: VehicleConfig | None = None, max_distance_m: float = 60.0
) -> ObstacleAhead | None:
    """The nearest obstacle in the car's path ahead (within ``max_distance_m``, not yet passed), or None.

    The path is the corridor straight along the road from where the car is now, so an obstacle
    the car is passing in the other lane is no longer in it (a forward warning does not fire beside it).
    """
    car = vehicle or _DEFAULT_CAR
    for o in obstacles_ahead(track, scenario, gt, car):
        if o.in_path and -car.length_m < o.distance_m <= max_distance_m:
            return o
    return None


def nearest_in_lane(
    track: Track,
    scenario: Scenario,
    gt: GroundTruth,
    vehicle: VehicleConfig | None = None,
    max_distance_m: float = 60.0,
    other: bool = False,
) -> ObstacleAhead | None:
    """The nearest obstacle in the car's own lane (``other``: in the other lane) ahead or beside the car (within
    ``max_distance_m``, not yet passed), or None.

    Unlike :func:`nearest_in_path` the corridor is the lane's, not the car's: from the other lane, half-way through a pass,
    the car's own lane is what a return would meet (the next group of a blocked lane).
    """
    car = vehicle or _DEFAULT_CAR
    for o in obstacles_ahead(track, scenario, gt, car):
        if (o.in_other_lane if other else o.in_lane) and -car.length_m < o.distance_m <= max_distance_m:
            return o
    return None


#: standing obstacles at most this far apart along the road (edge to edge) are one hazard: a car cannot get back into its
#: lane between them (the cones of a taper stand 2.5-4 m apart; the obstacles of a blocked lane 30-70 m)
GROUP_GAP_M = 5.0


def obstacle_groups(scenario: Scenario, track_length_m: float, gap_m: float = GROUP_GAP_M) -> tuple[int, ...]:
    """For each obstacle of ``scenario``, its group: the lowest index among the standing obstacles chained to it by gaps
    along the road of at most ``gap_m`` (edge to edge, across the whole road). A moving obstacle is a group of its own.

    A group of cones, a line across the road: one hazard, warned once (the issue's "a group of cones" is one obstacle).
    """
    L = track_length_m
    group = list(range(len(scenario.obstacles)))
    order = sorted((ob.s_m % L, footprint_half(ob)[0], i) for i, ob in enumerate(scenario.obstacles) if ob.speed_mps == 0.0)
    if not order:
        return tuple(group)
    n = len(order)
    # begin after the widest gap between neighbours, so that a group across the track's start line is not split in two
    gap_after = [(order[(k + 1) % n][0] - order[k][0]) % L - order[k][1] - order[(k + 1) % n][1] for k in range(n)]
    first = max(range(n), key=gap_after.__getitem__) + 1
    base = order[first % n][0]
    runs: list[list[int]] = []
    far = -math.inf  # the farthest far edge of the group so far (a cone beside a long car is measured from the car's end)
    for j in range(n):
        s, h, i = order[(first + j) % n]
        u = (s - base) % L  # along the road from where the chain began
        if u - h - far > gap_m:
            runs.append([])
        runs[-1].append(i)
        far = max(far, u + h)
    for run in runs:
        for i in run:
            group[i] = min(run)
    return tuple(group)


@dataclass(frozen=True)
class Pass:
    """One planned manoeuvre: a plateau of lateral offset ``offset_m`` over [start_m, end_m] of travelled arc length."""

    start_m: float
    end_m: float
    offset_m: float  #: lane-relative, left +
    ramp_m: float
    obstacles: tuple[int, ...]


@dataclass(frozen=True)
class Stop:
    """A blocked road: stop with the car's center at ``at_m`` (travelled arc length from s = 0)."""

    at_m: float
    obstacles: tuple[int, ...]


@dataclass(frozen=True)
class AvoidancePlan:
    passes: tuple[Pass, ...] = ()
    stops: tuple[Stop, ...] = ()

    def offset(self, s_m: float) -> tuple[float, float]:
        """(d_ref, d d_ref / ds) at arc length ``s_m`` (unwrapped: distance along the route from s = 0)."""
        for p in self.passes:
            a, b, r = p.start_m, p.end_m, p.ramp_m
            if s_m < a - r or s_m > b + r:
                continue
            if s_m < a:
                x = (s_m - (a - r)) / r
                return p.offset_m * 0.5 * (1 - math.cos(math.pi * x)), p.offset_m * 0.5 * math.pi / r * math.sin(math.pi * x)
            if s_m <= b:
                return p.offset_m, 0.0
            x = (s_m - b) / r
            return p.offset_m * 0.5 * (1 + math.cos(math.pi * x)), -p.offset_m * 0.5 * math.pi / r * math.sin(math.pi * x)
        return 0.0, 0.0


def plan_avoidance(
    track: Track, scenario: Scenario, speed_mps: float, vehicle: VehicleConfig | None = None, config: AvoidanceConfig | None = None
) -> AvoidancePlan:
    """Passes and stops for the static obstacles of ``scenario`` (arc lengths along the route from s = 0)."""
    cfg, car = config or AvoidanceConfig(), vehicle or VehicleConfig()
    ramp = min(max(speed_mps * cfg.ramp_s, cfg.ramp_min_m), cfg.ramp_max_m)
    lane = track.lane_offset_m
    keep = cfg.clearance_m + cfg.tracking_margin_m + car.width_m / 2  # car center to an obstacle's edge
    corridor = car.width_m / 2 + cfg.clearance_m
    statics = []
    for i, ob in enumerate(scenario.obstacles):
        if ob.speed_mps != 0.0:
            continue
        hs, hw = footprint_half(ob)
        s = ob.s_m % track.length_m
        statics.append((i, s - hs, s + hs, ob.lateral_m - hw, ob.lateral_m + hw))
    blocking = sorted((o for o in statics if o[4] > lane - corridor and o[3] < lane + corridor), key=lambda o: o[1])
    # group blocking obstacles whose plateaus would be closer than two ramps
    groups: list[list[tuple]] = []
    for o in blocking:
        if groups and o[1] - max(g[2] for g in groups[-1]) < 2 * ramp + car.length_m + cfg.before_m + cfg.after_m:
            groups[-1].append(o)
        else:
            groups.append([o])
    passes, stops = [], []
    half_road = track.road_half_width_m - car.track_width_m / 2 - cfg.edge_margin_m  # car center limits (wheels on the road)
    for g in groups:
        start = min(o[1] for o in g) - car.length_m / 2 - cfg.before_m
        end = max(o[2] for o in g) + car.length_m / 2 + cfg.after_m
        near = [o for o in statics if o[2] > start - ramp and o[1] < end + ramp]
        target = _free_position(lane, -half_road, half_road, [(o[3] - keep, o[4] + keep) for o in near])
        if target is None:
            first = min(o[1] for o in near if o[4] > lane - corridor and o[3] < lane + corridor)
            stops.append(Stop(first - car.length_m / 2 - cfg.stop_gap_m, tuple(o[0] for o in near)))
            break  # the route ends at a blocked road
        passes.append(Pass(start, end, target - lane, ramp, tuple(o[0] for o in g)))
    return AvoidancePlan(tuple(passes), tuple(stops))


def _free_position(want: float, lo: float, hi: float, blocked: list[tuple[float, float]]) -> float | None:
    """The point of [lo, hi] outside every blocked interval that is nearest ``want`` (None: none)."""
    free = [(lo, hi)]
    for a, b in blocked:
        nxt = []
        for x, y in free:
            if b <= x or a >= y:
                nxt.append((x, y))
                continue
            if a > x:
                nxt.append((x, a))
            if b < y:
                nxt.append((b, y))
        free = nxt
    best = None
    for x, y in free:
        p = min(max(want, x), y)
        if best is None or abs(p - want) < abs(best - want):
            best = p
    return best


class AvoidingDriver(ExpertDriver):
    """The lane expert plus a plan around the obstacles of the current scenario (ground truth).

    ``act(gt, scenario)``: with no scenario or no obstacles it is :class:`ExpertDriver` exactly.
    """

    def __init__(
        self,
        track: Track,
        config: ExpertConfig | None = None,
        seed: int = 0,
        vehicle: VehicleConfig | None = None,
        dt_s: float = 1.0 / 30.0,
        avoidance: AvoidanceConfig | None = None,
    ) -> None:
        self.avoidance = avoidance or AvoidanceConfig()
        self.car = vehicle or VehicleConfig()
        self._scenario: Scenario | None = None
        self.plan = AvoidancePlan()
        self._limit = math.inf
        self._start_s: float | None = None
        super().__init__(track, config, seed, vehicle, dt_s)

    def reset(self) -> None:
        super().reset()
        self._scenario = None
        self.plan = AvoidancePlan()
        self._start_s: float | None = None

    def _replan(self, scenario: Scenario | None) -> None:
        if scenario is self._scenario:
            return
        self._scenario = scenario
        if scenario is None or not scenario.obstacles:
            self.plan = AvoidancePlan()
        else:
            self.plan = plan_avoidance(self.track, scenario, self.config.speed_mph * MPH_TO_MPS, self.car, self.avoidance)

    def _route_s(self, gt: GroundTruth) -> float:
        """Arc length along the route: where the drive started (wrapped near s = 0) plus the distance driven since."""
        if self._start_s is None:
            L = self.track.length_m
            self._start_s = (gt.s_m - gt.progress_m + L / 2) % L - L / 2  # a start just behind s = 0 is at -0.01, not at L - 0.01
        return self._start_s + gt.progress_m

    def speed_limit_mps(self, gt: GroundTruth) -> float:
        """The planned stop's and the followed vehicle's speed limit at this state (inf: none)."""
        cfg, car = self.avoidance, self.car
        limit = math.inf
        s = self._route_s(gt)
        for st in self.plan.stops:
            dist = st.at_m - s
            if dist < cfg.lookahead_m:
                limit = min(limit, math.sqrt(2 * cfg.decel_mps2 * max(dist, 0.0)))
        sc = self._scenario
        if sc is not None and sc.moving:
            for o in obstacles_ahead(self.track, sc, gt, car):
                if o.speed_mps != 0.0 and o.in_lane and -car.length_m < o.distance_m < cfg.lookahead_m:
                    gap = o.distance_m - cfg.follow_gap_m - cfg.follow_time_gap_s * o.speed_mps
                    v_follow = o.speed_mps + 0.5 * gap
                    v_brake = math.sqrt(max(o.speed_mps**2 + 2 * cfg.decel_mps2 * max(o.distance_m - cfg.follow_gap_m, 0.0), 0.0))
                    limit = min(limit, max(0.0, min(v_follow, v_brake)))
        return limit

    def target_speed_mps(self, gt: GroundTruth) -> float:
        return min(super().target_speed_mps(gt), self._limit)

    def act(self, gt: GroundTruth, scenario: Scenario | None = None) -> tuple[Controls, Controls]:  # type: ignore[override]
        self._replan(scenario)
        if not self.plan.passes and not self.plan.stops and not (scenario is not None and scenario.moving):
            self._limit = math.inf
            return super().act(gt)  # the lane expert, unchanged
        self._limit = self.speed_limit_mps(gt)
        d_ref, slope = self.plan.offset(self._route_s(gt))
        rel = gt
        if d_ref != 0.0 or slope != 0.0:
            rel = replace(gt, lateral_offset_m=gt.lateral_offset_m - d_ref, heading_error_rad=gt.heading_error_rad - math.atan(slope))
        executed, label = super().act(rel)
        if self._limit < math.inf and self._limit < gt.speed_mps - 0.05:
            # planned braking: the deceleration that tracks the limit (the lane expert's PI brakes too late for a stop)
            want = (gt.speed_mps - self._limit) / 0.5 + (self.avoidance.decel_mps2 if self._limit < 0.5 * gt.speed_mps else 0.0)
            brake = min(1.0, want / self.car.max_brake_mps2)
            executed = Controls(0.0, executed.steering, brake)
            label = Controls(0.0, label.steering, brake)
        if self._limit < 0.05 and gt.speed_mps < 0.3:  # stopped: hold the brake
            executed = Controls(0.0, executed.steering, 1.0)
            label = Controls(0.0, label.steering, 1.0)
        return executed, label
