"""Routes through a town: the A* planner on the lane graph, a route's reference line, CARLA-style commands.

A route's ``track`` is one open ``Track`` along the lanes it drives, shifted half a lane to the
left, with a two-way layout: its ``lane_offset_m`` (half a lane to the right) puts the lane center
back where the route drives, so every Track query (lateral offset, heading error, waypoints,
lane_pose) works along a route as on a loop. It runs ``EXTEND_M`` past the goal, along the lanes,
so waypoints ahead exist at the goal.

Route seeds, like track and town seeds: < 10000 train, >= 10000 held out (``is_heldout_seed``).
"""

from __future__ import annotations

import bisect
import dataclasses
import math
from dataclasses import dataclass
from typing import Literal, NamedTuple

import networkx as nx
import numpy as np

from drivelab.errors import DrivelabError, UnknownNameError
from drivelab.sim import town_geometry as geo
from drivelab.sim.scenario import Scenario, build_scenario
from drivelab.sim.town import Town
from drivelab.sim.track import Track, is_heldout_seed

#: a position on a lane: (lane id, arc length along the lane's center)
LanePoint = tuple[str, float]
Task = Literal["straight", "one_turn", "navigation"]
TASKS: tuple[str, ...] = ("straight", "one_turn", "navigation")
#: route length (along the lane centers) each task samples, CoRL2017-like: navigation crosses town
TASK_LENGTH_M: dict[str, tuple[float, float]] = {"straight": (150.0, 1200.0), "one_turn": (150.0, 1200.0), "navigation": (400.0, 2500.0)}
#: how far a route's track continues past its goal
EXTEND_M = 40.0
ROUTE_SEED_KEY = 0x9A7E


class RouteError(DrivelabError, ValueError):
    """No route: the goal cannot be reached, a lane point is not on its lane, or no sampled route fits a task."""


class RouteCommand(NamedTuple):
    junction_id: str
    command: Literal["left", "right", "straight"]
    s_start_m: float  #: the connector's span along the route's track
    s_end_m: float


class LaneSpan(NamedTuple):
    lane_id: str
    s_start_m: float  #: along the route's track
    s_end_m: float
    lane_s_start_m: float  #: where on the lane the span begins (0 but for the start lane's)


@dataclass(frozen=True)
class Route:
    town_seed: int | None
    start: LanePoint
    goal: LanePoint
    lane_ids: tuple[str, ...]  #: the planned lanes, start lane to goal lane (a loop's lane may appear twice)
    track: Track  #: open reference line, two-way layout: its driving lane is the route's lane centers
    start_s_m: float  #: the start along ``track`` (0)
    goal_s_m: float  #: the goal along ``track``; the track runs EXTEND_M further
    length_m: float  #: driven length from start to goal along the lane centers (what the planner minimises)
    commands: tuple[RouteCommand, ...]  #: one per junction crossed before the goal, in order
    lane_spans: tuple[LaneSpan, ...]  #: every lane of the track, the extension past the goal included
    #: (2, K) route-track arc length and driven length along the lane centers at the same points (they differ
    #: on bends: the track runs half a lane left of the lanes)
    s_table_m: np.ndarray = dataclasses.field(compare=False, repr=False)
    route_seed: int | None = None  #: sample_route's seed (None for a planned route)
    task: str | None = None

    @property
    def is_heldout(self) -> bool:
        return self.route_seed is not None and is_heldout_seed(self.route_seed)

    @property
    def turns(self) -> int:
        return sum(c.command in ("left", "right") for c in self.commands)

    def command_at(self, s_m: float, announce_m: float = 30.0) -> str:
        """``"follow"``, or the next junction's ``"left"``/``"right"``/``"straight"`` from ``announce_m``
        before its connector until the connector's end (CARLA's high-level commands)."""
        for c in self.commands:
            if s_m <= c.s_end_m:
                return c.command if s_m >= c.s_start_m - announce_m else "follow"
        return "follow"

    def driven_m(self, s_m: np.ndarray | float) -> np.ndarray | float:
        """Length driven along the lane centers from the route's start to arc length s of its track."""
        return np.interp(s_m, self.s_table_m[0], self.s_table_m[1])

    def lane_at(self, s_m: float) -> LanePoint:
        """The lane under arc length s of the route's track (clamped to the track) and the position along it."""
        s_m = min(max(s_m, 0.0), self.track.length_m)
        starts = [sp.s_start_m for sp in self.lane_spans]
        span = self.lane_spans[max(bisect.bisect_right(starts, s_m) - 1, 0)]
        return span.lane_id, float(span.lane_s_start_m + self.driven_m(s_m) - self.driven_m(span.s_start_m))


