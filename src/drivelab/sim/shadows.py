"""Shadows of upright objects on the ground: the outlines, and drawing them into frames.

The static world's shadows are baked into its ground texture (:func:`drivelab.sim.world.build_world`
with ``WorldConfig(shadows=True)``); a scenario's obstacles come and go and move, so theirs are
drawn into each frame instead (:func:`darken_camera_frame`, :func:`darken_topdown`), from the
same outlines: the ground turns half as bright where the sun is blocked.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import cv2
import numpy as np

DARKEN = 0.5  #: the ground's brightness is multiplied by 1 - DARKEN in full shadow


def sun_away(sun_dir: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """The ground direction shadows fall in, its perpendicular, and the shadow length per metre of height."""
    away = -sun_dir[:2] / max(float(np.linalg.norm(sun_dir[:2])), 1e-6)
    return away, np.array([-away[1], away[0]]), 1.0 / math.tan(math.asin(float(sun_dir[2])))


def object_shadow(shape: str, xy: np.ndarray, size: np.ndarray, sun_dir: np.ndarray) -> list[np.ndarray]:
    """World-ground outlines (N, 2) of one object's shadow: a band from its footprint away from the sun.

    Trees: an ellipse (the canopy's shadow) and the trunk's band.
    """
    away, perp, stretch = sun_away(sun_dir)
    xy = np.asarray(xy, float)
    h = float(size[2])
    if shape == "tree":
        r = float(size[1])
        center = xy + away * (h - r) * stretch
        t = np.linspace(0.0, 2 * math.pi, 24, endpoint=False)
        a, b = r * max(stretch, 1.0), r
        ellipse = center + np.outer(np.cos(t) * a, away) + np.outer(np.sin(t) * b, perp)
        return [ellipse, band_outline(xy, perp, 0.2, away * (h - 2 * r) * stretch)]
    return [band_outline(xy, perp, band_half_width(shape, size), away * h * stretch)]


def band_half_width(shape: str, size: np.ndarray) -> float:
    """Half the width of the band an object's shadow casts (a lamp post's is thin)."""
    return max(float(size[0]), float(size[1])) / 2 if shape != "pole" else 0.12


def band_outline(xy: np.ndarray, perp: np.ndarray, half_w: float, tip: np.ndarray) -> np.ndarray:
    """The band from ``xy`` (``half_w`` either side, across the sun) to ``xy + tip``."""
    return np.array([xy - perp * half_w, xy + perp * half_w, xy + perp * half_w + tip, xy - perp * half_w + tip])


def _darken(roi: np.ndarray, mask: np.ndarray) -> None:
    m = mask.astype(np.float32) * (DARKEN / 255)
    roi[:] = (roi * (1.0 - m[..., None])).astype(np.uint8)


def darken_camera_frame(
    img: np.ndarray,
    outlines: list[np.ndarray],
    cam_from_world: np.ndarray,
    cam_world: np.ndarray,
    k: np.ndarray,
    first_row: int,
    near_m: float = 0.2,
) -> None:
    """Darken the ground rows (``first_row`` down) of a camera frame where the outlines (world ground) fall.

    Outlines are clipped at ``near_m`` in front of the camera, so a shadow that reaches under the car still draws.
    """
    h, w = img.shape[:2]
    polys = []
    for poly in outlines:
        p = (np.c_[poly, np.zeros(len(poly))] - cam_world) @ cam_from_world.T
        p = _clip_in_front(p, near_m)
        if len(p) < 3:
            continue
        polys.append(p[:, :2] / p[:, 2:3] * (k[0, 0], k[1, 1]) + (k[0, 2], k[1, 2]))
    if not polys:
        return
    allp = np.concatenate(polys)
    x0, y0 = max(int(math.floor(allp[:, 0].min())), 0), max(int(math.floor(allp[:, 1].min())), first_row)
    x1, y1 = min(int(math.ceil(allp[:, 0].max())) + 1, w), min(int(math.ceil(allp[:, 1].max())) + 1, h)
    if x1 <= x0 or y1 <= y0:
        return
    mask = np.zeros((y1 - y0, x1 - x0), np.uint8)
    for uv in polys:  # one polygon a call: fillPoly would leave their overlaps out (even-odd)
        cv2.fillConvexPoly(mask, np.round((uv - (x0, y0)) * 16).astype(np.int32), 255, cv2.LINE_AA, shift=4)
    _darken(img[y0:y1, x0:x1], mask)


def darken_topdown(img: np.ndarray, outlines: list[np.ndarray], to_px: Callable[[np.ndarray], np.ndarray]) -> None:
    """Darken a top-down view where the outlines fall; ``to_px`` maps world (N, 2) to its pixels x16."""
    if not outlines:
        return
    mask = np.zeros(img.shape[:2], np.uint8)
    for poly in outlines:
        cv2.fillConvexPoly(mask, to_px(poly), 255, cv2.LINE_AA, shift=4)
    ys, xs = np.nonzero(mask)
    if len(ys):
        r0, r1, c0, c1 = ys.min(), ys.max() + 1, xs.min(), xs.max() + 1
        _darken(img[r0:r1, c0:c1], mask[r0:r1, c0:c1])


def _clip_in_front(p: np.ndarray, near_m: float) -> np.ndarray:
    """The part of a convex polygon (N, 3), camera frame, with depth >= near_m (Sutherland-Hodgman, one plane)."""
    inside = p[:, 2] >= near_m
    if inside.all():
        return p
    if not inside.any():
        return p[:0]
    out = []
    n = len(p)
    for i in range(n):
        a, b = p[i], p[(i + 1) % n]
        if inside[i]:
            out.append(a)
        if inside[i] != inside[(i + 1) % n]:
            t = (near_m - a[2]) / (b[2] - a[2])
            out.append(a + t * (b - a))
    return np.array(out)
