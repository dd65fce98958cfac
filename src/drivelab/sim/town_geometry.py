"""Curve pieces for towns: straight lines, filleted corners, junction connectors, offsets, convex hulls.

Every builder returns a dense ``Curve``: points, tangent heading and signed curvature (left +) known
exactly, densely enough that ``Track.from_polyline`` can resample it uniformly without recomputing
derivatives numerically (so connectors meet their roads to float precision in position and heading).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from drivelab.sim.track import Track, wrap_angle


class Curve(NamedTuple):
    xy: np.ndarray  #: (N, 2) metres
    heading_rad: np.ndarray  #: (N,) unwrapped tangent heading
    curvature_inv_m: np.ndarray  #: (N,) left turn +


class CornerTooTight(ValueError):
    """A corner whose fillet does not fit its segments at the minimum radius (the message says which)."""


def to_track(curve: Curve, config, closed: bool, spacing_m: float, seed: int | None = None) -> Track:
    return Track.from_polyline(
        curve.xy, config, closed, spacing_m, seed, heading_rad=curve.heading_rad, curvature_inv_m=curve.curvature_inv_m
    )


def track_curve(track: Track) -> Curve:
    """A track's samples as a curve; a closed track's first sample repeated at its end."""
    xy, h, k = track.xy, np.unwrap(track.heading_rad), track.curvature_inv_m
    if track.closed:
        xy, k = np.vstack([xy, xy[:1]]), np.append(k, k[0])
        h = np.append(h, h[-1] + wrap_angle(track.heading_rad[0] - h[-1]))
    return Curve(xy, h, k)


def concat(curves: list[Curve]) -> Curve:
    """Curves joined end to start; a join's repeated point is kept once, headings stay unwrapped."""
    return concat_with_joins(curves)[0]


def concat_with_joins(curves: list[Curve]) -> tuple[Curve, list[int]]:
    """``concat`` and the index in the result where each curve ends."""
    xy, hs, ks = [curves[0].xy], [curves[0].heading_rad], [curves[0].curvature_inv_m]
    joins = [len(curves[0].xy) - 1]
    for c in curves[1:]:
        skip = 1 if np.hypot(*(c.xy[0] - xy[-1][-1])) < 1e-6 else 0
        turn = hs[-1][-1] + wrap_angle(c.heading_rad[0] - hs[-1][-1]) - c.heading_rad[0]  # continue the unwrapped heading
        xy.append(c.xy[skip:])
        hs.append(c.heading_rad[skip:] + turn)
        ks.append(c.curvature_inv_m[skip:])
        joins.append(joins[-1] + len(c.xy) - skip)
    return Curve(np.vstack(xy), np.concatenate(hs), np.concatenate(ks)), joins


def offset(curve: Curve, left_m: float) -> Curve:
    """The parallel curve ``left_m`` to the left (negative: right); curvature of an offset curve is κ / (1 - κ d)."""
    h, k = curve.heading_rad, curve.curvature_inv_m
    normal = np.stack([-np.sin(h), np.cos(h)], axis=1)
    return Curve(curve.xy + left_m * normal, h, k / (1.0 - k * left_m))


def reverse(curve: Curve) -> Curve:
    return Curve(curve.xy[::-1].copy(), curve.heading_rad[::-1] + math.pi, -curve.curvature_inv_m[::-1])


def line(a: np.ndarray, b: np.ndarray) -> Curve:
    d = np.asarray(b, dtype=np.float64) - a
    h = math.atan2(d[1], d[0])
    return Curve(np.stack([a, b]).astype(np.float64), np.array([h, h]), np.zeros(2))


def arc(center: np.ndarray, radius_m: float, start_rad: float, sweep_rad: float, step_m: float) -> Curve:
    """Circular arc from polar angle ``start_rad`` around ``center``, counter-clockwise for sweep > 0."""
    n = max(int(math.ceil(abs(sweep_rad) * radius_m / step_m)), 2) + 1
    a = start_rad + np.linspace(0.0, sweep_rad, n)
    xy = np.asarray(center) + radius_m * np.stack([np.cos(a), np.sin(a)], axis=1)
    sign = 1.0 if sweep_rad > 0 else -1.0
    return Curve(xy, a + sign * math.pi / 2, np.full(n, sign / radius_m))


