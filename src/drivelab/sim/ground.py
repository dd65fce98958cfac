"""The ground texture: grass, the roads with their shoulders and markings, junctions, shadows.

Painted once per world into a top-down RGB image that maps world (x, y) to pixels by
``col = (x - x0) / m_per_px`` and ``row = (y_top - y) / m_per_px``. A road is a :class:`Track`
centerline (a closed loop or an open piece between junctions); a junction is a paved polygon
with a line across each lane that enters it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from drivelab.sim.objects import KIND_NAMES, OBJECT_KINDS
from drivelab.sim.shadows import band_half_width, band_outline, sun_away
from drivelab.sim.track import Track

LINE_WIDTH_M = 0.15  #: painted lines
STOP_LINE_WIDTH_M = 0.4  #: the line across a lane where it enters a junction


@dataclass(frozen=True)
class JunctionPaint:
    """What the ground shows of one junction: its paved area and the lines across the lanes entering it."""

    paved_xy: np.ndarray  #: (K, 2) polygon of the paved area, world metres
    entry_lines: tuple[tuple[np.ndarray, np.ndarray], ...]  #: (from, to) world points of each line across an entering lane
    give_way: bool  #: dashed give-way lines (else solid stop lines)


def to_px(points: np.ndarray, origin: tuple[float, float], res: float) -> np.ndarray:
    """World metres -> texture pixels, fixed point with 4 fractional bits (cv2 ``shift=4``)."""
    col = (points[..., 0] - origin[0]) / res
    row = (origin[1] - points[..., 1]) / res
    return np.round(np.stack([col, row], axis=-1) * 16).astype(np.int32)


def _ring(
    track: Track, inner_m: float, outer_m: float, origin: tuple[float, float], res: float, s_m: np.ndarray | None = None
) -> list[np.ndarray]:
    """Polygons of the band between two lateral offsets (the whole road, or one piece per s range)."""
    s = (track.s_m if track.closed else np.append(track.s_m, track.length_m)) if s_m is None else s_m
    a = to_px(track.point_at(s, outer_m), origin, res)
    b = to_px(track.point_at(s, inner_m), origin, res)
    if s_m is None and track.closed:
        return [a, b]  # two closed contours: fillPoly fills the ring between them
    return [np.concatenate([a, b[::-1]])]


def _fill(tex: np.ndarray, polys: list[np.ndarray], color: tuple[int, int, int]) -> None:
    cv2.fillPoly(tex, polys, color, lineType=cv2.LINE_AA, shift=4)


def _pieces(
    track: Track,
    inner_m: float,
    outer_m: float,
    starts_m: np.ndarray,
    length_m: float,
    samples: int,
    origin: tuple[float, float],
    res: float,
) -> list[np.ndarray]:
    """The band between two lateral offsets over [start, start + length] for each start: one polygon each, all the
    pieces' points computed in one pass."""
    if len(starts_m) == 0:
        return []
    s = (starts_m[:, None] + np.linspace(0.0, length_m, samples)[None, :]).ravel()
    a = to_px(track.point_at(s, outer_m), origin, res).reshape(len(starts_m), samples, 2)
    b = to_px(track.point_at(s, inner_m), origin, res).reshape(len(starts_m), samples, 2)
    return list(np.concatenate([a, b[:, ::-1]], axis=1))


def _dashes(
    track: Track, offset_m: float, width_m: float, dash_m: float, gap_m: float, origin: tuple[float, float], res: float
) -> list[np.ndarray]:
    period = dash_m + gap_m
    starts = np.arange(0.0, track.length_m - period + 1e-6, period)
    return _pieces(track, offset_m - width_m / 2, offset_m + width_m / 2, starts, dash_m, 5, origin, res)


def _bar(a: np.ndarray, b: np.ndarray, width_m: float) -> np.ndarray:
    """The rectangle of a line from a to b, ``width_m`` wide."""
    d = (b - a) / max(float(np.hypot(*(b - a))), 1e-9)
    n = np.array([-d[1], d[0]]) * width_m / 2
    return np.array([a + n, b + n, b - n, a - n])