def plan_route(town: Town, start: LanePoint, goal: LanePoint) -> Route:
    """The shortest route (along lane centers) from ``start`` to ``goal``; A* on the lane graph.

    Same lane with the goal ahead: that lane alone. Raises ``RouteError`` when the goal cannot be
    reached (a lane of a closed loop never reaches the other direction's).
    """
    (lane0, s0), (lane1, s1) = _checked(town, start, "start"), _checked(town, goal, "goal")
    if lane0 == lane1 and s1 >= s0:
        return _route(town, [lane0], s0, s1)
    g = town.lane_graph
    ends = {lane_id: lane.path.point_at(lane.length_m)[0] for lane_id, lane in town.lanes.items()}  # a loop's end is its start

    def to_goal(u: str, target: str) -> float:  # straight-line distance between lane ends: never more than what is left to drive
        return float(math.hypot(*(ends[u] - ends[target])))

    def shortest(source: str) -> tuple[float, list[str]]:
        path = [source] if source == lane1 else nx.astar_path(g, source, lane1, heuristic=to_goal, weight="length_m")
        return g.nodes[source]["length_m"] + nx.path_weight(g, path, "length_m"), path

    try:
        if lane0 != lane1:
            lanes = nx.astar_path(g, lane0, lane1, heuristic=to_goal, weight="length_m")
        else:  # the goal is behind on the start lane: leave it and come back round
            found = []
            for w in sorted(g.successors(lane0)):
                try:
                    found.append(shortest(w))
                except nx.NetworkXNoPath:
                    continue
            if not found:
                raise nx.NetworkXNoPath
            lanes = [lane0] + min(found)[1]
    except nx.NetworkXNoPath:
        raise RouteError(
            f"town {town.seed}: no route from {start} to {goal}: lane {lane1!r} cannot be reached from lane {lane0!r}"
        ) from None
    return _route(town, lanes, s0, s1)


def replan(town: Town, route: Route, x: float, y: float, yaw_rad: float) -> Route:
    """A new route from where the car is (after a wrong turn, say) to the same goal."""
    lane_id, s, _ = town.locate(x, y, yaw_rad)
    return dataclasses.replace(plan_route(town, (lane_id, s), route.goal), route_seed=route.route_seed, task=route.task)


def sample_route(
    town: Town,
    route_seed: int,
    task: Task,
    min_length_m: float | None = None,
    max_length_m: float | None = None,
    max_tries: int = 200,
) -> Route:
    """A seeded route for a CoRL2017-style task, between points on road lanes.

    ``"straight"``: every junction on the way is crossed straight on (or there is none);
    ``"one_turn"``: exactly one left or right; ``"navigation"``: at least two turns. The length
    (along the lane centers) is within ``TASK_LENGTH_M[task]`` unless given. A random drive that
    obeys the task picks the goal; the route is the shortest to it, kept if it still obeys. The
    same town, seed and task give the same route. Raises ``RouteError`` after ``max_tries`` misses.
    """
    if task not in TASKS:
        raise UnknownNameError("route task", task, TASKS)
    if isinstance(route_seed, bool) or not isinstance(route_seed, (int, np.integer)) or route_seed < 0:
        raise ValueError(f"route seed must be an integer >= 0, got {route_seed!r}")
    lo, hi = TASK_LENGTH_M[task]
    lo, hi = lo if min_length_m is None else float(min_length_m), hi if max_length_m is None else float(max_length_m)
    if not 0 <= lo <= hi:
        raise ValueError(f"route length range must be 0 <= min_length_m <= max_length_m, got ({lo}, {hi})")
    rng = np.random.default_rng(np.random.SeedSequence([ROUTE_SEED_KEY, town.seed or 0, TASKS.index(task), int(route_seed)]))
    road_lanes = [lane_id for lane_id, lane in town.lanes.items() if lane.kind == "road"]
    for _ in range(max_tries):
        lane_id = road_lanes[int(rng.integers(len(road_lanes)))]
        start = (lane_id, float(rng.uniform(0.05, 0.95) * town.lanes[lane_id].length_m))
        goal = _drive(town, start, float(rng.uniform(lo, hi)), task, rng)
        if goal is None:
            continue
        try:
            route = plan_route(town, start, goal)
        except RouteError:
            continue
        if lo <= route.length_m <= hi and _obeys(route, task):
            return dataclasses.replace(route, route_seed=int(route_seed), task=task)
    raise RouteError(f"town {town.seed}: no {task!r} route of {lo:.0f}-{hi:.0f} m found in {max_tries} tries (route seed {route_seed})")