def filleted(points: np.ndarray, radius_m: float, min_radius_m: float, end_straight_m: float, step_m: float) -> tuple[Curve, float]:
    """A polyline through ``points`` with each inner corner rounded by a circular arc.

    The radius is ``radius_m`` where the corner's tangent lengths fit (half of a segment between
    two corners, all but ``end_straight_m`` of an end segment, so roads reach junctions straight);
    smaller where they do not; below ``min_radius_m`` it raises ``CornerTooTight``. Returns the
    curve and the smallest radius used (inf without corners).
    """
    pts = np.asarray(points, dtype=np.float64)
    seg = np.diff(pts, axis=0)
    seg_len = np.hypot(seg[:, 0], seg[:, 1])
    if (seg_len <= 1e-6).any():
        raise CornerTooTight("two consecutive nodes coincide")
    heading = np.arctan2(seg[:, 1], seg[:, 0])
    pieces, cursor, smallest = [], pts[0], math.inf
    last = len(seg) - 1
    for i in range(1, len(pts) - 1):
        turn = wrap_angle(heading[i] - heading[i - 1])
        if abs(turn) < 1e-4:  # straight on: no arc needed
            continue
        half = math.tan(abs(turn) / 2)
        fits = [seg_len[j] - end_straight_m if j in (0, last) else seg_len[j] / 2 for j in (i - 1, i)]
        r = min(radius_m, min(fits) / half)
        if r < min_radius_m:
            raise CornerTooTight(f"the corner at point {i} ({math.degrees(turn):.0f} deg) fits only a {r:.1f} m radius")
        smallest = min(smallest, r)
        u_in, u_out = seg[i - 1] / seg_len[i - 1], seg[i] / seg_len[i]
        t_in = pts[i] - u_in * r * half
        sign = 1.0 if turn > 0 else -1.0
        center = t_in + sign * r * np.array([-u_in[1], u_in[0]])
        if np.hypot(*(t_in - cursor)) > 1e-6:  # two corners' tangents may use up a segment exactly
            pieces.append(line(cursor, t_in))
        pieces.append(arc(center, r, math.atan2(*(t_in - center)[::-1]), turn, step_m))
        cursor = pts[i] + u_out * r * half
    if not pieces or np.hypot(*(pts[-1] - cursor)) > 1e-6:
        pieces.append(line(cursor, pts[-1]))
    return concat(pieces), smallest


def connector(p0: np.ndarray, h0: float, p3: np.ndarray, h3: float, step_m: float) -> Curve:
    """A cubic Bézier from (p0, h0) to (p3, h3), its control distances those of a circular arc of the same turn.

    For a symmetric turn (both ends on one circle) it is within 0.03 % of the arc; a straight
    crossing gets a third of the chord each way (a smooth lane change where the roads are offset).
    """
    p0, p3 = np.asarray(p0, dtype=np.float64), np.asarray(p3, dtype=np.float64)
    chord = float(np.hypot(*(p3 - p0)))
    turn = abs(wrap_angle(h3 - h0))
    d = chord / 3 if turn < 1e-6 else (2 / 3) * chord * math.tan(turn / 4) / math.sin(turn / 2)
    t0, t3 = np.array([math.cos(h0), math.sin(h0)]), np.array([math.cos(h3), math.sin(h3)])
    c = np.stack([p0, p0 + d * t0, p3 - d * t3, p3])
    u = np.linspace(0.0, 1.0, max(int(math.ceil(1.5 * chord / step_m)), 32))[:, None]  # the curve is up to ~1.5 chords long
    xy = (1 - u) ** 3 * c[0] + 3 * (1 - u) ** 2 * u * c[1] + 3 * (1 - u) * u**2 * c[2] + u**3 * c[3]
    d1 = 3 * ((1 - u) ** 2 * (c[1] - c[0]) + 2 * (1 - u) * u * (c[2] - c[1]) + u**2 * (c[3] - c[2]))
    d2 = 6 * ((1 - u) * (c[2] - 2 * c[1] + c[0]) + u * (c[3] - 2 * c[2] + c[1]))
    speed = np.hypot(d1[:, 0], d1[:, 1])
    kappa = (d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]) / speed**3
    heading = np.unwrap(np.arctan2(d1[:, 1], d1[:, 0]))
    return Curve(xy, heading, kappa)


