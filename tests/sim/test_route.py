import functools
import math
from itertools import pairwise

import networkx as nx
import numpy as np
import pytest

from drivelab.errors import UnknownNameError
from drivelab.sim.route import EXTEND_M, TASK_LENGTH_M, RouteError, plan_route, replan, sample_route
from drivelab.sim.town import Town
from drivelab.sim.track import Track, wrap_angle

LADDER_XY = np.array([[0.0, 0.0], [150.0, 0.0], [400.0, 0.0], [0.0, 150.0], [150.0, 150.0], [400.0, 150.0]])
LADDER_EDGES = [(0, 1), (1, 2), (3, 4), (4, 5), (0, 3), (1, 4), (2, 5)]


@functools.cache
def town(seed: int) -> Town:
    return Town.generate(seed)


def _expected_length(t: Town, start, goal) -> float:
    """Shortest driven length by networkx's Dijkstra: the rest of the start lane, the lanes between, the goal lane's start."""
    (a, sa), (b, sb) = start, goal
    between = nx.dijkstra_path_length(t.lane_graph, a, b, weight="length_m")  # counts the goal lane whole
    return t.lanes[a].length_m - sa + between - t.lanes[b].length_m + sb


@pytest.mark.parametrize("seed", [0, 11, 10004])
def test_the_planner_finds_the_shortest_route(seed: int):
    t = town(seed)
    rng = np.random.default_rng(seed)
    road_lanes = sorted(k for k, lane in t.lanes.items() if lane.kind == "road")
    for _ in range(12):
        a, b = rng.choice(road_lanes, 2, replace=False)
        start, goal = (a, rng.uniform(0, t.lanes[a].length_m)), (b, rng.uniform(0, t.lanes[b].length_m))
        route = plan_route(t, start, goal)
        assert route.length_m == pytest.approx(_expected_length(t, start, goal), abs=1e-6)
        assert route.lane_ids[0] == a and route.lane_ids[-1] == b
        assert all(t.lane_graph.has_edge(u, v) for u, v in pairwise(route.lane_ids))
        assert route.driven_m(route.goal_s_m) == pytest.approx(route.length_m, abs=0.05)


def test_the_shortest_route_of_a_hand_made_town():
    t = Town.from_graph(LADDER_XY, LADDER_EDGES)  # roads r0 = 1-0-3-4 (west loop), r1 = 1-2-5-4 (east loop), r2 = 1-4 (the rung)
    # from the rung going north to the west loop's start: no U-turn at j4, so round the east loop and straight on at j1
    route = plan_route(t, ("r2+", 10.0), ("r0+", 20.0))
    assert route.lane_ids == ("r2+", "j4:r2+→r1-", "r1-", "j1:r1-→r0+", "r0+")
    assert [(c.junction_id, c.command) for c in route.commands] == [("j4", "right"), ("j1", "straight")]
    # the goal behind the start on the same lane: once round, the shorter way (the west loop, then the rung)
    back = plan_route(t, ("r0+", 100.0), ("r0+", 50.0))
    assert back.lane_ids == ("r0+", "j4:r0+→r2-", "r2-", "j1:r2-→r0+", "r0+")
    assert back.length_m == pytest.approx(_loop_length(t, back.lane_ids[1:-1]) + t.lanes["r0+"].length_m - 50.0)
    # ahead on the same lane: that lane alone
    ahead = plan_route(t, ("r1+", 10.0), ("r1+", 60.0))
    assert ahead.lane_ids == ("r1+",) and ahead.commands == () and ahead.length_m == pytest.approx(50.0)


def _loop_length(t: Town, lanes) -> float:
    return sum(t.lanes[k].length_m for k in lanes)


@pytest.mark.parametrize("seed", [2, 10001])
def test_a_route_track_is_continuous_and_drives_the_lane_centers(seed: int):
    t = town(seed)
    route = sample_route(t, 3, "navigation")
    tr = route.track
    assert not tr.closed and tr.config.layout == "two_way" and tr.config.lanes_per_direction == 1
    assert np.hypot(*np.diff(tr.xy, axis=0).T).max() < 2 * tr.spacing_m
    assert np.abs(wrap_angle(np.diff(tr.heading_rad))).max() < tr.spacing_m / 5.0  # no kink: radius >= 5 m
    assert route.start_s_m == 0.0 and tr.length_m - route.goal_s_m == pytest.approx(EXTEND_M, abs=3.0)
    for s in np.linspace(0, tr.length_m, 60):
        x, y, yaw = tr.lane_pose(s)  # the track's driving lane ...
        lane_id, lane_s = route.lane_at(s)
        _, s_on_lane, off, heading, _ = t.lanes[lane_id].path.project_point(x, y)
        assert abs(off) < 0.01 and abs(wrap_angle(heading - yaw)) < 0.01  # ... is the lane center of the lane there
        assert s_on_lane == pytest.approx(lane_s, abs=0.05)
    x, y, _ = tr.lane_pose(route.start_s_m)
    assert np.allclose([x, y], t.lanes[route.start[0]].path.point_at(route.start[1])[0], atol=1e-3)
    x, y, _ = tr.lane_pose(route.goal_s_m)
    assert np.allclose([x, y], t.lanes[route.goal[0]].path.point_at(route.goal[1])[0], atol=1e-3)
    assert tr.waypoints(x, y, tr.heading_at(route.goal_s_m), route.goal_s_m, count=10, spacing_m=3.0)[:, 0].min() > 0  # ahead at the goal


