"""Towns: road networks with junctions, their lanes and lane graph (pure geometry, no rendering).

A town is roads between junctions. Each road is a two-way road, one lane each way, its
centerline an open ``Track`` that stops ``junction_clearance_m`` short of the junction centers;
inside a junction, connector lanes join every incoming lane to every outgoing lane of another
road (no U-turns). ``Town.lane_graph`` says which lane continues which; ``drivelab.sim.route``
plans on it.

Lane ids: ``"r3+"`` drives road r3 from its start to its end, ``"r3-"`` back; a connector is
``"j2:r3+→r5-"`` (junction j2, from lane r3+ into lane r5-). Every lane's ``path`` is its center
line as a Track with a ``single`` layout, so a lane's lateral offset is from the lane center.

Towns come from a seed (``Town.generate``: a jittered grid of junctions, seeds < 10000 train and
>= 10000 held out as for tracks), from a node/edge list (``Town.from_graph``), or from a closed
track (``Town.from_track``: one closed road without junctions, today's loops).
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Literal

import networkx as nx
import numpy as np

from drivelab import _validate as v
from drivelab.errors import ConfigError, DrivelabError
from drivelab.sim import town_geometry as geo
from drivelab.sim.track import Track, TrackConfig, is_heldout_seed, wrap_angle

__all__ = ["Junction", "Lane", "Road", "StopLine", "Town", "TownConfig", "TownLayoutError", "is_heldout_seed"]


class TownLayoutError(DrivelabError, ValueError):
    """A road network that is not a valid town (the message names the node, road or junction)."""


@dataclass(frozen=True)
class TownConfig:
    """Town geometry and the seeded grid's ranges. Defaults give >= 3 km of road for every seed."""

    lane_width_m: float = 3.7
    shoulder_width_m: float = 1.2
    columns_range: tuple[int, int] = (4, 6)  #: grid nodes west-east
    rows_range: tuple[int, int] = (4, 5)  #: grid nodes south-north
    block_length_range_m: tuple[float, float] = (110.0, 170.0)  #: distance between neighbouring grid lines
    node_jitter_m: float = 8.0  #: each node moves up to this far in x and y (junctions are not quite square)
    edge_drop_probability: float = 0.2  #: chance a grid edge is dropped (kept when that would disconnect or dead-end)
    corner_radius_m: float = 25.0  #: fillet of a corner inside a road (a degree-2 node)
    min_radius_m: float = 15.0  #: smallest curve radius on a road
    junction_clearance_m: float = 10.0  #: roads stop this far from a junction's center; connectors begin there
    min_turn_radius_m: float = 5.0  #: smallest radius of a connector
    min_road_length_m: float = 3000.0  #: a seeded town has at least this much road
    sample_spacing_m: float = 0.25
    max_attempts: int = 20  #: seeded layouts tried before generate() gives up

    def __post_init__(self) -> None:
        o = "TownConfig"
        v.positive(o, "lane_width_m", self.lane_width_m)
        v.non_negative(o, "shoulder_width_m", self.shoulder_width_m)
        for name in ("columns_range", "rows_range"):
            lo, hi = getattr(self, name)
            if not (isinstance(lo, int) and isinstance(hi, int) and 3 <= lo <= hi):
                raise ConfigError(f"{o}.{name} must be (low, high) integers with 3 <= low <= high, got {getattr(self, name)!r}")
        lo, hi = self.block_length_range_m
        v.positive(o, "block_length_range_m[0]", lo)
        v.in_range(o, "block_length_range_m[1]", hi, lo, math.inf)
        v.non_negative(o, "node_jitter_m", self.node_jitter_m)
        if lo <= 2 * (self.junction_clearance_m + 2 * self.node_jitter_m) + self.corner_radius_m:
            raise ConfigError(
                f"{o}.block_length_range_m[0] must exceed 2 * (junction_clearance_m + 2 * node_jitter_m) + corner_radius_m, got {lo}"
            )
        v.in_range(o, "edge_drop_probability", self.edge_drop_probability, 0.0, 1.0, open_high=True)
        v.positive(o, "min_radius_m", self.min_radius_m)
        if self.min_radius_m <= self.road_half_width_m:
            raise ConfigError(f"{o}.min_radius_m must exceed the road half width {self.road_half_width_m} m, got {self.min_radius_m}")
        v.in_range(o, "corner_radius_m", self.corner_radius_m, self.min_radius_m, math.inf)
        v.in_range(o, "min_turn_radius_m", self.min_turn_radius_m, self.lane_width_m / 2, math.inf, open_high=True)
        if self.junction_clearance_m - self.lane_width_m / 2 < self.min_turn_radius_m:  # a square right turn's radius
            raise ConfigError(f"{o}.junction_clearance_m must be >= min_turn_radius_m + lane_width_m / 2, got {self.junction_clearance_m}")
        v.non_negative(o, "min_road_length_m", self.min_road_length_m)
        v.in_range(o, "sample_spacing_m", self.sample_spacing_m, 0.01, 2.0)
        if not isinstance(self.max_attempts, int) or self.max_attempts < 1:
            raise ConfigError(f"{o}.max_attempts must be an integer >= 1, got {self.max_attempts!r}")

    @property
    def road_half_width_m(self) -> float:
        return self.lane_width_m  # one lane each way

    def road_track_config(self) -> TrackConfig:
        """Config of road centerlines: two-way, one lane each way (``lane_offset_m`` = the right lane)."""
        r = self.min_radius_m
        return TrackConfig(
            layout="two_way",
            lane_width_m=self.lane_width_m,
            shoulder_width_m=self.shoulder_width_m,
            min_radius_m=r,
            mean_radius_range_m=(max(70.0, 2 * r), max(190.0, 2 * r)),
            sample_spacing_m=self.sample_spacing_m,
        )

    def lane_track_config(self) -> TrackConfig:
        """Config of lane center lines: a single lane, so lateral offsets are from the lane center."""
        return TrackConfig(
            layout="single", lane_width_m=self.lane_width_m, shoulder_width_m=self.shoulder_width_m, sample_spacing_m=self.sample_spacing_m
        )


