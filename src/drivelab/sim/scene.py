"""Upright objects as flat arrays of convex polygons: :class:`SceneMesh`, built once, moved in place.

Every object is a short, fixed list of polygons in its own frame (x along its yaw, y to its
left, z up, origin at its footprint center), drawn in that order. A vertex is a point x, y, z
and a *billboard* offset (a, b): metres to the camera's right and up, so that trunks, posts,
cones, canopies and lamps face every camera (a disc is a 12- or 24-gon parallel to the image).
Box faces have no offsets and a normal: they are drawn only when the camera is in front of
them, and they are shaded by the sun.

Levels of detail: ``near`` polygons (a car's wheels and cabin, a tree's highlight, a lamp's
arm, the finer discs) are drawn only near the camera, ``far`` ones (the coarser discs) only
away from it. :meth:`SceneMesh.move` places the objects anew (a scenario's moving car) without
building anything; the per-frame work is in :mod:`drivelab.sim.draw`.
"""

from __future__ import annotations

import itertools
import math

import numpy as np

from drivelab.sim.objects import KIND_NAMES, OBJECT_KINDS
from drivelab.sim.world import WorldObjects

SHAPE_OF_KIND = [OBJECT_KINDS[k].shape for k in KIND_NAMES]  #: kind index -> shape
ALWAYS, NEAR, FAR = 0, 1, 2  #: when a polygon is drawn
DISC_SIDES = {NEAR: 24, FAR: 12}  #: a disc's polygon near and far from the camera
_TRUNK_RGB = (95.0, 70.0, 45.0)
_LAMP_RGB = (250.0, 245.0, 210.0)
_CONE_BAND_RGB = (240.0, 240.0, 240.0)
_CAR_WHEELS_RGB = (25.0, 25.0, 28.0)
_tokens = itertools.count()
Color = tuple[float, float, float] | np.ndarray


class _Builder:
    """Collects the polygons (object frame) while a :class:`SceneMesh` is built."""

    def __init__(self) -> None:
        self.verts: list[tuple[float, ...]] = []  # x, y, z, billboard offsets a (right), b (up)
        self.first: list[int] = []
        self.nverts: list[int] = []
        self.normal: list[tuple[float, float, float]] = []
        self.color: list[tuple[float, ...]] = []
        self.face: list[bool] = []
        self.lod: list[int] = []
        self.obj: list[int] = []

    def poly(self, i: int, verts: list, color: Color, lod: int = ALWAYS, normal: tuple[float, float, float] | None = None) -> None:
        """A polygon; with a ``normal``, a sun-shaded face seen from one side only."""
        self.first.append(len(self.verts))
        self.verts += [tuple(float(c) for c in v) for v in verts]
        self.nverts.append(len(verts))
        self.normal.append(normal or (0.0, 0.0, 0.0))
        self.color.append(tuple(float(c) for c in color))
        self.face.append(normal is not None)
        self.lod.append(lod)
        self.obj.append(i)

    def upright(self, i: int, z0: float, z1: float, hw0: float, hw1: float, color: Color, lod: int = ALWAYS) -> None:
        """A billboard quad standing at the object's center: half widths hw0 at height z0 and hw1 at z1."""
        self.poly(i, [(0, 0, z0, -hw0, 0), (0, 0, z0, hw0, 0), (0, 0, z1, hw1, 0), (0, 0, z1, -hw1, 0)], color, lod)

    def disc(self, i: int, x: float, z: float, r: float, color: Color, a: float = 0.0, b: float = 0.0, lod: int = ALWAYS) -> None:
        """A disc facing the camera, centered (x, 0, z) in the object's frame (and a, b to the camera's right and up)."""
        for level in (NEAR, FAR) if lod == ALWAYS else (lod,):
            t = np.linspace(0.0, 2 * math.pi, DISC_SIDES[level], endpoint=False)
            self.poly(i, [(x, 0.0, z, a + r * math.cos(v), b + r * math.sin(v)) for v in t], color, level)

    def box(self, i: int, cx: float, hl: float, hw: float, z0: float, z1: float, color: Color, lod: int = ALWAYS) -> None:
        """Five faces (4 sides, the top) of a box centered at (cx, 0) in the object's frame."""
        c = [(cx + sx * hl, sy * hw) for sx, sy in ((1, 1), (1, -1), (-1, -1), (-1, 1))]
        v = [(x, y, z0, 0.0, 0.0) for x, y in c] + [(x, y, z1, 0.0, 0.0) for x, y in c]
        for quad, n in (
            ((0, 1, 5, 4), (1.0, 0.0, 0.0)),
            ((2, 3, 7, 6), (-1.0, 0.0, 0.0)),
            ((3, 0, 4, 7), (0.0, 1.0, 0.0)),
            ((1, 2, 6, 5), (0.0, -1.0, 0.0)),
            ((4, 5, 6, 7), (0.0, 0.0, 1.0)),
        ):
            self.poly(i, [v[q] for q in quad], color, lod, normal=n)


