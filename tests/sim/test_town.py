import functools
import math
import time
from collections import Counter

import networkx as nx
import numpy as np
import pytest

from drivelab.errors import ConfigError
from drivelab.sim.town import Town, TownConfig, TownLayoutError
from drivelab.sim.track import Track, wrap_angle

SEEDS = list(range(30)) + list(range(10000, 10010))


@functools.cache
def town(seed: int) -> Town:
    return Town.generate(seed)


#: a "ladder": junctions at nodes 1 and 4 (T), corners at 0, 2, 3, 5; roads r0 = 1-0-3-4, r1 = 1-2-5-4, r2 = 1-4
LADDER_XY = np.array([[0.0, 0.0], [150.0, 0.0], [400.0, 0.0], [0.0, 150.0], [150.0, 150.0], [400.0, 150.0]])
LADDER_EDGES = [(0, 1), (1, 2), (3, 4), (4, 5), (0, 3), (1, 4), (2, 5)]


def ladder() -> Town:
    return Town.from_graph(LADDER_XY, LADDER_EDGES)


def _far_apart(a: Town) -> float:
    """Smallest distance (up to 20 m) between two roads' centerlines away from the junctions they share (2 m samples)."""
    need_away = a.config.junction_clearance_m + 15.0
    roads = list(a.roads.values())
    pts = [r.centerline.xy[:: int(2 / r.centerline.spacing_m)] for r in roads]
    lo, hi = [p.min(axis=0) for p in pts], [p.max(axis=0) for p in pts]
    best = 20.0
    for i in range(len(roads)):
        for j in range(i + 1, len(roads)):
            if (lo[j] - hi[i] > best).any() or (lo[i] - hi[j] > best).any():  # boxes this far apart: so are the roads
                continue
            p, q = pts[i], pts[j]
            for jid in {roads[i].start_junction, roads[i].end_junction} & {roads[j].start_junction, roads[j].end_junction}:
                c = np.array(a.junctions[jid].xy)
                p, q = p[np.hypot(*(p - c).T) > need_away], q[np.hypot(*(q - c).T) > need_away]
            if len(p) and len(q):
                best = min(best, float(np.sqrt(((p[:, None] - q[None]) ** 2).sum(-1).min())))
    return best


@pytest.mark.parametrize("seed", SEEDS)
def test_every_seed_builds_a_valid_town(seed: int):
    t = town(seed)
    assert t.road_length_m >= 3000.0
    assert nx.is_strongly_connected(t.lane_graph)  # every lane reaches every lane
    degrees = Counter(n for e in t.edges for n in e)
    assert min(degrees.values()) >= 2  # no dead ends
    assert {j.kind for j in t.junctions.values()} <= {"T", "X"}
    for j in t.junctions.values():
        assert len(j.roads) == {"T": 3, "X": 4}[j.kind] == degrees[int(j.id[1:])]
        assert len(j.stop_lines) == len(j.roads)
    half, shoulder = t.config.road_half_width_m, t.config.shoulder_width_m
    assert _far_apart(t) >= 2 * (half + shoulder)  # no road crosses or touches another outside a junction
    for r in t.roads.values():
        assert not r.centerline.closed
        assert np.abs(r.centerline.curvature_inv_m).max() <= 1.0001 / t.config.min_radius_m
        for end, jid in ((0, r.start_junction), (-1, r.end_junction)):  # roads stop at the junction's clearance circle
            assert np.hypot(*(r.centerline.xy[end] - t.junctions[jid].xy)) == pytest.approx(t.config.junction_clearance_m, abs=1e-6)
    assert t.is_heldout == (seed >= 10000)


def test_the_seed_range_has_both_junction_kinds_and_all_commands():
    kinds = Counter(j.kind for s in SEEDS[::4] for j in town(s).junctions.values())
    commands = Counter(lane.command for s in SEEDS[::4] for lane in town(s).lanes.values())
    assert kinds["T"] > 0 and kinds["X"] > 0
    assert commands["left"] > 0 and commands["right"] > 0 and commands["straight"] > 0


def test_same_seed_same_town_other_seed_other_town():
    a, b = Town.generate(5), town(5)
    assert list(a.lanes) == list(b.lanes)
    assert all(np.array_equal(a.lanes[k].path.xy, b.lanes[k].path.xy) for k in a.lanes)
    assert not np.array_equal(town(6).nodes_xy[:4], a.nodes_xy[:4])


def test_a_large_town_builds_in_well_under_five_seconds():
    seed = max(SEEDS[:10], key=lambda s: town(s).road_length_m)
    start = time.perf_counter()
    t = Town.generate(seed)
    assert time.perf_counter() - start < 5.0
    assert t.road_length_m > 3000