def _obeys(route: Route, task: str) -> bool:
    if task == "straight":
        return route.turns == 0
    return route.turns == 1 if task == "one_turn" else route.turns >= 2


def _drive(town: Town, start: LanePoint, distance_m: float, task: str, rng: np.random.Generator) -> LanePoint | None:
    """Where a random drive from ``start`` that obeys ``task`` is after ``distance_m`` (on a road lane), or None."""
    g = town.lane_graph
    lane_id, s = start
    driven, turns = 0.0, 0
    while True:
        lane = town.lanes[lane_id]
        if driven + lane.length_m - s >= distance_m:
            if lane.kind == "road":
                return lane_id, s + distance_m - driven
            return lane.to_lane, min(2.0, town.lanes[lane.to_lane].length_m)  # not inside a junction: just past it
        driven += lane.length_m - s
        options = sorted(g.successors(lane_id))
        if lane.kind == "road" and not lane.path.closed:
            straight = [c for c in options if town.lanes[c].command == "straight"]
            turn = [c for c in options if town.lanes[c].command != "straight"]
            if task == "straight" or (task == "one_turn" and turns == 1):
                options = straight
            elif task == "one_turn":
                options = turn if not straight or (turn and rng.random() < 0.5) else straight
            if not options:
                return None
            lane_id = options[int(rng.integers(len(options)))]
            turns += town.lanes[lane_id].command != "straight"
        else:
            lane_id = options[0]
        s = 0.0


def _checked(town: Town, point: LanePoint, what: str) -> LanePoint:
    lane_id, s = point
    if lane_id not in town.lanes:
        raise RouteError(f"route {what}: town {town.seed} has no lane {lane_id!r}")
    length = town.lanes[lane_id].length_m
    if not (isinstance(s, (int, float, np.floating)) and -1e-6 <= s <= length + 1e-6):
        raise RouteError(f"route {what}: s = {s!r} m is not on lane {lane_id!r} (0 to {length:.2f} m)")
    return lane_id, min(max(float(s), 0.0), length)


def _continuation(town: Town, lane_id: str) -> str | None:
    """The lane a route's track runs on into after ``lane_id`` past its goal: straight on where it can."""
    options = sorted(town.lane_graph.successors(lane_id))
    straight = [c for c in options if town.lanes[c].command == "straight"]
    return (straight or options or [None])[0]


