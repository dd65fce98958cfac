"""Rendering: driver's-eye camera frames and top-down views of a :class:`World`.

A camera frame is assembled from precomputed pieces, never a per-pixel Python loop:
- ground: rows below the horizon are a perspective warp of the top-down texture (one
  ``cv2.warpPerspective`` per band of rows; farther bands read coarser mip levels so that
  distant grass does not shimmer), faded into haze towards the horizon;
- sky: a remap of the 360° panorama, shifted by the car's yaw;
- upright objects: shaded boxes and sprites drawn far to near (painter's algorithm).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import cv2
import numpy as np

from drivelab.sim.camera import Camera
from drivelab.sim.objects import KIND_NAMES, OBJECT_KINDS
from drivelab.sim.world import World, WorldObjects

_SHAPE_OF_KIND = [OBJECT_KINDS[k].shape for k in KIND_NAMES]  # kind index -> shape
_SPRITES = ("tree", "pole", "cone")  # drawn as upright sprites; the rest ("car", "box") as shaded boxes


class _Projected(NamedTuple):
    """One frame's projection of a mesh's visible objects (vertex and face indices relative to the selection)."""

    uv16: list  #: pixel coordinates x16, per selected vertex
    depth: list  #: camera-frame depth (m), per selected vertex
    pts: np.ndarray  #: uv16 as int32 (what cv2 wants)
    face_visible: list  #: per selected face: seen from the camera
    first: dict[int, tuple[int, int]]  #: object index -> (its first selected vertex, its first selected face)


def _affine(x: float, y: float, yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, x], [s, c, y], [0.0, 0.0, 1.0]])


class CameraRenderer:
    """Renders one camera of a world; set-up work is done once here, per-frame work in :meth:`render`."""

    def __init__(self, camera: Camera, world: World, mesh: SceneMesh | None = None) -> None:
        self.camera, self.world = camera, world
        cfg = world.config
        w, h = camera.width, camera.height
        self.fog = world.fog_color
        self._fog_u8 = np.round(self.fog).astype(np.uint8)
        rows = np.arange(h)
        sky_end = int(np.clip(math.floor(camera.horizon_row) + 1, 0, h))  # rows whose centers are above the horizon
        self.sky_rows = sky_end
        dist = np.full(h, np.inf)
        if sky_end < h:
            dist[sky_end:] = camera.ground_distance_of_row(rows[sky_end:].astype(float))
        dist[~np.isfinite(dist) | (dist <= 0)] = np.inf
        ground = dist <= cfg.max_view_m
        self.ground_start = int(np.argmax(ground)) if ground.any() else h
        # mip level per row from the pixel footprint on the ground (geometric mean of both axes)
        g = rows[self.ground_start :]
        d0 = camera.ground_distance_of_row(g - 0.5)
        d1 = camera.ground_distance_of_row(g + 0.5)
        fv = np.abs(np.where(np.isfinite(d0), d0, cfg.max_view_m * 2) - d1)
        fh = np.hypot(dist[g], camera.config.height_m) / camera.focal_px
        level = np.floor(np.log2(np.maximum(np.sqrt(fv * fh) / world.m_per_px, 1.0))).astype(int)
        level = np.clip(level, 0, len(world.textures) - 1)
        bands: list[list[int]] = []  # [first row, end row, mip level], far to near
        for r, lv in zip(g, level, strict=False):
            if bands and bands[-1][2] == lv:
                bands[-1][1] = r + 1
            else:
                bands.append([r, r + 1, int(lv)])
        while len(bands) > 1 and bands[1][1] - bands[1][0] < 3:  # fold bands of 1-2 rows into the coarser one above
            bands[0][1] = bands[1][1]
            del bands[1]
        self.bands = [(a, b, lv) for a, b, lv in bands]
        self._row_shift = [np.array([[1.0, 0, 0], [0, 1.0, r0], [0, 0, 1.0]]) for r0, _, _ in self.bands]
        fog_start = 0.3 * cfg.max_view_m
        alpha = np.clip((dist[g] - fog_start) / (cfg.max_view_m - fog_start), 0.0, 1.0) ** 1.3
        hazy = np.nonzero(alpha > 1 / 256)[0]
        self.fog_end = self.ground_start + (int(hazy.max()) + 1 if len(hazy) else 0)
        a = alpha[: self.fog_end - self.ground_start]
        self._fog_keep = np.round((1 - a) * 256).astype(np.uint16)[:, None, None]
        self._fog_add = (np.round(a * 256)[:, None, None] * self.fog[None, None, :]).astype(np.uint16)
        # sky: panorama lookup by azimuth (relative to the car's yaw) and elevation
        if sky_end > 0:
            uu, vv = np.meshgrid(np.arange(w, dtype=float), np.arange(sky_end, dtype=float))
            d = camera.rays_car(uu.ravel(), vv.ravel())
            az = np.arctan2(d[:, 1], d[:, 0])
            el = np.arctan2(d[:, 2], np.hypot(d[:, 0], d[:, 1]))
            hp, wp = world.panorama.shape[:2]
            self._px_per_rad = wp / (2 * math.pi)
            self._sky_x = (az * self._px_per_rad).reshape(sky_end, w).astype(np.float32)
            my = (1 - np.clip(el, 0, world.panorama_max_elevation_rad) / world.panorama_max_elevation_rad) * (hp - 1)
            self._sky_y = my.reshape(sky_end, w).astype(np.float32)
            self._sky_buf = np.empty_like(self._sky_x)
        # ground: world -> texture pixel affine for each mip level
        x0, y_top = world.origin_xy
        self._tex_from_world = []
        for lv in range(len(world.textures)):
            res = world.m_per_px * 2**lv
            self._tex_from_world.append(np.array([[1 / res, 0, -x0 / res], [0, -1 / res, y_top / res], [0, 0, 1]]))
        self._grass = tuple(int(c) for c in world.textures[-1].reshape(-1, 3).mean(axis=0))
        self._tan_half_hfov = (w / 2) / camera.focal_px
        self._fog_start = 0.3 * cfg.max_view_m
        self._hazed: dict[tuple[int, int], list] = {}
        self.mesh = mesh if mesh is not None else SceneMesh(world.objects, world.sun_dir)

    def render(self, x: float, y: float, yaw: float, out: np.ndarray | None = None, dynamic: SceneMesh | None = None) -> np.ndarray:
        """The frame with the car at (x, y, yaw); ``dynamic``: a scenario's obstacles, drawn with the static objects."""
        cam, world = self.camera, self.world
        h, w = cam.height, cam.width
        img = out if out is not None else np.empty((h, w, 3), np.uint8)
        if self.sky_rows:
            np.add(self._sky_x, (yaw % (2 * math.pi)) * self._px_per_rad, out=self._sky_buf)
            cv2.remap(world.panorama, self._sky_buf, self._sky_y, cv2.INTER_NEAREST, dst=img[: self.sky_rows], borderMode=cv2.BORDER_WRAP)
        if self.ground_start > self.sky_rows:
            img[self.sky_rows : self.ground_start] = self._fog_u8
        pose = _affine(x, y, yaw) @ cam.H_ground_from_img
        for (r0, r1, lv), shift in zip(self.bands, self._row_shift, strict=False):
            m = self._tex_from_world[lv] @ pose @ shift
            cv2.warpPerspective(
                world.textures[lv],
                m,
                (w, r1 - r0),
                dst=img[r0:r1],
                flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                borderMode=cv2.BORDER_CONSTANT,
                borderValue=self._grass,
            )
        if self.fog_end > self.ground_start:
            band = img[self.ground_start : self.fog_end]
            band[:] = ((band * self._fog_keep + self._fog_add) >> 8).astype(np.uint8)
        meshes = [m for m in (self.mesh, dynamic) if m is not None and m.count]
        if meshes:
            self._draw_objects(img, x, y, yaw, meshes)
        return img

    # --- upright objects ---------------------------------------------------------------------
    def _draw_objects(self, img: np.ndarray, x: float, y: float, yaw: float, meshes: list[SceneMesh]) -> None:
        cam = self.camera
        c, s = math.cos(yaw), math.sin(yaw)
        rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        r_cam_from_world = (rot @ cam.R_car_from_cam).T
        cam_world = np.array([x, y, 0.0]) + rot @ cam.position_car
        # visible objects of every mesh, drawn far to near together (painter's algorithm)
        items: list[tuple[float, int, int]] = []
        for m, mesh in enumerate(meshes):
            pa = (mesh.anchor_xyz - cam_world) @ r_cam_from_world.T
            obj_depth, lateral = pa[:, 2], pa[:, 0]
            # cull: in front, within range, inside the horizontal field of view (with the object's reach)
            vis = (obj_depth > 0.5) & (obj_depth < self.world.config.object_view_m)
            vis &= np.abs(lateral) < obj_depth * self._tan_half_hfov + mesh.reach
            idx = np.nonzero(vis)[0]
            items += zip(obj_depth[idx].tolist(), [m] * len(idx), idx.tolist(), strict=False)
        if not items:
            return
        items.sort(key=lambda t: -t[0])
        projected: list[_Projected | None] = []
        for m, mesh in enumerate(meshes):
            mine = [(d, i) for d, mm, i in items if mm == m]
            if not mine:
                projected.append(None)
                continue
            # project only the visible objects' vertices; faces likewise
            sel = [i for _, i in mine]
            vsel = np.concatenate([mesh.vert_idx[i] for i in sel])
            fsel = np.concatenate([mesh.face_idx[i] for i in sel])
            p = (mesh.verts[vsel] - cam_world) @ r_cam_from_world.T
            depth = p[:, 2]
            k = cam.K
            # fixed-point pixels (x16); near-plane objects are skipped, so no clipping is needed
            uv16 = p[:, :2] / np.maximum(depth, 1e-3)[:, None] * (k[0, 0] * 16, k[1, 1] * 16) + (k[0, 2] * 16, k[1, 2] * 16)
            face_vis = (mesh.face_normal[fsel] @ cam_world > mesh.face_offset[fsel]).tolist()
            uvl, dl, pts = uv16.tolist(), depth.tolist(), uv16.astype(np.int32)
            first: dict[int, tuple[int, int]] = {}
            v0 = f0 = 0
            for i in sel:
                first[i] = (v0, f0)
                v0 += mesh.n_verts[i]
                f0 += mesh.n_faces[i]
            projected.append(_Projected(uvl, dl, pts, face_vis, first))
        for od, m, i in items:
            self._draw_one(img, meshes[m], projected[m], i, od, cache=meshes[m] is self.mesh)  # type: ignore[arg-type]

    def _draw_one(self, img: np.ndarray, mesh: SceneMesh, proj: _Projected, i: int, od: float, cache: bool) -> None:
        uvl, dl, pts, face_vis = proj.uv16, proj.depth, proj.pts, proj.face_visible
        v0, f0 = proj.first[i]
        nv, nf = mesh.n_verts[i], mesh.n_faces[i]
        if min(dl[v0 : v0 + nv]) < 0.3:  # a vertex behind the near plane: skip the object
            return
        shape = mesh.shape[i]
        near = od < 30.0  # far objects are small: fewer details, no antialiasing
        aa = cv2.LINE_AA if near else cv2.LINE_8
        fog_start = self._fog_start
        if od > fog_start:  # this object's face colours, hazed with distance (16 levels, cached for the static world)
            level = min(int((od - fog_start) / (self.world.config.max_view_m - fog_start) * 16), 16)
            colors = self._hazed.get((i, level)) if cache else None
            if colors is None:
                a = (level / 16) ** 1.3
                colors = (mesh.face_color[mesh.face_range[i][0] : mesh.face_range[i][1]] * (1 - a) + self.fog * a).astype(np.int32).tolist()
                if cache:
                    self._hazed[(i, level)] = colors
        else:
            colors = mesh.colors[i]
        focal = self.camera.focal_px
        if shape in _SPRITES:
            (bu, bv), (tu, tv) = uvl[v0], uvl[v0 + 1]
            hp = focal * mesh.half_width[i] / dl[v0] * 16
            if shape == "cone":
                tri = np.array([[bu - hp, bv], [bu + hp, bv], [tu, tv]], np.int32)
                cv2.fillConvexPoly(img, tri, colors[0], aa, shift=4)
                band = np.array(
                    [
                        [bu - 0.65 * hp, bv + (tv - bv) * 0.35],
                        [bu + 0.65 * hp, bv + (tv - bv) * 0.35],
                        [bu + 0.45 * hp, bv + (tv - bv) * 0.55],
                        [bu - 0.45 * hp, bv + (tv - bv) * 0.55],
                    ],
                    np.int32,
                )
                cv2.fillConvexPoly(img, band, colors[1], aa, shift=4)
                return
            quad = np.array([[bu - hp, bv], [bu + hp, bv], [tu + hp, tv], [tu - hp, tv]], np.int32)
            cv2.fillConvexPoly(img, quad, colors[0], aa, shift=4)
            if shape == "tree":
                rad = focal * mesh.radius[i] / dl[v0 + 1] * 16
                cv2.circle(img, (int(tu), int(tv)), max(int(rad), 1), colors[1], -1, aa, shift=4)
                if near:
                    cv2.circle(img, (int(tu - 0.2 * rad), int(tv - 0.25 * rad)), max(int(rad * 0.62), 1), colors[2], -1, aa, shift=4)
            else:  # pole: arm over the road and the lamp head
                d2 = dl[v0 + 2]
                tip = (int(uvl[v0 + 2][0]), int(uvl[v0 + 2][1]))
                if near:
                    cv2.line(img, (int(tu), int(tv)), tip, colors[0], max(int(focal * 0.12 / d2), 1), aa, shift=4)
                cv2.circle(img, tip, max(int(focal * 0.18 / d2 * 16), 8), colors[1], -1, aa, shift=4)
            return
        local = mesh.face_local[i]
        # far cars: the body box alone (faces 5..9), without wheels and cabin
        for f in range(nf) if near or nf == 5 else range(5, 10):
            if face_vis[f0 + f]:
                cv2.fillConvexPoly(img, pts[v0 + local[f]], colors[f], aa, shift=4)