def convex_hull(points: np.ndarray) -> np.ndarray:
    """Counter-clockwise convex hull (K, 2) of points (Andrew's monotone chain)."""
    pts = np.round(np.asarray(points, dtype=np.float64), 6)
    # points strictly inside the octagon of the extreme points in 8 directions are not on the hull:
    # dropping them first leaves the Python loop a few dozen points
    proj = np.stack([pts[:, 0], pts[:, 0] + pts[:, 1], pts[:, 1], pts[:, 1] - pts[:, 0]], axis=1)
    extreme = np.unique(np.concatenate([proj.argmin(axis=0), proj.argmax(axis=0)]))
    if len(extreme) >= 3:
        octagon = pts[extreme]
        center = octagon.mean(axis=0)
        octagon = octagon[np.argsort(np.arctan2(octagon[:, 1] - center[1], octagon[:, 0] - center[0]))]
        a, e = octagon, np.roll(octagon, -1, axis=0) - octagon
        cross = e[None, :, 0] * (pts[:, None, 1] - a[None, :, 1]) - e[None, :, 1] * (pts[:, None, 0] - a[None, :, 0])
        pts = pts[~(cross > 1e-6).all(axis=1)]
    pts = sorted(set(map(tuple, pts.tolist())))

    def half(seq):
        out: list = []
        for p in seq:
            while len(out) >= 2 and (out[-1][0] - out[-2][0]) * (p[1] - out[-2][1]) - (out[-1][1] - out[-2][1]) * (p[0] - out[-2][0]) <= 0:
                out.pop()
            out.append(p)
        return out

    lower, upper = half(pts), half(pts[::-1])
    return np.array(lower[:-1] + upper[:-1])


def grown(polygon: np.ndarray, margin_m: float) -> np.ndarray:
    """A counter-clockwise convex polygon with every edge moved ``margin_m`` outwards."""
    e = np.roll(polygon, -1, axis=0) - polygon
    n = np.stack([e[:, 1], -e[:, 0]], axis=1) / np.hypot(e[:, 0], e[:, 1])[:, None]  # outward normals of edges i -> i+1
    n_in = np.roll(n, 1, axis=0)  # of the edge arriving at each vertex
    return polygon + margin_m * (n + n_in) / (1.0 + (n * n_in).sum(axis=1))[:, None]


def in_convex_polygon(polygon: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(M,) True where a point lies inside (or within 10 µm of) a counter-clockwise convex polygon."""
    a, b = polygon, np.roll(polygon, -1, axis=0)
    e = b - a
    rel = points[:, None, :] - a[None, :, :]
    return ((e[None, :, 0] * rel[..., 1] - e[None, :, 1] * rel[..., 0]) >= -1e-5 * np.hypot(e[:, 0], e[:, 1])[None, :]).all(axis=1)


def min_distance(a: np.ndarray, b: np.ndarray) -> float:
    """Smallest distance between two point sets (chunked so the distance matrix stays small)."""
    if len(a) == 0 or len(b) == 0:
        return math.inf
    best = math.inf
    for start in range(0, len(a), 512):
        chunk = a[start : start + 512]
        d2 = ((chunk[:, None, :] - b[None, :, :]) ** 2).sum(axis=2)
        best = min(best, float(d2.min()))
    return math.sqrt(best)