def paint_ground(
    roads: Sequence[Track],
    junctions: Sequence[JunctionPaint],
    pal,
    origin: tuple[float, float],
    res: float,
    size: tuple[int, int],
    rng: np.random.Generator,
) -> np.ndarray:
    """The ground texture of a road network (``pal``: the world's :class:`~drivelab.sim.world.Palette`)."""
    width, height = size
    # grass: low-frequency blotches times the palette colour
    low = rng.random((height // 96 + 3, width // 96 + 3)).astype(np.float32)
    low = cv2.resize(low, (width, height), interpolation=cv2.INTER_CUBIC)
    tex = cv2.merge([cv2.convertScaleAbs(low, alpha=pal.grass[c] * 0.5, beta=pal.grass[c] * 0.75) for c in range(3)])
    for j in junctions:  # the shoulder around a junction: its outline drawn twice the shoulder wide, under the roads'
        sh = roads[0].config.shoulder_width_m if roads else 0.0
        if sh > 0:
            cv2.polylines(tex, [to_px(j.paved_xy, origin, res)], True, pal.shoulder, max(int(2 * sh / res), 1), cv2.LINE_AA, shift=4)
    for track in roads:
        half, sh = track.road_half_width_m, track.config.shoulder_width_m
        if sh > 0:
            _fill(tex, _ring(track, -half - sh, half + sh, origin, res), pal.shoulder)
    for track in roads:
        _fill(tex, _ring(track, -track.road_half_width_m, track.road_half_width_m, origin, res), pal.asphalt)
    for j in junctions:
        _fill(tex, [to_px(j.paved_xy, origin, res)], pal.asphalt)
    for track in roads:
        _paint_markings(tex, track, pal, origin, res)
    for j in junctions:
        for a, b in j.entry_lines:
            if j.give_way:  # a row of short dashes across the lane
                n = max(int(np.hypot(*(b - a)) / 0.9), 1)
                polys = [to_px(_bar(a + (b - a) * k / n, a + (b - a) * (k + 0.55) / n, STOP_LINE_WIDTH_M), origin, res) for k in range(n)]
            else:
                polys = [to_px(_bar(a, b, STOP_LINE_WIDTH_M), origin, res)]
            _fill(tex, polys, pal.line)
    # fine grain over everything (asphalt, grass, paint), one tiled noise patch
    tile = rng.normal(0.0, 7.0, (256, 256, 1)).astype(np.int16)
    # clip(tex + grain) as a saturating add of its positive part and subtraction of its negative part (the same pixels,
    # without an int16 copy of the whole texture)
    up = np.repeat(np.clip(tile, 0, 255).astype(np.uint8), 3, axis=2)
    down = np.repeat(np.clip(-tile, 0, 255).astype(np.uint8), 3, axis=2)
    for r in range(0, height, 256):
        for c in range(0, width, 256):
            block = tex[r : r + 256, c : c + 256]
            bh, bw = block.shape[:2]
            cv2.add(block, up[:bh, :bw], dst=block)
            cv2.subtract(block, down[:bh, :bw], dst=block)
    return tex


def _paint_markings(tex: np.ndarray, track: Track, pal, origin: tuple[float, float], res: float) -> None:
    """A road's curbs on tight bends, its edge lines and its lane lines."""
    half, sh = track.road_half_width_m, track.config.shoulder_width_m
    # red/white curbs on both sides of tight bends
    tight = np.abs(track.curvature_inv_m) > 1 / 45.0
    if tight.any() and sh > 0:
        starts = np.arange(0.0, track.length_m - 1.0, 1.0)
        k = np.flatnonzero(tight[(starts / track.spacing_m).astype(np.int64) % track.n])
        bands = [_pieces(track, side * half, side * (half + 0.45), starts[k], 1.0, 3, origin, res) for side in (-1, 1)]
        for m, kk in enumerate(k.tolist()):  # red and white, metre by metre, in order (their anti-aliased edges touch)
            color = (200, 40, 40) if kk % 2 == 0 else (235, 235, 235)
            for side in bands:
                _fill(tex, [side[m]], color)
    for side in (-1, 1):  # solid edge lines just inside the road edge
        inner = side * (half - 0.2)
        _fill(tex, _ring(track, inner - LINE_WIDTH_M / 2, inner + LINE_WIDTH_M / 2, origin, res), pal.line)
    cfg = track.config
    if cfg.layout == "two_way":
        _fill(tex, _dashes(track, 0.0, LINE_WIDTH_M, 3.0, 6.0, origin, res), pal.center_line)
        for k in range(1, cfg.lanes_per_direction):
            for side in (-1, 1):
                _fill(tex, _dashes(track, side * k * cfg.lane_width_m, LINE_WIDTH_M, 3.0, 9.0, origin, res), pal.line)


def paint_drivable(
    roads: Sequence[Track], junctions: Sequence[JunctionPaint], origin: tuple[float, float], res: float, size: tuple[int, int]
) -> np.ndarray:
    """(H, W) bool: where the asphalt is (the road edges, not the shoulders), for the off-road test of a road network."""
    mask = np.zeros((size[1], size[0]), np.uint8)
    for track in roads:
        cv2.fillPoly(mask, _ring(track, -track.road_half_width_m, track.road_half_width_m, origin, res), 1, cv2.LINE_8, shift=4)
    for j in junctions:
        cv2.fillPoly(mask, [to_px(j.paved_xy, origin, res)], 1, cv2.LINE_8, shift=4)
    return mask.astype(bool)


def cast_shadows(tex: np.ndarray, objects, sun_dir: np.ndarray, origin: tuple[float, float], res: float) -> None:
    """Darken the ground where objects (:class:`~drivelab.sim.world.WorldObjects`) block the sun: long shadows when the sun is low."""
    if len(objects) == 0:
        return
    away, perp, stretch = sun_away(sun_dir)  # shadow length per metre of height
    mask = np.zeros(tex.shape[:2], np.uint8)
    for k, xy, size in zip(objects.kind, objects.xy, objects.size, strict=False):
        shape = OBJECT_KINDS[KIND_NAMES[k]].shape
        h = size[2]
        if shape == "tree":
            r = size[1]
            center = xy + away * (h - r) * stretch
            axes = np.array([r * max(stretch, 1.0), r]) / res
            ang = -math.degrees(math.atan2(away[1], away[0]))
            c = to_px(center, origin, res) / 16
            cv2.ellipse(mask, (int(c[0]), int(c[1])), (int(axes[0]), int(axes[1])), ang, 0, 360, 255, -1, cv2.LINE_AA)
            trunk = band_outline(xy, perp, 0.2, away * (h - 2 * r) * stretch)
            cv2.fillPoly(mask, [to_px(trunk, origin, res)], 255, cv2.LINE_AA, shift=4)
        else:
            poly = band_outline(xy, perp, band_half_width(shape, size), away * h * stretch)
            cv2.fillPoly(mask, [to_px(poly, origin, res)], 255, cv2.LINE_AA, shift=4)
    ys, xs = np.nonzero(mask[::8, ::8])
    if len(ys) == 0:
        return
    r0, r1 = max(ys.min() * 8 - 8, 0), min(ys.max() * 8 + 16, tex.shape[0])
    c0, c1 = max(xs.min() * 8 - 8, 0), min(xs.max() * 8 + 16, tex.shape[1])
    m = cv2.GaussianBlur(mask[r0:r1, c0:c1], (5, 5), 0).astype(np.float32) * (0.5 / 255)
    roi = tex[r0:r1, c0:c1].astype(np.float32)
    tex[r0:r1, c0:c1] = (roi * (1.0 - m[..., None])).astype(np.uint8)