@dataclass(frozen=True)
class Road:
    id: str
    centerline: Track  #: open (from its start junction's clearance circle to its end junction's) or closed (from_track)
    start_junction: str | None
    end_junction: str | None
    nodes: tuple[int, ...] = ()  #: the graph nodes it runs through, junction to junction (from_graph)

    @property
    def forward_lane_id(self) -> str:
        return f"{self.id}+"

    @property
    def backward_lane_id(self) -> str:
        return f"{self.id}-"

    @property
    def length_m(self) -> float:
        return self.centerline.length_m


@dataclass(frozen=True)
class Lane:
    id: str
    kind: Literal["road", "connector"]
    path: Track  #: the lane center, in driving direction
    road_id: str | None = None  #: road lanes
    junction_id: str | None = None  #: connectors
    command: Literal["left", "right", "straight"] | None = None  #: connectors: |heading change| < 30° is straight
    from_lane: str | None = None  #: connectors: the road lane it leaves
    to_lane: str | None = None  #: connectors: the road lane it enters

    @property
    def length_m(self) -> float:
        return self.path.length_m


@dataclass(frozen=True)
class StopLine:
    """Where an incoming lane meets its junction: the renderer draws the give-way line here, across the lane."""

    lane_id: str
    xy: tuple[float, float]
    heading_rad: float  #: driving direction of the lane (the line runs across it)


@dataclass(frozen=True)
class Junction:
    id: str
    xy: tuple[float, float]  #: center
    kind: Literal["T", "X"]
    roads: tuple[tuple[str, Literal["start", "end"]], ...]  #: the roads meeting here and which of their ends, counter-clockwise
    stop_lines: tuple[StopLine, ...]  #: one per incoming lane
    connectors: tuple[str, ...]  #: lane ids of its connectors
    #: (K, 2) counter-clockwise convex paved area: covers the road ends and every connector with its lane width (and 1 cm)
    polygon: np.ndarray = field(compare=False)


#: turns of a connector by heading change: below 30 degrees either way it goes straight on
STRAIGHT_LIMIT_RAD = math.radians(30.0)


def turn_command(heading_change_rad: float) -> Literal["left", "right", "straight"]:
    if abs(heading_change_rad) < STRAIGHT_LIMIT_RAD:
        return "straight"
    return "left" if heading_change_rad > 0 else "right"