@pytest.mark.parametrize("seed", [0, 7, 10003])
def test_connectors_continue_their_lanes_in_position_and_heading(seed: int):
    t = town(seed)
    edges = []
    for lane in t.lanes.values():
        if lane.kind != "connector":
            continue
        before, after, path = t.lanes[lane.from_lane].path, t.lanes[lane.to_lane].path, lane.path
        assert np.hypot(*(path.xy[0] - before.xy[-1])) < 0.01 and np.hypot(*(path.xy[-1] - after.xy[0])) < 0.01
        assert abs(wrap_angle(path.heading_rad[0] - before.heading_rad[-1])) < 0.01
        assert abs(wrap_angle(path.heading_rad[-1] - after.heading_rad[0])) < 0.01
        assert np.hypot(*np.diff(path.xy, axis=0).T).max() < 2 * path.spacing_m
        assert 1 / np.abs(path.curvature_inv_m).max() >= t.config.min_turn_radius_m
        turn = wrap_angle(after.heading_rad[0] - before.heading_rad[-1])
        assert lane.command == ("straight" if abs(turn) < math.radians(30) else "left" if turn > 0 else "right")
        assert t.lanes[lane.from_lane].road_id != t.lanes[lane.to_lane].road_id  # no U-turns
        edges += [path.point_at(path.s_m, side * t.config.lane_width_m / 2) for side in (-1, 1)]
    assert t.on_road(np.vstack(edges)).all()  # the junctions' paved areas cover the connectors with their lane width


def test_an_x_junction_offers_each_incoming_lane_left_right_and_straight():
    t = town(0)
    x = next(j for j in t.junctions.values() if j.kind == "X")
    by_lane: dict[str, list[str]] = {}
    for cid in x.connectors:
        by_lane.setdefault(t.lanes[cid].from_lane, []).append(t.lanes[cid].command)
    assert len(by_lane) == 4 and all(sorted(c) == ["left", "right", "straight"] for c in by_lane.values())
    assert {s.lane_id for s in x.stop_lines} == set(by_lane)
    for s in x.stop_lines:  # at the lane's end, across its direction
        lane = t.lanes[s.lane_id].path
        assert np.allclose(s.xy, lane.xy[-1]) and s.heading_rad == pytest.approx(lane.heading_rad[-1])


def test_road_lanes_keep_right_and_the_backward_lane_runs_back():
    t = town(2)
    r = t.roads["r0"]
    fwd, bwd = t.lanes[r.forward_lane_id].path, t.lanes[r.backward_lane_id].path
    p = r.centerline.project(fwd.xy[::40])
    assert np.allclose(p.road_offset_m, -t.config.lane_width_m / 2, atol=1e-3)  # right of the centerline
    q = r.centerline.project(bwd.xy[::40])
    assert np.allclose(q.road_offset_m, t.config.lane_width_m / 2, atol=1e-3)  # right of the way back
    assert np.all(np.diff(q.s_m) < 0)
    assert abs(wrap_angle(bwd.heading_rad[0] - r.centerline.heading_rad[-1] - math.pi)) < 1e-6


def test_lane_projection_round_trips():
    t = town(1)
    for lane_id in ["r0+", "r3-", next(k for k, lane in t.lanes.items() if lane.command == "left")]:
        path = t.lanes[lane_id].path
        for s in np.linspace(0, path.length_m, 9):
            for off in (-1.5, 0.0, 1.2):
                x, y, _ = path.lane_pose(s, off)
                _, s2, off2, _, _ = path.project_point(x, y)
                assert s2 == pytest.approx(s, abs=0.03) and off2 == pytest.approx(off, abs=1e-3)


def test_on_road_and_bounds():
    t = town(4)
    r = t.roads["r2"]
    c = r.centerline
    s = np.linspace(1, c.length_m - 1, 50)
    assert t.on_road(c.point_at(s, 0.0)).all() and t.on_road(c.point_at(s, 3.6)).all() and t.on_road(c.point_at(s, -3.6)).all()
    # off the edge, away from the junctions (where another road or a junction could be paved)
    mid = s[(s > 30) & (s < c.length_m - 30)]
    assert not t.on_road(c.point_at(mid, 3.9)).any() and not t.on_road(c.point_at(mid, -3.9)).any()
    assert t.on_road(np.array([j.xy for j in t.junctions.values()])).all()
    x0, y0, x1, y1 = t.bounds(10.0)
    assert not t.on_road(np.array([[x0, y0], [x1, y1], [x0 - 100, 0.0]])).any()
    edges = np.vstack([lane.path.point_at(lane.path.s_m, side * 1.85) for lane in t.lanes.values() for side in (-1, 1)])
    assert (edges >= [x0 + 10 - 1e-3, y0 + 10 - 1e-3]).all() and (edges <= [x1 - 10 + 1e-3, y1 - 10 + 1e-3]).all()  # to a chord's sagitta