def _add_object(b: _Builder, i: int, shape: str, size: np.ndarray, color: np.ndarray) -> None:
    length, width, height = (float(s) for s in size)
    if shape == "tree":  # trunk, canopy, the canopy's sunlit highlight
        r = width
        b.upright(i, 0.0, height - r, 0.18, 0.18, _TRUNK_RGB)
        b.disc(i, 0.0, height - r, r, color * 0.75)
        b.disc(i, 0.0, height - r, 0.62 * r, np.minimum(color * 1.15, 255), a=-0.2 * r, b=0.25 * r, lod=NEAR)
    elif shape == "pole":  # post, the arm over the road, the lamp
        b.upright(i, 0.0, height, 0.08, 0.08, color)
        b.poly(i, [(0, 0, height, 0, 0.06), (1.6, 0, height, 0, 0.06), (1.6, 0, height, 0, -0.06), (0, 0, height, 0, -0.06)], color, NEAR)
        b.disc(i, 1.6, height, 0.18, _LAMP_RGB)
    elif shape == "cone":  # a triangle and its white band
        hw = length / 2
        b.upright(i, 0.0, height, hw, 0.0, color)
        b.upright(i, 0.35 * height, 0.55 * height, 0.65 * hw, 0.45 * hw, _CONE_BAND_RGB)
    elif shape == "car":  # wheels (a dark box), body, cabin; far away the body alone
        glass = color * 0.35 + np.array([60.0, 70, 85]) * 0.65
        b.box(i, 0.0, length / 2 * 0.92, width / 2 * 0.9, 0.0, 0.3, _CAR_WHEELS_RGB, NEAR)
        b.box(i, 0.0, length / 2, width / 2, 0.28, height * 0.62, color)
        b.box(i, -0.1 * length, length * 0.27, width / 2 * 0.88, height * 0.62, height, glass, NEAR)
    else:
        b.box(i, 0.0, length / 2, width / 2, 0.0, height, color)


class SceneMesh:
    """The upright objects of a :class:`WorldObjects` as polygons in flat arrays (M objects, P polygons, V vertices).

    ``points`` (V + P, 6) is what a frame transforms: the polygons' vertices (x, y, z, a, b, 1) in
    the world, then one row per polygon (its normal, 0, 0 and minus its plane's offset, so that
    ``normal · camera - offset > 0`` when a face is seen; zeros for billboards).
    """

    def __init__(self, objects: WorldObjects, sun_dir: np.ndarray) -> None:
        o = objects
        self.token = next(_tokens)  #: identifies this mesh in the painters' caches
        self.version = 0  #: bumped by every :meth:`move`
        self.count = len(o)
        self.sun = np.asarray(sun_dir, float)
        self.shape = [SHAPE_OF_KIND[k] for k in o.kind.tolist()]
        self.size = np.array(o.size, float).reshape(-1, 3)
        b = _Builder()
        for i in range(self.count):
            _add_object(b, i, self.shape[i], self.size[i], o.color[i].astype(np.float64))
        self.n_verts = len(b.verts)
        self._local = np.array(b.verts, float).reshape(-1, 5)
        self._local_normal = np.array(b.normal, float).reshape(-1, 3)
        self._base_color = np.array(b.color, float).reshape(-1, 3)
        self.poly_obj = np.array(b.obj, np.int64)
        self.poly_first = np.array(b.first, np.int64)
        self.poly_nverts = np.array(b.nverts, np.int64)
        self.is_face = np.array(b.face, bool)
        self.lod = np.array(b.lod, np.int64)
        self._vert_obj = np.repeat(self.poly_obj, self.poly_nverts)
        counts = np.bincount(self.poly_obj, minlength=self.count)
        #: per object, its polygons' indices (in drawing order)
        self.polys_of = np.split(np.arange(len(self.poly_obj)), np.cumsum(counts)[:-1]) if self.count else []
        #: how far an object's farthest vertex is from its center (m; billboard offsets aside: they keep the depth)
        self.extent = np.zeros(self.count)
        np.maximum.at(self.extent, self._vert_obj, np.linalg.norm(self._local[:, :3], axis=1))
        #: culling: how far an object reaches sideways beyond its center (m)
        self.reach = self.size[:, 0] * 0.5 + self.size[:, 1] + 1.0
        self.points = np.zeros((self.n_verts + len(self.poly_obj), 6))
        self.points[: self.n_verts, 5] = 1.0
        self.anchors = np.zeros((self.count, 6))  #: x, y, 0, reach, 0, 1 (what culling transforms)
        self.anchors[:, 3], self.anchors[:, 5] = self.reach, 1.0
        self.move(o.xy, o.yaw)

    def move(self, xy: np.ndarray, yaw: np.ndarray) -> None:
        """Place the objects at these footprint centers (M, 2) and yaws (M,): world vertices, normals, sun shading."""
        self.xy = np.array(xy, float).reshape(-1, 2)
        self.yaw = np.array(yaw, float).reshape(-1)
        self.anchors[:, :2] = self.xy
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        lv, vo = self._local, self._vert_obj
        v = self.points[: self.n_verts]
        v[:, 0] = c[vo] * lv[:, 0] - s[vo] * lv[:, 1] + self.xy[vo, 0]
        v[:, 1] = s[vo] * lv[:, 0] + c[vo] * lv[:, 1] + self.xy[vo, 1]
        v[:, 2:5] = lv[:, 2:]
        ln, po = self._local_normal, self.poly_obj
        n = np.c_[c[po] * ln[:, 0] - s[po] * ln[:, 1], s[po] * ln[:, 0] + c[po] * ln[:, 1], ln[:, 2]]
        f = self.points[self.n_verts :]
        f[:, :3] = n
        f[:, 5] = -(n * v[self.poly_first, :3]).sum(axis=1)
        light = 0.55 + 0.45 * np.maximum(n @ self.sun, 0.0)
        self.color = np.where(self.is_face[:, None], np.minimum(self._base_color * light[:, None], 255), self._base_color)
        self.version += 1