class Town:
    """Roads, lanes (road lanes and junction connectors), junctions, the lane graph and position queries.

    ``roads``, ``lanes`` and ``junctions`` are dicts by id, in build order (road lanes road by road,
    then each junction's connectors); ``lane_graph`` is a ``networkx.DiGraph`` of lane ids.
    """

    def __init__(
        self,
        roads: list[Road],
        lanes: list[Lane],
        junctions: list[Junction],
        config: TownConfig,
        seed: int | None = None,
        nodes_xy: np.ndarray | None = None,
        edges: tuple[tuple[int, int], ...] = (),
    ) -> None:
        self.config, self.seed = config, seed
        self.roads = {r.id: r for r in roads}
        self.lanes = {lane.id: lane for lane in lanes}
        self.junctions = {j.id: j for j in junctions}
        self.nodes_xy, self.edges = nodes_xy, edges  #: the graph it was built from (from_graph / generate)
        self.road_length_m = float(sum(r.length_m for r in roads))
        self.lane_graph = _lane_graph(self.lanes)
        self._index: tuple[np.ndarray, np.ndarray, list[str]] | None = None

    # --- construction -------------------------------------------------------------------
    @classmethod
    def generate(cls, seed: int, config: TownConfig | None = None) -> Town:
        """The town of an integer seed: a jittered grid of junctions with some edges dropped, the same for the same seed."""
        from drivelab.sim import town_build  # it builds these classes: imported here, not at module level

        return town_build.generate(cls, seed, config or TownConfig())

    @classmethod
    def from_graph(
        cls, nodes_xy: np.ndarray, edges: Iterable[tuple[int, int]], config: TownConfig | None = None, seed: int | None = None
    ) -> Town:
        """A town from node positions (N, 2) and undirected edges (i, j).

        Nodes of degree 3 become T junctions, degree 4 X junctions (junction ``j{i}`` is node i),
        degree 2 corners inside a road (filleted). Raises ``TownLayoutError`` for dead ends, a
        disconnected graph, corners too tight, roads that come too close outside junctions.
        """
        from drivelab.sim import town_build

        cfg, xy, edges = config or TownConfig(), np.asarray(nodes_xy, dtype=np.float64), [tuple(e) for e in edges]
        roads, lanes, junctions = town_build.build(xy, edges, cfg)
        return cls(roads, lanes, junctions, cfg, seed, xy, tuple(edges))

    @classmethod
    def from_track(cls, track: Track) -> Town:
        """A closed track (today's loops) as a town: one closed road ``r0``, no junctions.

        Its lanes are ``r0+`` (the track's driving lane, in the track's direction) and, on a two-way
        track, ``r0-`` (the other direction's lane); each continues into itself.
        """
        if not track.closed:
            raise TownLayoutError("Town.from_track needs a closed track; open roads belong to a town with junctions")
        tc = track.config
        cfg = TownConfig(
            lane_width_m=tc.lane_width_m, shoulder_width_m=tc.shoulder_width_m, min_radius_m=max(tc.min_radius_m, tc.lane_width_m * 1.01)
        )
        lane_cfg = TrackConfig(
            layout="single", lane_width_m=tc.lane_width_m, shoulder_width_m=tc.shoulder_width_m, sample_spacing_m=tc.sample_spacing_m
        )
        road = Road("r0", track, None, None)
        center = geo.track_curve(track)
        lanes = [Lane("r0+", "road", geo.to_track(geo.offset(center, track.lane_offset_m), lane_cfg, True, track.spacing_m), road_id="r0")]
        if tc.layout == "two_way":
            back = geo.offset(geo.reverse(center), track.lane_offset_m)
            lanes.append(Lane("r0-", "road", geo.to_track(back, lane_cfg, True, track.spacing_m), road_id="r0"))
        return cls([road], lanes, [], cfg, track.seed)

    # --- queries ------------------------------------------------------------------------
    @property
    def is_heldout(self) -> bool:
        return self.seed is not None and is_heldout_seed(self.seed)

    def bounds(self, margin_m: float) -> tuple[float, float, float, float]:
        """(x_min, y_min, x_max, y_max) of the carriageway (roads to their edges, junction areas), grown by a margin."""
        pts = [j.polygon for j in self.junctions.values()]
        for r in self.roads.values():
            h, half = r.centerline.heading_rad, r.centerline.road_half_width_m
            normal = np.stack([-np.sin(h), np.cos(h)], axis=1)
            pts += [r.centerline.xy + half * normal, r.centerline.xy - half * normal]
        pts = np.vstack(pts)
        lo, hi = pts.min(axis=0) - margin_m, pts.max(axis=0) + margin_m
        return float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])

    def on_road(self, points: np.ndarray) -> np.ndarray:
        """(M,) True where a point is on the carriageway: within a road's half width of its centerline, or in a junction."""
        pts = np.atleast_2d(np.asarray(points, dtype=np.float64))
        out = np.zeros(len(pts), dtype=bool)
        eps = 1e-6  # the edge itself is on the road, also where rounding puts it a hair outside
        for road in self.roads.values():
            c = road.centerline
            half = c.road_half_width_m + eps
            x0, y0, x1, y1 = c.bounds(half)
            idx = np.flatnonzero(~out & (pts[:, 0] >= x0) & (pts[:, 0] <= x1) & (pts[:, 1] >= y0) & (pts[:, 1] <= y1))
            if len(idx):
                p = c.project(pts[idx])
                inside = np.abs(p.road_offset_m) <= half
                if not c.closed:  # past an open road's end is the junction's area, tested below
                    inside &= (p.s_m >= -eps) & (p.s_m <= c.length_m + eps)
                out[idx[inside]] = True
        for j in self.junctions.values():
            (x0, y0), (x1, y1) = j.polygon.min(axis=0) - 1e-3, j.polygon.max(axis=0) + 1e-3
            idx = np.flatnonzero(~out & (pts[:, 0] >= x0) & (pts[:, 0] <= x1) & (pts[:, 1] >= y0) & (pts[:, 1] <= y1))
            if len(idx):
                out[idx[geo.in_convex_polygon(j.polygon, pts[idx])]] = True
        return out

    def locate(self, x: float, y: float, yaw_rad: float, max_distance_m: float | None = None) -> tuple[str, float, float]:
        """(lane id, s along the lane, lateral offset from its center, left +) of a car at (x, y) heading yaw.

        Among the lanes whose center is within ``max_distance_m`` (default: a lane width) the one
        whose heading agrees best wins (the other direction of a road points backwards; connectors
        leaving one lane end part by heading), then the nearer; a road lane wins a tie with the
        connectors that begin or end on it. s is clamped to the lane. Raises ``ValueError`` off the lanes.
        """
        reach = self.config.lane_width_m if max_distance_m is None else float(max_distance_m)
        xy, lane_of, ids = self._lane_index()
        d2 = (xy[:, 0] - x) ** 2 + (xy[:, 1] - y) ** 2
        near = np.unique(lane_of[d2 <= (reach + self.config.sample_spacing_m) ** 2])
        best: tuple[float, str, float, float] | None = None
        for k in near.tolist():
            lane = self.lanes[ids[k]]
            _, s, off, heading, _ = lane.path.project_point(x, y)
            tol = 0.5  # a car just past a lane's end is on the next lane; this one stays a candidate
            if abs(off) > reach or (not lane.path.closed and not -tol <= s <= lane.length_m + tol):
                continue
            score = (
                abs(wrap_angle(yaw_rad - heading)) + 0.5 * abs(off) / self.config.lane_width_m + (0.05 if lane.kind == "connector" else 0.0)
            )
            if best is None or score < best[0]:
                best = (score, lane.id, min(max(s, 0.0), lane.length_m), off)
        if best is None:
            nearest = float(np.sqrt(d2.min()))
            raise ValueError(
                f"({x:.2f}, {y:.2f}) is on no lane of town {self.seed}: the nearest lane center is {nearest:.2f} m away (reach {reach} m)"
            )
        return best[1], best[2], best[3]

    def _lane_index(self) -> tuple[np.ndarray, np.ndarray, list[str]]:
        """Every lane's samples stacked, with the lane each belongs to (built on first use)."""
        if self._index is None:
            ids = list(self.lanes)
            xy = np.vstack([self.lanes[i].path.xy for i in ids])
            lane_of = np.concatenate([np.full(self.lanes[i].path.n, k) for k, i in enumerate(ids)])
            self._index = (xy, lane_of, ids)
        return self._index


def _lane_graph(lanes: dict[str, Lane]) -> nx.DiGraph:
    """Lane u → lane v where v continues u; an edge's ``length_m`` is v's (so a path's weight is what it drives after u)."""
    g = nx.DiGraph()
    for lane in lanes.values():
        g.add_node(lane.id, kind=lane.kind, length_m=lane.length_m)
    for lane in lanes.values():
        if lane.kind == "connector":
            g.add_edge(lane.from_lane, lane.id, length_m=lane.length_m, junction_id=lane.junction_id, command=lane.command)
            g.add_edge(lane.id, lane.to_lane, length_m=lanes[lane.to_lane].length_m)
        elif lane.path.closed:  # a loop road's lane runs into itself
            g.add_edge(lane.id, lane.id, length_m=lane.length_m)
    return g
