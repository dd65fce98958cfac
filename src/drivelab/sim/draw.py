"""Drawing upright objects into a camera frame: all of a frame's objects in a few array operations.

At ~10 visible objects a frame, what costs is the number of calls, not arithmetic. So per frame
and :class:`~drivelab.sim.scene.SceneMesh` the work is a handful of whole-array operations:

1. culling: one product of every object's anchor (x, y, 0, reach, 0, 1) with a 6x4 matrix gives
   four signed distances, all negative for an object in front, in range and inside the
   horizontal field of view (with its reach);
2. the visible objects' polygons, chosen once per *set* of visible objects (and which of them
   are near: the level of detail) and cached with their points;
3. projection: one product of those points with a 6x4 matrix gives homogeneous pixels x16 (the
   billboard offsets are two inputs of each point) and, for each box face, whether it is seen;
4. painter's order: objects far to near (one ``argsort``), each object's polygons in order.

What is left to Python is one ``cv2.fillConvexPoly`` per polygon. Colours are hazed towards the
fog in 16 levels of distance, cached per object and level. A scenario's obstacles also darken
the ground where they block the sun (:meth:`ObjectPainter.shadows`), before the haze.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import cv2
import numpy as np

from drivelab.sim.camera import Camera
from drivelab.sim.scene import ALWAYS, NEAR, SceneMesh
from drivelab.sim.shadows import darken_camera_frame, object_shadow

NEAR_M = 30.0  #: nearer objects are drawn in detail (a car's wheels and cabin, ...) and antialiased
NEAR_PLANE_M = 0.3  #: an object with a vertex nearer than this (or behind the camera) is not drawn
MIN_DEPTH_M = 0.5  #: objects whose center is nearer than this are culled
_CACHE_SIZE = 512  #: cached sets of visible objects (and hazed colours) per painter and mesh


class _Set:
    """What one set of visible objects draws (built on the first frame that sees it)."""

    __slots__ = ("rows", "n_verts", "vert_obj", "objects", "extent_m", "points", "version")

    def __init__(self, rows: np.ndarray, n_verts: int, vert_obj: np.ndarray, objects: list, extent_m: float) -> None:
        self.rows = rows  #: indices into ``mesh.points``: the polygons' vertices, then their face-test rows
        self.n_verts = n_verts  #: how many of ``rows`` are vertices
        self.vert_obj = vert_obj  #: (n_verts,) the position in the set of each vertex's object
        #: per object of the set: ([(vertex slice, face-test row or -1, polygon of the object)], line type, object)
        self.objects = objects
        self.extent_m = extent_m  #: the farthest any vertex is from its object's center (the near-plane test is needed nearer)
        self.points: np.ndarray | None = None  #: ``mesh.points[rows]`` at mesh version ``version``
        self.version = -1


class _Frame(NamedTuple):
    """One mesh's share of a frame."""

    dq: np.ndarray  #: per object of the set: min depth - depth (the culling's fourth distance)
    order: list  #: positions in the set, far to near
    levels: list  #: per object: its haze level's index (0: the most haze)
    pts: np.ndarray  #: (n_verts, 2) int32 pixels x16
    vis: list  #: per face test: seen
    mset: _Set
    mesh: SceneMesh
    colors: dict  #: the mesh's cache of hazed colours
    skip: set | None  #: positions of objects not drawn (a vertex at or behind the near plane)


