"""Building towns: the seeded grid, roads along the chains between junctions, lanes, connectors, and the layout checks.

``drivelab.sim.town`` holds the data model and the queries; this module makes its parts.
"""

from __future__ import annotations

import math

import networkx as nx
import numpy as np

from drivelab.sim import town_geometry as geo
from drivelab.sim.town import Junction, Lane, Road, StopLine, Town, TownConfig, TownLayoutError, turn_command
from drivelab.sim.track import TrackConfig, wrap_angle

#: towns draw from their own seed stream (SeedSequence([TOWN_SEED_KEY, seed])), apart from tracks'
TOWN_SEED_KEY = 0x70A4
#: roads run straight for at least this long into a junction (so its stop lines cross a straight lane)
END_STRAIGHT_M = 5.0
#: space kept between the shoulders of roads that do not meet at a junction
CLEARANCE_MARGIN_M = 2.0
#: a junction's paved area reaches this far beyond the hull of its lanes' edge samples: more than the
#: chords between samples cut off an arc (spacing² / 8 R: 1 mm at 0.25 m and R = 8 m)
PAVED_MARGIN_M = 0.01


def generate(cls: type[Town], seed: int, cfg: TownConfig) -> Town:
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"town seed must be an integer >= 0, got {seed!r}")
    rng = np.random.default_rng(np.random.SeedSequence([TOWN_SEED_KEY, int(seed)]))
    problem = ""
    for _ in range(cfg.max_attempts):
        nodes_xy, edges = grid_layout(rng, cfg)
        try:
            town = cls.from_graph(nodes_xy, edges, cfg, seed=int(seed))
        except TownLayoutError as e:  # rare (a jittered corner too tight): draw the next layout of this seed
            problem = str(e)
            continue
        if town.road_length_m >= cfg.min_road_length_m:
            return town
        problem = f"only {town.road_length_m:.0f} m of road"
    raise TownLayoutError(
        f"town seed {seed}: no valid layout with >= {cfg.min_road_length_m} m of road (TownConfig.min_road_length_m) "
        f"in {cfg.max_attempts} attempts; the last: {problem}"
    )


def grid_layout(rng: np.random.Generator, cfg: TownConfig) -> tuple[np.ndarray, list[tuple[int, int]]]:
    """Jittered grid nodes (centered on the origin) and its edges, some dropped at random.

    An edge is dropped only if both its nodes keep degree >= 2 (no dead ends), the graph stays
    connected, and the estimated road length stays >= ``min_road_length_m``.
    """
    cols = int(rng.integers(cfg.columns_range[0], cfg.columns_range[1] + 1))
    rows = int(rng.integers(cfg.rows_range[0], cfg.rows_range[1] + 1))
    xs = np.concatenate([[0.0], np.cumsum(rng.uniform(*cfg.block_length_range_m, cols - 1))])
    ys = np.concatenate([[0.0], np.cumsum(rng.uniform(*cfg.block_length_range_m, rows - 1))])
    gx, gy = np.meshgrid(xs, ys)  # node r * cols + c at column c, row r
    xy = np.stack([gx.ravel(), gy.ravel()], axis=1) + rng.uniform(-cfg.node_jitter_m, cfg.node_jitter_m, (rows * cols, 2))
    xy -= (xy.min(axis=0) + xy.max(axis=0)) / 2
    edges = [(r * cols + c, r * cols + c + 1) for r in range(rows) for c in range(cols - 1)]
    edges += [(r * cols + c, (r + 1) * cols + c) for r in range(rows - 1) for c in range(cols)]
    g = nx.Graph(edges)
    # road left once every road has lost its clearance at both ends (fillets only add a little back)
    cost = {e: float(np.hypot(*(xy[e[1]] - xy[e[0]]))) - 2 * cfg.junction_clearance_m for e in edges}
    budget = sum(cost.values()) - cfg.min_road_length_m
    draws = rng.random(len(edges))  # drawn up front: each edge's draw does not depend on the others' fate
    for k in rng.permutation(len(edges)).tolist():
        u, w = edges[k]
        if draws[k] >= cfg.edge_drop_probability or g.degree[u] <= 2 or g.degree[w] <= 2 or budget < cost[edges[k]]:
            continue
        g.remove_edge(u, w)
        if nx.has_path(g, u, w):
            budget -= cost[edges[k]]
        else:
            g.add_edge(u, w)
    return xy, sorted((min(e), max(e)) for e in g.edges)