def test_projection_round_trips_along_a_route():
    route = sample_route(town(5), 8, "one_turn")
    tr = route.track
    for s in np.linspace(0, tr.length_m, 25):
        for d in (-1.0, 0.0, 0.8):
            x, y, _ = tr.lane_pose(s, d)
            p = tr.project(np.array([[x, y]]))
            assert p.s_m[0] == pytest.approx(s, abs=0.05) and p.lateral_offset_m[0] == pytest.approx(d, abs=2e-3)


@pytest.mark.parametrize("task", ["straight", "one_turn", "navigation"])
def test_sampled_routes_do_what_their_task_says(task: str):
    t = town(7)
    lo, hi = TASK_LENGTH_M[task]
    routes = [sample_route(t, seed, task) for seed in range(6)]
    for route in routes:
        turns = sum(c.command != "straight" for c in route.commands)
        assert turns == 0 if task == "straight" else turns == 1 if task == "one_turn" else turns >= 2
        assert lo <= route.length_m <= hi and route.task == task and route.town_seed == 7
        # each command is the turn the route's track makes across the junction
        for c in route.commands:
            dpsi = wrap_angle(float(route.track.heading_at(c.s_end_m) - route.track.heading_at(c.s_start_m)))
            assert c.command == ("straight" if abs(dpsi) < math.radians(30) else "left" if dpsi > 0 else "right")
    assert len({r.lane_ids for r in routes}) > 1
    again = sample_route(t, 4, task)  # the same seed: the same route
    assert again.lane_ids == routes[4].lane_ids and again.start == routes[4].start and again.goal == routes[4].goal
    assert sample_route(t, 10004, task).is_heldout and not routes[0].is_heldout


def test_command_at_announces_the_next_junction():
    route = sample_route(town(7), 1, "navigation")
    first, second = route.commands[0], route.commands[1]
    assert route.command_at(first.s_start_m - 31.0) == "follow"
    assert route.command_at(first.s_start_m - 29.0) == first.command
    assert route.command_at((first.s_start_m + first.s_end_m) / 2) == first.command
    if second.s_start_m - first.s_end_m > 31.0:
        assert route.command_at(first.s_end_m + 0.5) == "follow"
    assert route.command_at(second.s_start_m - 1.0, announce_m=5.0) == second.command
    assert route.command_at(route.goal_s_m + 1.0) == "follow"
    assert all(a.s_end_m <= b.s_start_m for a, b in pairwise(route.commands))


def test_replan_after_a_wrong_turn_reaches_the_same_goal():
    t = town(3)
    route = sample_route(t, 2, "one_turn")
    turn = next(c for c in route.commands if c.command != "straight")
    taken = route.lane_at((turn.s_start_m + turn.s_end_m) / 2)[0]
    wrong = next(c for c in t.lane_graph.successors(t.lanes[taken].from_lane) if c != taken)  # another exit of that junction
    after = t.lanes[t.lanes[wrong].to_lane].path
    x, y, yaw = after.lane_pose(15.0, 0.3)
    new = replan(t, route, x, y, yaw)
    assert new.lane_ids[0] == t.lanes[wrong].to_lane and new.start[1] == pytest.approx(15.0, abs=0.05)
    assert new.goal == route.goal and new.task == route.task
    assert new.length_m == pytest.approx(_expected_length(t, new.start, new.goal), abs=1e-6)


def test_a_closed_track_town_routes_round_its_loop():
    track = Track.generate(0)
    t = Town.from_track(track)
    route = plan_route(t, ("r0+", 100.0), ("r0+", 50.0))  # behind: once round the loop
    assert route.lane_ids == ("r0+", "r0+") and route.commands == ()
    assert route.length_m == pytest.approx(t.lanes["r0+"].length_m - 50.0)
    assert np.hypot(*np.diff(route.track.xy, axis=0).T).max() < 2 * route.track.spacing_m  # the seam of the loop too
    x, y, yaw = route.track.lane_pose(0.0)
    assert track.project(np.array([[x, y]])).lateral_offset_m[0] == pytest.approx(0.0, abs=1e-3)  # the track's own lane
    straight = sample_route(t, 0, "straight")
    assert straight.commands == () and 150 <= straight.length_m <= 1200
    with pytest.raises(RouteError, match="r0-"):
        plan_route(t, ("r0+", 10.0), ("r0-", 10.0))  # no junction: the other direction is out of reach
    with pytest.raises(RouteError, match="one_turn"):
        sample_route(t, 0, "one_turn", max_tries=20)


def test_bad_lane_points_and_tasks_are_refused_by_name():
    t = Town.from_graph(LADDER_XY, LADDER_EDGES)
    with pytest.raises(RouteError, match="no lane 'r9\\+'"):
        plan_route(t, ("r9+", 0.0), ("r0+", 1.0))
    with pytest.raises(RouteError, match="goal.*not on lane 'r0\\+'"):
        plan_route(t, ("r2+", 0.0), ("r0+", 1e4))
    with pytest.raises(UnknownNameError, match="navigation"):
        sample_route(t, 0, "roundabout")
    with pytest.raises(ValueError, match="route seed"):
        sample_route(t, -3, "straight")