class ObjectPainter:
    """Draws :class:`SceneMesh` objects for one camera; set-up once here, per frame in :meth:`draw`."""

    def __init__(self, camera: Camera, fog: np.ndarray, fog_start_m: float, max_view_m: float, object_view_m: float) -> None:
        self.camera = camera
        self.fog = np.asarray(fog, np.float32)
        a = camera.R_car_from_cam.T  # car frame -> camera frame
        pos = camera.position_car
        self._cam_car = pos.tolist()
        # points (car frame x, y, z, a, b, 1) -> camera frame, a and b (billboard offsets) to the camera's right and up
        cam = np.c_[a, (1.0, 0.0, 0.0), (0.0, -1.0, 0.0), -a @ pos]
        k = camera.K
        k16 = np.array([[k[0, 0] * 16, 0, k[0, 2] * 16], [0, k[1, 1] * 16, k[1, 2] * 16], [0, 0, 1]])
        # culling (anchor input a: the reach): x - t z - reach, -x - t z - reach, z - range, min depth - z; < 0 to draw
        t = (camera.width / 2) / camera.focal_px
        c = np.c_[a, np.zeros((3, 2)), -a @ pos]
        e3, e5 = np.eye(6)[3], np.eye(6)[5]
        cull = [c[0] - t * c[2] - e3, -c[0] - t * c[2] - e3, c[2] - object_view_m * e5, MIN_DEPTH_M * e5 - c[2]]
        #: rows 0-3 culling, 4-6 projection, 7 the face test (set each frame); times world -> car frame
        self._rows = np.r_[np.array(cull), k16 @ cam, np.zeros((1, 6))]
        self._world_to_car = np.eye(6)
        # haze level L (0..16) at depth d: the number of edges fog_start + L * (max_view - fog_start) / 16 <= d;
        # in the culling's fourth distance dq = MIN_DEPTH - d, searchsorted over these gives 16 - L
        edges = fog_start_m + (max_view_m - fog_start_m) / 16 * np.arange(1, 17)
        self._dq_edges = np.sort(MIN_DEPTH_M - edges)
        self._haze = [((16 - raw) / 16) ** 1.3 for raw in range(17)]
        self._dq_near = MIN_DEPTH_M - NEAR_M
        self._sets: dict[int, dict[bytes, _Set]] = {}
        self._colors: dict[tuple[int, int], dict[int, list]] = {}

    def draw(self, img: np.ndarray, x: float, y: float, yaw: float, meshes: list[SceneMesh]) -> None:
        """Draw the meshes' visible objects into ``img`` (the car at x, y, yaw), far to near (painter's algorithm)."""
        c, s = math.cos(yaw), math.sin(yaw)
        g = self._world_to_car
        g[0, 0], g[0, 1], g[1, 0], g[1, 1] = c, s, -s, c
        g[0, 5], g[1, 5] = -c * x - s * y, s * x - c * y
        m = self._rows @ g
        px, py, pz = self._cam_car
        m[7, 0], m[7, 1], m[7, 2], m[7, 5] = x + c * px - s * py, y + s * px + c * py, pz, 1.0  # n · camera - offset
        cull, proj = m[:4].T, m[4:].T
        frames = [f for f in (self._frame(mesh, cull, proj) for mesh in meshes) if f is not None]
        if len(self._sets) > len(meshes) + 2:  # forget the meshes of earlier scenarios
            live = {mesh.token for mesh in meshes}
            self._sets = {t: v for t, v in self._sets.items() if t in live}
            self._colors = {k: v for k, v in self._colors.items() if k[0] in live}
        if len(frames) == 1:
            self._paint(img, frames[0], frames[0].order)
        elif frames:  # static scenery and obstacles in one order: runs of objects of one mesh at a time
            merged = sorted((float(f.dq[j]), k, j) for k, f in enumerate(frames) for j in f.order)
            run: list[int] = []
            for n, (_, k, j) in enumerate(merged):
                run.append(j)
                if n + 1 == len(merged) or merged[n + 1][1] != k:
                    self._paint(img, frames[k], run)
                    run = []

    def _paint(self, img: np.ndarray, f: _Frame, order: list[int]) -> None:
        fill = cv2.fillConvexPoly
        objects, levels, colors, pts, vis, skip = f.mset.objects, f.levels, f.colors, f.pts, f.vis, f.skip
        for j in order:
            if skip and j in skip:
                continue
            polys, line, i = objects[j]
            key = i * 17 + levels[j]
            rgb = colors.get(key) or self._hazed(f, i, levels[j], key)
            for sl, ft, k in polys:
                if ft < 0 or vis[ft]:
                    fill(img, pts[sl], rgb[k], line, 4)

    def _frame(self, mesh: SceneMesh, cull: np.ndarray, proj: np.ndarray) -> _Frame | None:
        if not mesh.count:
            return None
        q = mesh.anchors @ cull
        idx = np.flatnonzero((q < 0).view(np.uint32) == 0x01010101)  # all four distances negative (four True bytes)
        if not len(idx):
            return None
        dq = q[idx, 3]
        near = dq > self._dq_near
        sets = self._sets.setdefault(mesh.token, {})
        key = idx.tobytes() + near.tobytes()
        mset = sets.get(key)
        if mset is None:
            if len(sets) >= _CACHE_SIZE:
                sets.clear()
            mset = sets[key] = self._build_set(mesh, idx, near.tolist())
        if mset.version != mesh.version:  # first seen, or the mesh moved
            mset.points, mset.version = mesh.points[mset.rows], mesh.version
        p = mset.points @ proj
        n = mset.n_verts
        w = p[:n, 2:3]
        order = dq.argsort(kind="stable").tolist()
        skip = None
        if MIN_DEPTH_M - dq[order[-1]] < mset.extent_m + NEAR_PLANE_M and w.min() < NEAR_PLANE_M:
            skip = set(mset.vert_obj[w[:, 0] < NEAR_PLANE_M].tolist())  # no clipping: the whole object goes
            w = np.maximum(w, NEAR_PLANE_M)
        colors = self._colors.get((mesh.token, mesh.version))
        if colors is None:  # new, or the mesh moved (its faces' shading changed)
            self._colors = {k: v for k, v in self._colors.items() if k[0] != mesh.token}
            colors = self._colors[(mesh.token, mesh.version)] = {}
        levels = np.searchsorted(self._dq_edges, dq).tolist()
        return _Frame(dq, order, levels, (p[:n, :2] / w).astype(np.int32), (p[n:, 3] > 0).tolist(), mset, mesh, colors, skip)

    def _build_set(self, mesh: SceneMesh, idx: np.ndarray, near: list[bool]) -> _Set:
        verts: list[np.ndarray] = []
        faces: list[int] = []
        objects = []
        n = 0
        for i, is_near in zip(idx.tolist(), near, strict=True):
            polys = []
            for k, poly in enumerate(mesh.polys_of[i].tolist()):
                lod = mesh.lod[poly]
                if lod != ALWAYS and (lod == NEAR) != is_near:
                    continue
                first, nv = int(mesh.poly_first[poly]), int(mesh.poly_nverts[poly])
                verts.append(np.arange(first, first + nv))
                ft = -1
                if mesh.is_face[poly]:
                    ft = len(faces)
                    faces.append(mesh.n_verts + poly)
                polys.append((slice(n, n + nv), ft, k))
                n += nv
            objects.append((polys, cv2.LINE_AA if is_near else cv2.LINE_8, i))
        rows = np.concatenate(verts + [np.array(faces, np.int64)])
        vert_obj = np.repeat(np.arange(len(idx)), [sum(s.stop - s.start for s, _, _ in o[0]) for o in objects])
        return _Set(rows, n, vert_obj, objects, float(mesh.extent[idx].max()))

    def _hazed(self, f: _Frame, i: int, raw_level: int, key: int) -> list:
        """Object i's polygon colours (all its polygons, as cv2 wants them), hazed to a level."""
        mesh_colors = f.colors
        if len(mesh_colors) >= _CACHE_SIZE:
            mesh_colors.clear()
        a = self._haze[raw_level]
        mesh = f.mesh
        rgb = (mesh.color[mesh.polys_of[i]] * (1 - a) + self.fog * a).astype(np.int32).tolist()
        mesh_colors[key] = rgb
        return rgb

    def shadows(self, img: np.ndarray, x: float, y: float, yaw: float, mesh: SceneMesh, first_row: int) -> None:
        """Darken the ground where the mesh's objects (a scenario's obstacles) block the sun."""
        c, s = math.cos(yaw), math.sin(yaw)
        rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        r = (rot @ self.camera.R_car_from_cam).T
        cam = np.array([x, y, 0.0]) + rot @ self.camera.position_car
        depth = (np.c_[mesh.xy, np.zeros(mesh.count)] - cam) @ r[2]
        # not of an object straddling the camera's plane: it is not drawn (no clipping), its shadow neither
        straddles = np.abs(depth) < mesh.extent + NEAR_PLANE_M
        outlines = []
        for i in np.flatnonzero((depth > -30.0) & (depth < 200.0) & ~straddles).tolist():
            outlines += object_shadow(mesh.shape[i], mesh.xy[i], mesh.size[i], mesh.sun)
        if outlines:
            darken_camera_frame(img, outlines, r, cam, self.camera.K, first_row)