def build(nodes_xy: np.ndarray, edges: list, cfg: TownConfig) -> tuple[list[Road], list[Lane], list[Junction]]:
    """Roads, lanes (road lanes, then connectors junction by junction) and junctions of a node/edge graph."""
    g = _checked_graph(nodes_xy, edges)
    junction_nodes = sorted(n for n in g if g.degree[n] >= 3)
    road_cfg, lane_cfg = cfg.road_track_config(), cfg.lane_track_config()
    roads, lanes = [], []
    for k, chain in enumerate(_chains(g, junction_nodes)):
        road, center = _road(f"r{k}", chain, nodes_xy, cfg, road_cfg)
        roads.append(road)
        half_lane = cfg.lane_width_m / 2  # lanes keep right: the right half of each direction
        for lane_id, curve in ((road.forward_lane_id, center), (road.backward_lane_id, geo.reverse(center))):
            lanes.append(
                Lane(lane_id, "road", geo.to_track(geo.offset(curve, -half_lane), lane_cfg, False, cfg.sample_spacing_m), road_id=road.id)
            )
    _check_clearance(roads, nodes_xy, cfg)
    by_id = {lane.id: lane for lane in lanes}
    junctions, connectors = [], []
    for n in junction_nodes:
        junction, conn = _junction(n, nodes_xy[n], roads, by_id, cfg, lane_cfg)
        junctions.append(junction)
        connectors += conn
    return roads, lanes + connectors, junctions


def _checked_graph(xy: np.ndarray, edges: list) -> nx.Graph:
    if xy.ndim != 2 or xy.shape[1] != 2 or len(xy) == 0 or not np.isfinite(xy).all():
        raise TownLayoutError(f"nodes_xy must be a finite (N, 2) array of node positions, got shape {xy.shape}")
    g = nx.Graph()
    g.add_nodes_from(range(len(xy)))
    for e in edges:
        a, b = (int(i) for i in e)
        if not (0 <= a < len(xy) and 0 <= b < len(xy)) or a == b:
            raise TownLayoutError(f"edge {tuple(e)} must join two different nodes of 0..{len(xy) - 1}")
        if g.has_edge(a, b):
            raise TownLayoutError(f"edge {tuple(e)} is listed twice")
        g.add_edge(a, b)
    for n in g:
        if g.degree[n] < 2:
            raise TownLayoutError(f"node {n} has degree {g.degree[n]}: a dead end (every node needs >= 2 edges)")
        if g.degree[n] > 4:
            raise TownLayoutError(f"node {n} has degree {g.degree[n]}: junctions are T (3 roads) or X (4 roads)")
    if not nx.is_connected(g):
        raise TownLayoutError(f"the graph is not connected: {nx.number_connected_components(g)} components")
    if all(g.degree[n] == 2 for n in g):
        raise TownLayoutError("no node of degree >= 3: a loop without junctions is a closed road (Town.from_track)")
    return g


def _chains(g: nx.Graph, junction_nodes: list[int]) -> list[tuple[int, ...]]:
    """The node chains from junction to junction through degree-2 nodes, each once, in a fixed order."""
    is_junction, seen, chains = set(junction_nodes), set(), []
    for j in junction_nodes:
        for nb in sorted(g[j]):
            if frozenset((j, nb)) in seen:
                continue
            chain, prev, cur = [j, nb], j, nb
            seen.add(frozenset((j, nb)))
            while cur not in is_junction:
                prev, cur = cur, next(m for m in g[cur] if m != prev)
                seen.add(frozenset((prev, cur)))
                chain.append(cur)
            chains.append(tuple(chain))
    return chains


def _road(road_id: str, chain: tuple[int, ...], nodes_xy: np.ndarray, cfg: TownConfig, road_cfg: TrackConfig) -> tuple[Road, geo.Curve]:
    pts = nodes_xy[list(chain)].copy()
    clear = cfg.junction_clearance_m
    first, last = pts[1] - pts[0], pts[-2] - pts[-1]
    if min(np.hypot(*first), np.hypot(*last)) <= clear + END_STRAIGHT_M:
        raise TownLayoutError(f"road {road_id} (nodes {chain}): an end segment is shorter than junction_clearance_m + {END_STRAIGHT_M} m")
    pts[0] += clear * first / np.hypot(*first)
    pts[-1] += clear * last / np.hypot(*last)
    try:
        center, _ = geo.filleted(pts, cfg.corner_radius_m, cfg.min_radius_m, END_STRAIGHT_M, cfg.sample_spacing_m / 4)
    except geo.CornerTooTight as e:
        raise TownLayoutError(f"road {road_id} (nodes {chain}): {e}, below min_radius_m {cfg.min_radius_m}") from None
    track = geo.to_track(center, road_cfg, False, cfg.sample_spacing_m)
    return Road(road_id, track, f"j{chain[0]}", f"j{chain[-1]}", chain), center