def test_locate_finds_the_lane_in_both_directions_and_inside_a_connector():
    t = town(3)
    r = t.roads["r1"]
    for lane_id in (r.forward_lane_id, r.backward_lane_id):
        path = t.lanes[lane_id].path
        x, y, yaw = path.lane_pose(path.length_m / 2, 0.5)
        found, s, off = t.locate(x, y, yaw + 0.2)
        assert found == lane_id and s == pytest.approx(path.length_m / 2, abs=0.05) and off == pytest.approx(0.5, abs=1e-3)
    left = next(lane for lane in t.lanes.values() if lane.command == "left")
    x, y, yaw = left.path.lane_pose(left.length_m * 0.6)
    assert t.locate(x, y, yaw)[0] == left.id  # not the straight or right connector leaving the same lane
    x0, y0, _, _ = t.bounds(0.0)
    with pytest.raises(ValueError, match="on no lane"):
        t.locate(x0 - 20.0, y0, 0.0)


def test_a_hand_made_town_from_a_node_and_edge_list():
    t = ladder()
    assert [(r.id, r.nodes) for r in t.roads.values()] == [("r0", (1, 0, 3, 4)), ("r1", (1, 2, 5, 4)), ("r2", (1, 4))]
    assert sorted(t.junctions) == ["j1", "j4"] and {j.kind for j in t.junctions.values()} == {"T"}
    assert len(t.lanes) == 6 + 2 * 3 * 2  # two lanes a road; per T junction 3 incoming lanes x 2 exits
    corner = 1 / np.abs(t.roads["r0"].centerline.curvature_inv_m).max()
    assert corner == pytest.approx(25.0, rel=1e-3)  # the corners are filleted with corner_radius_m
    assert t.roads["r2"].length_m == pytest.approx(150 - 2 * t.config.junction_clearance_m)
    assert nx.is_strongly_connected(t.lane_graph)
    assert t.lane_graph.has_edge("r2+", "j4:r2+→r1-") and t.lane_graph.has_edge("j4:r2+→r1-", "r1-")
    assert t.lanes["j4:r2+→r1-"].command == "right" and t.lanes["j4:r2+→r0-"].command == "left"
    assert t.lanes["j1:r1-→r0+"].command == "straight"


@pytest.mark.parametrize(
    "xy, edges, problem",
    [
        (LADDER_XY, LADDER_EDGES[:-1], "node 2 has degree 1"),
        (np.vstack([LADDER_XY, [[900.0, 900.0]]]), LADDER_EDGES, "node 6 has degree 0"),
        (LADDER_XY[:4], [(0, 1), (1, 3), (3, 2), (2, 0)], "no node of degree >= 3"),
        (LADDER_XY, LADDER_EDGES + [(0, 1)], "listed twice"),
        (LADDER_XY, LADDER_EDGES + [(0, 9)], "edge"),
        (LADDER_XY[[0, 1, 3, 4]], [(0, 1), (0, 2), (1, 3), (2, 3), (0, 3), (1, 2)], "come within"),  # the diagonals cross
        (np.array([[0, 0], [150, 0], [170, 30], [0, 150], [150, 150]]), [(0, 1), (1, 2), (2, 0), (0, 3), (3, 4), (4, 1)], "radius"),
    ],
)
def test_invalid_graphs_are_refused_with_what_is_wrong(xy, edges, problem):
    with pytest.raises(TownLayoutError, match=problem):
        Town.from_graph(np.asarray(xy, dtype=float), edges)


def test_a_closed_track_is_a_town_with_one_closed_road():
    track = Track.generate(0)
    t = Town.from_track(track)
    assert list(t.roads) == ["r0"] and t.roads["r0"].centerline is track and not t.junctions
    assert sorted(t.lanes) == ["r0+", "r0-"] and all(lane.path.closed for lane in t.lanes.values())
    assert t.lane_graph.has_edge("r0+", "r0+") and not t.lane_graph.has_edge("r0+", "r0-")
    assert t.road_length_m == track.length_m
    for s in (0.0, 100.0, track.length_m - 1.0):
        x, y, yaw = track.lane_pose(s)  # the track's driving lane is lane r0+
        lane_id, _, off = t.locate(x, y, yaw)
        assert lane_id == "r0+" and abs(off) < 1e-3
        assert t.on_road(np.array([[x, y]])).all()
        (cx, cy), h = track.point_at(s)[0], float(track.heading_at(s))  # on the centerline, half a lane from both
        assert t.locate(cx, cy, h)[0] == "r0+" and t.locate(cx, cy, h + math.pi)[0] == "r0-"  # the heading decides
    assert not t.on_road(track.point_at(np.array([50.0]), track.road_half_width_m + 0.3)).any()


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"lane_width_m": 0.0}, "lane_width_m"),
        ({"columns_range": (2, 4)}, "columns_range"),
        ({"block_length_range_m": (150.0, 100.0)}, "block_length_range_m"),
        ({"edge_drop_probability": 1.0}, "edge_drop_probability"),
        ({"corner_radius_m": 10.0}, "corner_radius_m"),
        ({"junction_clearance_m": 4.0}, "junction_clearance_m"),
        ({"max_attempts": 0}, "max_attempts"),
    ],
)
def test_invalid_town_config_names_the_field(kwargs, field):
    with pytest.raises(ConfigError, match=field):
        TownConfig(**kwargs)


def test_town_seeds_must_be_non_negative_integers():
    with pytest.raises(ValueError, match="town seed"):
        Town.generate(-1)