class SceneMesh:
    """World-static geometry of all upright objects, flattened for vectorised projection.

    Box-shaped objects (cars, walls, boxes) are lists of quads with fixed normals and
    sun-shaded colours; trees, lamps and cones are sprites anchored at a few vertices.
    """

    def __init__(self, objects: WorldObjects, sun_dir: np.ndarray) -> None:
        o = objects
        self.count = len(o)
        verts: list[np.ndarray] = []
        faces: list[list[int]] = []
        face_obj: list[int] = []
        normals: list[np.ndarray] = []
        centers: list[np.ndarray] = []
        fcolors: list[np.ndarray] = []
        self.vert_start = np.zeros(len(o), np.int64)
        self.face_range: list[tuple[int, int]] = []
        self.half_width = np.zeros(len(o))
        self.radius = np.zeros(len(o))
        self.shape = [_SHAPE_OF_KIND[k] for k in o.kind.tolist()]
        sun = sun_dir

        def shade(color: np.ndarray, n: np.ndarray) -> np.ndarray:
            return np.minimum(color * (0.55 + 0.45 * max(float(n @ sun), 0.0)), 255)

        def box(i: int, xy: np.ndarray, yaw: float, hl: float, hw: float, z0: float, z1: float, color: np.ndarray) -> None:
            c, s = math.cos(yaw), math.sin(yaw)
            ex, ey = np.array([c, s, 0.0]), np.array([-s, c, 0.0])
            ctr = np.array([xy[0], xy[1], 0.0])
            base = len(verts)
            for z in (z0, z1):
                for sx, sy in ((1, 1), (1, -1), (-1, -1), (-1, 1)):
                    verts.append(ctr + ex * sx * hl + ey * sy * hw + (0, 0, z))
            zc = (z0 + z1) / 2
            for quad, n, fc in (
                ((0, 1, 5, 4), ex, ctr + ex * hl),
                ((2, 3, 7, 6), -ex, ctr - ex * hl),
                ((3, 0, 4, 7), ey, ctr + ey * hw),
                ((1, 2, 6, 5), -ey, ctr - ey * hw),
                ((4, 5, 6, 7), np.array([0.0, 0, 1]), ctr + (0, 0, z1 - zc)),
            ):
                faces.append([base + q for q in quad])
                face_obj.append(i)
                normals.append(n)
                centers.append(fc + (0, 0, zc))
                fcolors.append(shade(color, n))

        def flat(i: int, color: np.ndarray) -> None:  # a sprite colour slot (no facing test)
            faces.append([0, 0, 0, 0])
            face_obj.append(i)
            normals.append(np.zeros(3))
            centers.append(np.full(3, -1e9))
            fcolors.append(color)

        for i in range(len(o)):
            self.vert_start[i] = len(verts)
            f_start = len(faces)
            shape, xy, yaw, (length, width, height) = self.shape[i], o.xy[i], o.yaw[i], o.size[i]
            color = o.color[i].astype(np.float64)
            if shape == "tree":
                r = width
                verts += [np.array([xy[0], xy[1], 0.0]), np.array([xy[0], xy[1], height - r])]
                self.half_width[i], self.radius[i] = 0.18, r
                flat(i, np.array([95.0, 70, 45]))
                flat(i, color * 0.75)
                flat(i, np.minimum(color * 1.15, 255))
            elif shape == "pole":
                tip = xy + np.array([math.cos(yaw), math.sin(yaw)]) * 1.6
                verts += [np.array([xy[0], xy[1], 0.0]), np.array([xy[0], xy[1], height]), np.array([tip[0], tip[1], height])]
                self.half_width[i] = 0.08
                flat(i, color)
                flat(i, np.array([250.0, 245, 210]))
            elif shape == "cone":
                verts += [np.array([xy[0], xy[1], 0.0]), np.array([xy[0], xy[1], height])]
                self.half_width[i] = length / 2
                flat(i, color)
                flat(i, np.array([240.0, 240, 240]))
            elif shape == "car":
                dark = np.array([25.0, 25, 28])
                glass = color * 0.35 + np.array([60.0, 70, 85]) * 0.65
                box(i, xy, yaw, length / 2 * 0.92, width / 2 * 0.9, 0.0, 0.3, dark)
                box(i, xy, yaw, length / 2, width / 2, 0.28, height * 0.62, color)
                cab = xy + np.array([math.cos(yaw), math.sin(yaw)]) * (-0.1 * length)
                box(i, cab, yaw, length * 0.27, width / 2 * 0.88, height * 0.62, height, glass)
            else:
                box(i, xy, yaw, length / 2, width / 2, 0.0, height, color)
            self.face_range.append((f_start, len(faces)))
        self.verts = np.array(verts, float).reshape(-1, 3)
        self.faces = np.array(faces, np.int64).reshape(-1, 4)
        self.face_obj = np.array(face_obj, np.int64)
        self.face_normal = np.array(normals, float).reshape(-1, 3)
        self.face_center = np.array(centers, float).reshape(-1, 3)
        self.face_color = np.array(fcolors, float).reshape(-1, 3)
        self.reach = o.size[:, 0] * 0.5 + o.size[:, 1] + 1.0 if len(o) else np.zeros(0)
        self.anchor_xyz = np.c_[o.xy, np.zeros(len(o))] if len(o) else np.zeros((0, 3))
        ends = np.append(self.vert_start[1:], len(self.verts)) if len(o) else np.zeros(0, np.int64)
        self.vert_idx = [np.arange(a, b) for a, b in zip(self.vert_start, ends, strict=False)]
        self.face_idx = [np.arange(a, b) for a, b in self.face_range]
        self.n_verts = [len(v) for v in self.vert_idx]
        self.n_faces = [len(f) for f in self.face_idx]
        #: per object, its faces' sun-shaded colours as plain int lists (what cv2 wants)
        self.colors = [self.face_color[a:b].astype(np.int32).tolist() for a, b in self.face_range]
        #: a face is seen from a camera at c when normal · c > offset
        self.face_offset = (self.face_normal * self.face_center).sum(axis=1)
        #: per object, its faces' vertex indices relative to the object's first vertex
        self.face_local = [self.faces[a:b] - sv for (a, b), sv in zip(self.face_range, self.vert_start, strict=False)]
        self.half_width = self.half_width.tolist()
        self.radius = self.radius.tolist()