def _check_clearance(roads: list[Road], nodes_xy: np.ndarray, cfg: TownConfig) -> None:
    """Roads that do not meet keep their shoulders apart; near a junction they share, they may come closer."""
    need = 2 * (cfg.road_half_width_m + cfg.shoulder_width_m) + CLEARANCE_MARGIN_M
    near_junction = cfg.junction_clearance_m + need
    step = max(int(round(2.0 / cfg.sample_spacing_m)), 1)  # samples 2 m apart: 1 m short at worst, of a 12 m clearance
    pts = [np.vstack([r.centerline.xy[::step], r.centerline.xy[-1:]]) for r in roads]
    lo, hi = np.array([p.min(axis=0) for p in pts]), np.array([p.max(axis=0) for p in pts])
    for i in range(len(roads)):
        for j in range(i + 1, len(roads)):
            if (lo[j] - hi[i] > need).any() or (lo[i] - hi[j] > need).any():
                continue
            a, b = pts[i], pts[j]
            shared = {roads[i].start_junction, roads[i].end_junction} & {roads[j].start_junction, roads[j].end_junction}
            for jid in shared:
                c = nodes_xy[int(jid[1:])]
                a, b = a[np.hypot(*(a - c).T) > near_junction], b[np.hypot(*(b - c).T) > near_junction]
            d = geo.min_distance(a, b)
            if d < need:
                raise TownLayoutError(
                    f"roads {roads[i].id} and {roads[j].id} come within {d:.1f} m of each other outside a junction (need {need:.1f} m)"
                )


def _junction(
    node: int, center: np.ndarray, roads: list[Road], lanes: dict[str, Lane], cfg: TownConfig, lane_cfg: TrackConfig
) -> tuple[Junction, list[Lane]]:
    jid = f"j{node}"
    ends = [(r, "start") for r in roads if r.start_junction == jid] + [(r, "end") for r in roads if r.end_junction == jid]

    def end_point(road: Road, end: str) -> np.ndarray:
        return road.centerline.xy[0 if end == "start" else -1]

    ends.sort(key=lambda e: math.atan2(*(end_point(*e) - center)[::-1]))  # counter-clockwise from west
    incoming = [(r.id, r.forward_lane_id if end == "end" else r.backward_lane_id) for r, end in ends]
    outgoing = [(r.id, r.forward_lane_id if end == "start" else r.backward_lane_id) for r, end in ends]
    half_lane, step = cfg.lane_width_m / 2, cfg.sample_spacing_m / 4
    paved = []  # points the paved area must cover: road ends' edges, connectors' lane edges
    for r, end in ends:
        i = 0 if end == "start" else -1
        h = float(r.centerline.heading_rad[i])
        normal = np.array([-math.sin(h), math.cos(h)])
        paved.append(end_point(r, end) + np.outer([1.0, -1.0], normal) * cfg.road_half_width_m)
    connectors = []
    for road_a, a in incoming:
        pa = lanes[a].path
        for road_b, b in outgoing:
            if road_a == road_b:  # no U-turns
                continue
            pb = lanes[b].path
            curve = geo.connector(pa.xy[-1], pa.heading_rad[-1], pb.xy[0], pb.heading_rad[0], step)
            radius = 1.0 / max(float(np.abs(curve.curvature_inv_m).max()), 1e-9)
            if radius < cfg.min_turn_radius_m:
                raise TownLayoutError(
                    f"junction {jid}: the turn {a} → {b} has a {radius:.1f} m radius, below min_turn_radius_m {cfg.min_turn_radius_m}"
                )
            command = turn_command(wrap_angle(float(pb.heading_rad[0] - pa.heading_rad[-1])))
            path = geo.to_track(curve, lane_cfg, False, cfg.sample_spacing_m)
            connectors.append(Lane(f"{jid}:{a}→{b}", "connector", path, junction_id=jid, command=command, from_lane=a, to_lane=b))
            paved += [path.point_at(path.s_m, side * half_lane) for side in (-1, 1)]  # the lane's edges, every sample
    stop_lines = tuple(
        StopLine(a, (float(lanes[a].path.xy[-1, 0]), float(lanes[a].path.xy[-1, 1])), float(lanes[a].path.heading_rad[-1]))
        for _, a in incoming
    )
    junction = Junction(
        id=jid,
        xy=(float(center[0]), float(center[1])),
        kind="T" if len(ends) == 3 else "X",
        roads=tuple((r.id, end) for r, end in ends),
        stop_lines=stop_lines,
        connectors=tuple(c.id for c in connectors),
        polygon=geo.grown(geo.convex_hull(np.vstack(paved)), PAVED_MARGIN_M),
    )
    return junction, connectors