def _route(town: Town, lane_ids: list[str], s0: float, s1: float) -> Route:
    pieces = [(lane_id, 0.0, town.lanes[lane_id].length_m) for lane_id in lane_ids]
    pieces[0] = (lane_ids[0], s0, pieces[0][2])
    pieces[-1] = (lane_ids[-1], pieces[-1][1], s1)
    planned = len(pieces)
    lane_id, s, left = lane_ids[-1], s1, EXTEND_M
    while left > 1e-9 and lane_id is not None:
        take = min(town.lanes[lane_id].length_m - s, left)
        if take > 1e-9:
            pieces.append((lane_id, s, s + take))
            left -= take
        lane_id, s = _continuation(town, lane_id), 0.0
    kept = [(k, p) for k, p in enumerate(pieces) if p[2] - p[1] > 1e-9]  # a start at its lane's end drives none of it
    if not kept:
        raise RouteError(f"town {town.seed}: a route from and to {lane_ids[0]!r} at {s0:.2f} m has no length, and no lane follows")
    curve, joins = geo.concat_with_joins([_piece(town.lanes[p[0]].path, p[1], p[2]) for _, p in kept])
    half_lane = town.config.lane_width_m / 2
    line = geo.offset(curve, half_lane)  # the route's "road centerline": half a lane left of where it drives
    s_line = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(line.xy, axis=0).T))])
    s_driven = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(curve.xy, axis=0).T))])
    track = geo.to_track(line, town.config.road_track_config(), False, town.config.sample_spacing_m, seed=town.seed)
    bounds = [0.0] + [float(s_line[j]) for j in joins]
    spans = tuple(LaneSpan(p[0], bounds[i], bounds[i + 1], p[1]) for i, (_, p) in enumerate(kept))
    goal_s = max((sp.s_end_m for sp, (k, _) in zip(spans, kept, strict=True) if k < planned), default=0.0)
    commands = tuple(
        RouteCommand(lane.junction_id, lane.command, sp.s_start_m, sp.s_end_m)
        for sp, (k, _) in zip(spans, kept, strict=True)
        if k < planned and (lane := town.lanes[sp.lane_id]).kind == "connector"
    )
    route = Route(
        town_seed=town.seed,
        start=(lane_ids[0], s0),
        goal=(lane_ids[-1], s1),
        lane_ids=tuple(lane_ids),
        track=track,
        start_s_m=0.0,
        goal_s_m=goal_s,
        length_m=float(sum(p[2] - p[1] for p in pieces[:planned])),
        commands=commands,
        lane_spans=spans,
        s_table_m=np.stack([s_line, s_driven]),
    )
    return route


def _piece(path: Track, s_from: float, s_to: float) -> geo.Curve:
    """A lane's center from s_from to s_to: its samples in between and the two ends interpolated."""
    inside = path.s_m[(path.s_m > s_from + 1e-9) & (path.s_m < s_to - 1e-9)]
    s = np.concatenate([[s_from], inside, [s_to]])
    return geo.Curve(path.point_at(s), np.unwrap(path.heading_at(s)), path.interp(path.curvature_inv_m, s))


#: a named scenario on a route keeps its obstacles this far from the junctions on either side, and from the route's ends
SCENARIO_CLEARANCE_M = 30.0


def scenario_on_route(route: Route, town: Town, name: str, seed: int) -> Scenario:
    """The named scenario ``name`` with ``seed`` along ``route``: built on the route's track as on a loop's, then moved as
    one so that its obstacles stand on one road lane of the route, ``SCENARIO_CLEARANCE_M`` clear of the junctions
    around it and of the route's start and goal (the lane, and where on it, drawn from the seed)."""
    scenario = build_scenario(route.track, name, seed)
    if not scenario.obstacles:
        return scenario
    first = min(o.s_m for o in scenario.obstacles)
    extent = max(o.s_m for o in scenario.obstacles) - first
    c = SCENARIO_CLEARANCE_M
    room = [
        (max(span.s_start_m + c, route.start_s_m + c), min(span.s_end_m - c, route.goal_s_m - c) - extent)
        for span in route.lane_spans
        if town.lanes[span.lane_id].kind == "road"
    ]
    room = [(lo, hi) for lo, hi in room if hi > lo]
    if not room:
        raise RouteError(f"route {route.route_seed} in town {route.town_seed}: no road lane has room for scenario {name!r}")
    rng = np.random.default_rng(np.random.SeedSequence([ROUTE_SEED_KEY, 0x5CE, town.seed or 0, route.route_seed or 0, int(seed)]))
    lo, hi = room[int(rng.integers(len(room)))]
    shift = float(rng.uniform(lo, hi)) - first
    moved = tuple(dataclasses.replace(o, s_m=o.s_m + shift) for o in scenario.obstacles)
    return dataclasses.replace(scenario, obstacles=moved, route_m=None)