class TopDownRenderer:
    """Heading-up view of the world around the car, for videos and the human render mode."""

    def __init__(self, world: World, size_px: int = 320, span_m: float = 60.0) -> None:
        self.world, self.size, self.span = world, size_px, span_m
        out_res = span_m / size_px
        self.level = int(np.clip(np.floor(np.log2(max(out_res / world.m_per_px, 1.0))), 0, len(world.textures) - 1))
        res = world.m_per_px * 2**self.level
        x0, y_top = world.origin_xy
        self._tex_from_world = np.array([[1 / res, 0, -x0 / res], [0, -1 / res, y_top / res], [0, 0, 1]])
        self.out_res = out_res

    def render(
        self,
        x: float,
        y: float,
        yaw: float,
        car_size_m: tuple[float, float] = (4.5, 1.8),
        trail_xy: np.ndarray | None = None,
        dynamic: WorldObjects | None = None,
    ) -> np.ndarray:
        n, r = self.size, self.out_res
        # output pixel -> world: car at the center, its heading pointing up
        a = yaw - math.pi / 2
        world_from_out = _affine(x, y, a) @ np.array([[r, 0, -r * (n - 1) / 2], [0, -r, r * (n - 1) / 2], [0, 0, 1]])
        m = (self._tex_from_world @ world_from_out)[:2]
        img = cv2.warpAffine(
            self.world.textures[self.level], m, (n, n), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_REPLICATE
        )
        out_from_world = np.linalg.inv(world_from_out)

        def to_px(pts: np.ndarray) -> np.ndarray:
            p = np.c_[pts, np.ones(len(pts))] @ out_from_world.T
            return np.round(p[:, :2] * 16).astype(np.int32)

        for o in (self.world.objects, dynamic):
            if o is None or not len(o):
                continue
            near = np.nonzero(np.hypot(o.xy[:, 0] - x, o.xy[:, 1] - y) < self.span)[0]
            for i in near:
                if _SHAPE_OF_KIND[o.kind[i]] == "tree":
                    c = to_px(o.xy[i : i + 1])[0]
                    cv2.circle(
                        img,
                        tuple(int(v) for v in c),
                        int(o.size[i, 1] / r * 16),
                        tuple(int(v) for v in o.color[i]),
                        -1,
                        cv2.LINE_AA,
                        shift=4,
                    )
                else:
                    hl, hw = max(o.size[i, 0] / 2, 0.25), max(o.size[i, 1] / 2, 0.25)
                    cv2.fillConvexPoly(
                        img, to_px(_rect(o.xy[i], o.yaw[i], hl, hw)), tuple(int(v) for v in o.color[i]), cv2.LINE_AA, shift=4
                    )
        if trail_xy is not None and len(trail_xy) > 1:
            cv2.polylines(img, [to_px(np.asarray(trail_xy))], False, (255, 60, 200), 1, cv2.LINE_AA, shift=4)
        body = to_px(_rect((x, y), yaw, car_size_m[0] / 2, car_size_m[1] / 2))
        cv2.fillConvexPoly(img, body, (250, 210, 30), cv2.LINE_AA, shift=4)
        nose = to_px(
            _rect((x + math.cos(yaw) * car_size_m[0] * 0.35, y + math.sin(yaw) * car_size_m[0] * 0.35), yaw, 0.25, car_size_m[1] / 2)
        )
        cv2.fillConvexPoly(img, nose, (40, 40, 40), cv2.LINE_AA, shift=4)
        return img


def _rect(xy: tuple[float, float] | np.ndarray, yaw: float, hl: float, hw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    ex, ey = np.array([c, s]), np.array([-s, c])
    p = np.asarray(xy, float)
    return np.array([p + ex * hl + ey * hw, p + ex * hl - ey * hw, p - ex * hl - ey * hw, p - ex * hl + ey * hw])


def track_minimap(world: World, size_px: int = 120, margin_px: int = 6) -> tuple[np.ndarray, np.ndarray]:
    """A small whole-track map and the 2x3 affine from world metres to its pixels."""
    tr = world.track
    lo, hi = tr.xy.min(axis=0), tr.xy.max(axis=0)
    scale = (size_px - 2 * margin_px) / max(hi - lo)
    a = np.array([[scale, 0, margin_px - lo[0] * scale], [0, -scale, size_px - margin_px + lo[1] * scale]])
    img = np.full((size_px, size_px, 3), 30, np.uint8)
    pts = np.round((np.c_[tr.xy, np.ones(tr.n)] @ a.T) * 16).astype(np.int32)
    cv2.polylines(img, [pts], True, (200, 200, 200), 2, cv2.LINE_AA, shift=4)
    return img, a
