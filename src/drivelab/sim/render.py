"""Rendering: driver's-eye camera frames and top-down views of a :class:`World`.

A camera frame is assembled from precomputed pieces, never a per-pixel Python loop:
- ground: rows below the horizon are a perspective warp of the top-down texture (one
  ``cv2.warpPerspective`` per band of rows; farther bands read coarser mip levels so that
  distant grass does not shimmer), faded into haze towards the horizon;
- sky: a remap of the 360° panorama, shifted by the car's yaw;
- upright objects: shaded boxes and sprites drawn far to near (painter's algorithm), all of a
  frame's at once (:mod:`drivelab.sim.draw`); a scenario's obstacles darken the ground under
  them first when the world has shadows (the static world's are in its texture).
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from drivelab.sim.camera import Camera
from drivelab.sim.draw import ObjectPainter
from drivelab.sim.scene import SHAPE_OF_KIND, SceneMesh
from drivelab.sim.shadows import darken_topdown, object_shadow
from drivelab.sim.world import World, WorldObjects

__all__ = ["CameraRenderer", "SceneMesh", "TopDownRenderer", "track_minimap"]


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
        self.mesh = mesh if mesh is not None else SceneMesh(world.objects, world.sun_dir)
        self.painter = ObjectPainter(camera, self.fog, fog_start, cfg.max_view_m, cfg.object_view_m)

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
        if dynamic is not None and dynamic.count and world.config.shadows:  # the static world's are in the texture
            self.painter.shadows(img, x, y, yaw, dynamic, self.ground_start)
        if self.fog_end > self.ground_start:
            band = img[self.ground_start : self.fog_end]
            band[:] = ((band * self._fog_keep + self._fog_add) >> 8).astype(np.uint8)
        meshes = [m for m in (self.mesh, dynamic) if m is not None and m.count]
        if meshes:
            self.painter.draw(img, x, y, yaw, meshes)
        return img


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

        if dynamic is not None and len(dynamic) and self.world.config.shadows:  # the static world's are in the texture
            near = np.flatnonzero(np.hypot(dynamic.xy[:, 0] - x, dynamic.xy[:, 1] - y) < self.span)
            outlines = [
                p for i in near for p in object_shadow(SHAPE_OF_KIND[dynamic.kind[i]], dynamic.xy[i], dynamic.size[i], self.world.sun_dir)
            ]
            darken_topdown(img, outlines, to_px)
        for o in (self.world.objects, dynamic):
            if o is None or not len(o):
                continue
            near = np.nonzero(np.hypot(o.xy[:, 0] - x, o.xy[:, 1] - y) < self.span)[0]
            for i in near:
                if SHAPE_OF_KIND[o.kind[i]] == "tree":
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


def track_minimap(
    world: World, size_px: int = 120, margin_px: int = 6, route_xy: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """A small map of the whole loop or town (``route_xy``: a route drawn over it) and the 2x3 affine from world metres
    to its pixels."""
    roads = world.roads
    lo = np.min([r.xy.min(axis=0) for r in roads], axis=0)
    hi = np.max([r.xy.max(axis=0) for r in roads], axis=0)
    scale = (size_px - 2 * margin_px) / max(hi - lo)
    a = np.array([[scale, 0, margin_px - lo[0] * scale], [0, -scale, size_px - margin_px + lo[1] * scale]])
    img = np.full((size_px, size_px, 3), 30, np.uint8)

    def px(xy: np.ndarray) -> np.ndarray:
        return np.round((np.c_[xy, np.ones(len(xy))] @ a.T) * 16).astype(np.int32)

    for r in roads:
        cv2.polylines(img, [px(r.xy)], r.closed, (200, 200, 200), 2, cv2.LINE_AA, shift=4)
    if world.town is not None:
        for j in world.town.junctions.values():
            cv2.fillPoly(img, [px(j.polygon)], (200, 200, 200), cv2.LINE_AA, shift=4)
    if route_xy is not None and len(route_xy) > 1:
        cv2.polylines(img, [px(route_xy)], False, (60, 160, 255), 2, cv2.LINE_AA, shift=4)
        g = px(route_xy[-1:])[0] / 16
        cv2.circle(img, (int(g[0]), int(g[1])), 4, (60, 220, 90), -1, cv2.LINE_AA)
    return img, a
