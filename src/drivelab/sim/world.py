"""The world around a track: a top-down ground texture, a sky panorama and upright objects.

Everything here is generated once per track (and appearance seed) and is read-only while
driving. Images are RGB uint8. The texture maps world (x, y) to pixels by
``col = (x - x0) / m_per_px`` and ``row = (y_top - y) / m_per_px`` (pixel centers at integers).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from drivelab import _validate as v
from drivelab.sim.objects import KIND_NAMES, OBJECT_KINDS, kind_index
from drivelab.sim.shadows import band_half_width, band_outline, sun_away
from drivelab.sim.track import Track


@dataclass(frozen=True)
class WorldConfig:
    """Scenery and appearance (static, cached per track). Visual variations are off by default, seeded when on.

    What stands on the road is not part of the world: see :mod:`drivelab.sim.scenario`.
    """

    scenery: bool = True
    scenery_spacing_m: float = 14.0  #: mean distance between roadside objects, per side
    shadows: bool = False  #: objects cast long shadows across the road
    vary_lighting: bool = False  #: random brightness and sun direction
    vary_palette: bool = False  #: random road, grass and sky colours
    texture_m_per_px: float = 0.08
    max_view_m: float = 200.0  #: ground beyond this distance is hidden in haze
    object_view_m: float = 90.0  #: upright objects farther than this are not drawn
    appearance_seed: int | None = None  #: None: derived from the track seed

    def __post_init__(self) -> None:
        o = "WorldConfig"
        v.positive(o, "scenery_spacing_m", self.scenery_spacing_m)
        v.in_range(o, "texture_m_per_px", self.texture_m_per_px, 0.02, 1.0)
        v.in_range(o, "max_view_m", self.max_view_m, 10.0, 2000.0)
        v.in_range(o, "object_view_m", self.object_view_m, 1.0, 2000.0)


@dataclass(frozen=True)
class Palette:
    asphalt: tuple[int, int, int] = (92, 92, 96)
    line: tuple[int, int, int] = (236, 236, 228)
    center_line: tuple[int, int, int] = (232, 200, 70)
    shoulder: tuple[int, int, int] = (150, 135, 110)
    grass: tuple[int, int, int] = (78, 122, 58)
    sky_zenith: tuple[int, int, int] = (70, 120, 200)
    haze: tuple[int, int, int] = (190, 205, 215)
    hills_far: tuple[int, int, int] = (120, 140, 150)
    hills_near: tuple[int, int, int] = (70, 100, 70)


#: the ground texture's largest side in pixels (its resolution coarsens beyond): at the cap the texture and its mip
#: pyramid hold ~580 MB, ~2 GB while building
MAX_TEXTURE_PX = 12_000

_PALETTES = (
    Palette(),
    Palette(asphalt=(70, 70, 74), grass=(104, 128, 60), shoulder=(160, 140, 100)),  # dark road, dry grass
    Palette(asphalt=(120, 118, 112), grass=(60, 105, 52), haze=(200, 200, 200), sky_zenith=(120, 140, 170)),  # overcast
    Palette(
        asphalt=(105, 95, 88),
        grass=(180, 160, 110),
        shoulder=(196, 170, 120),
        hills_near=(150, 120, 80),
        hills_far=(170, 150, 130),
        haze=(220, 205, 180),
    ),  # desert
    Palette(asphalt=(85, 88, 95), grass=(50, 90, 60), hills_near=(40, 70, 50), sky_zenith=(50, 90, 170)),  # forest
)


@dataclass
class WorldObjects:
    """Upright objects as arrays of length M (so that culling is vectorised)."""

    kind: np.ndarray  #: (M,) indices into :data:`drivelab.sim.objects.KIND_NAMES`
    xy: np.ndarray  #: (M, 2) footprint center, world metres
    yaw: np.ndarray  #: (M,) radians
    size: np.ndarray  #: (M, 3) length, width, height in metres (trees: canopy radius in width)
    color: np.ndarray  #: (M, 3) RGB
    obstacle: np.ndarray  #: (M,) bool: placed on the road (a scenario's obstacle)

    @classmethod
    def empty(cls) -> WorldObjects:
        return cls(np.zeros(0, np.int64), np.zeros((0, 2)), np.zeros(0), np.zeros((0, 3)), np.zeros((0, 3), np.uint8), np.zeros(0, bool))

    def __len__(self) -> int:
        return len(self.kind)

    def footprint_half_extents(self) -> np.ndarray:
        """(M, 2) half length and half width of each collision footprint (trees: the trunk)."""
        half = self.size[:, :2] / 2
        for i, name in enumerate(KIND_NAMES):
            fixed = OBJECT_KINDS[name].collision_half_m
            if fixed is not None:
                half[self.kind == i] = fixed
        return half

    @classmethod
    def from_records(
        cls, records: list[tuple[str, np.ndarray, float, tuple[float, float, float], tuple[int, int, int], bool]]
    ) -> WorldObjects:
        """From (kind name, xy, yaw, size, RGB, on road) tuples."""
        if not records:
            return cls.empty()
        kinds, xys, yaws, sizes, colors, obst = zip(*records, strict=False)
        return cls(
            np.array([kind_index(k) for k in kinds]),
            np.array(xys, float).reshape(-1, 2),
            np.array(yaws, float),
            np.array(sizes, float),
            np.array(colors, np.uint8),
            np.array(obst, bool),
        )


@dataclass
class World:
    """A track's world. Its pictures — the ground texture and the sky — are painted when a renderer first asks for them
    (0.5 s of a 0.7 s build, ~170 MB): a simulator without cameras (an RL env on ground truth) never paints them."""

    track: Track
    config: WorldConfig
    palette: Palette
    origin_xy: tuple[float, float]  #: world (x0, y_top) of texture pixel (0, 0)'s center
    m_per_px: float
    texture_size_px: tuple[int, int]  #: (width, height) of the ground texture's level 0
    objects: WorldObjects
    sun_dir: np.ndarray  #: unit vector towards the sun (world x, y, z)
    brightness: float
    #: the appearance RNG's state where the painting takes it up (after the objects), so that a world painted late
    #: looks exactly as one painted at once
    paint_rng_state: dict = field(repr=False)
    _pictures: tuple[list[np.ndarray], np.ndarray, float] | None = field(default=None, repr=False, compare=False)

    @property
    def textures(self) -> list[np.ndarray]:
        """Mip pyramid of the ground texture, level 0 first."""
        return self._painted()[0]

    @property
    def panorama(self) -> np.ndarray:
        """(Hp, Wp, 3) sky and hills, columns = azimuth 0..2π, rows = elevation top..0."""
        return self._painted()[1]

    @property
    def panorama_max_elevation_rad(self) -> float:
        return self._painted()[2]

    @property
    def fog_color(self) -> np.ndarray:
        return self.panorama[-1, 0].astype(np.float32)

    def _painted(self) -> tuple[list[np.ndarray], np.ndarray, float]:
        if self._pictures is None:  # idempotent: a fresh generator from the kept state, so a second painter paints the same
            rng = np.random.default_rng()
            rng.bit_generator.state = self.paint_rng_state
            self._pictures = _paint(self, rng)
        return self._pictures


def build_world(track: Track, config: WorldConfig | None = None) -> World:
    cfg = config or WorldConfig()
    seed = cfg.appearance_seed if cfg.appearance_seed is not None else (track.seed or 0)
    rng = np.random.default_rng(np.random.SeedSequence([0x5CE7E, int(seed)]))
    palette = _PALETTES[int(rng.integers(len(_PALETTES)))] if cfg.vary_palette else _PALETTES[0]
    brightness = float(rng.uniform(0.7, 1.25)) if cfg.vary_lighting else 1.0
    sun_az = float(rng.uniform(0, 2 * math.pi)) if cfg.vary_lighting else math.radians(35.0)
    sun_el = float(rng.uniform(math.radians(12), math.radians(50))) if cfg.vary_lighting else math.radians(40.0)
    sun_dir = np.array([math.cos(sun_el) * math.cos(sun_az), math.cos(sun_el) * math.sin(sun_az), math.sin(sun_el)])

    objects = _place_objects(track, cfg, rng)
    res = cfg.texture_m_per_px
    x0, y0, x1, y1 = track.bounds(margin_m=40.0)
    # coarser for very large tracks: OpenCV maps stop at 32767 px, and memory (~3 B/px plus a float32 noise layer while
    # building) should not explode; every procedural track (at most ~7000 px at 0.08 m/px) is below the cap
    res = max(res, (x1 - x0) / MAX_TEXTURE_PX, (y1 - y0) / MAX_TEXTURE_PX)
    width, height = int(math.ceil((x1 - x0) / res)) + 1, int(math.ceil((y1 - y0) / res)) + 1
    world = World(
        track=track,
        config=cfg,
        palette=palette,
        origin_xy=(x0, y1),
        m_per_px=res,
        texture_size_px=(width, height),
        objects=objects,
        sun_dir=sun_dir,
        brightness=brightness,
        paint_rng_state=rng.bit_generator.state,
    )
    objects.color = np.clip(objects.color.astype(np.float32) * brightness, 0, 255).astype(np.uint8)  # the shadows need no colour
    return world


def _paint(world: World, rng: np.random.Generator) -> tuple[list[np.ndarray], np.ndarray, float]:
    """The ground texture's mip pyramid, the sky panorama and its top elevation, drawn from ``rng`` in this order."""
    res, origin, brightness = world.m_per_px, world.origin_xy, world.brightness
    tex = _ground_texture(world.track, world.palette, origin, res, world.texture_size_px, rng)
    if world.config.shadows:
        _cast_shadows(tex, world.objects, world.sun_dir, origin, res)
    if brightness != 1.0:
        tex = cv2.convertScaleAbs(tex, alpha=brightness)
    pyramid = [tex]
    while min(pyramid[-1].shape[:2]) > 64 and len(pyramid) < 7:
        pyramid.append(cv2.pyrDown(pyramid[-1]))
    pano, max_el = _panorama(world.palette, rng, brightness)
    return pyramid, pano, max_el


# --- ground texture -------------------------------------------------------------------------


def _to_px(points: np.ndarray, origin: tuple[float, float], res: float) -> np.ndarray:
    """World metres -> texture pixels, fixed point with 4 fractional bits (cv2 ``shift=4``)."""
    col = (points[..., 0] - origin[0]) / res
    row = (origin[1] - points[..., 1]) / res
    return np.round(np.stack([col, row], axis=-1) * 16).astype(np.int32)


def _ring(
    track: Track, inner_m: float, outer_m: float, origin: tuple[float, float], res: float, s_m: np.ndarray | None = None
) -> list[np.ndarray]:
    """Polygons of the band between two lateral offsets (whole loop, or one piece per s range)."""
    s = track.s_m if s_m is None else s_m
    a = _to_px(track.point_at(s, outer_m), origin, res)
    b = _to_px(track.point_at(s, inner_m), origin, res)
    if s_m is None:
        return [a, b]  # two closed contours: fillPoly fills the ring between them
    return [np.concatenate([a, b[::-1]])]


def _fill(tex: np.ndarray, polys: list[np.ndarray], color: tuple[int, int, int]) -> None:
    cv2.fillPoly(tex, polys, color, lineType=cv2.LINE_AA, shift=4)


def _dashes(
    track: Track, offset_m: float, width_m: float, dash_m: float, gap_m: float, origin: tuple[float, float], res: float
) -> list[np.ndarray]:
    period = dash_m + gap_m
    polys = []
    for start in np.arange(0.0, track.length_m - period + 1e-6, period):
        s = np.linspace(start, start + dash_m, 5)
        polys += _ring(track, offset_m - width_m / 2, offset_m + width_m / 2, origin, res, s)
    return polys


def _ground_texture(
    track: Track, pal: Palette, origin: tuple[float, float], res: float, size: tuple[int, int], rng: np.random.Generator
) -> np.ndarray:
    width, height = size
    # grass: low-frequency blotches times the palette colour
    low = rng.random((height // 96 + 3, width // 96 + 3)).astype(np.float32)
    low = cv2.resize(low, (width, height), interpolation=cv2.INTER_CUBIC)
    tex = cv2.merge([cv2.convertScaleAbs(low, alpha=pal.grass[c] * 0.5, beta=pal.grass[c] * 0.75) for c in range(3)])
    half = track.road_half_width_m
    sh = track.config.shoulder_width_m
    if sh > 0:
        _fill(tex, _ring(track, -half - sh, half + sh, origin, res), pal.shoulder)
    _fill(tex, _ring(track, -half, half, origin, res), pal.asphalt)
    # red/white curbs on both sides of tight bends
    tight = np.abs(track.curvature_inv_m) > 1 / 45.0
    if tight.any() and sh > 0:
        for k, start in enumerate(np.arange(0.0, track.length_m - 1.0, 1.0)):
            i = int(start / track.spacing_m) % track.n
            if not tight[i]:
                continue
            color = (200, 40, 40) if k % 2 == 0 else (235, 235, 235)
            s = np.linspace(start, start + 1.0, 3)
            for side in (-1, 1):
                _fill(tex, _ring(track, side * half, side * (half + 0.45), origin, res, s), color)
    line_w = 0.15
    for side in (-1, 1):  # solid edge lines just inside the road edge
        inner = side * (half - 0.2)
        _fill(tex, _ring(track, inner - line_w / 2, inner + line_w / 2, origin, res), pal.line)
    cfg = track.config
    if cfg.layout == "two_way":
        _fill(tex, _dashes(track, 0.0, line_w, 3.0, 6.0, origin, res), pal.center_line)
        for k in range(1, cfg.lanes_per_direction):
            for side in (-1, 1):
                _fill(tex, _dashes(track, side * k * cfg.lane_width_m, line_w, 3.0, 9.0, origin, res), pal.line)
    # fine grain over everything (asphalt, grass, paint), one tiled noise patch
    tile = rng.normal(0.0, 7.0, (256, 256, 1)).astype(np.int16)
    reps = (height // 256 + 1, width // 256 + 1, 1)
    grain = np.tile(tile, reps)[:height, :width]
    out = tex.astype(np.int16)
    out += grain
    np.clip(out, 0, 255, out=out)
    return out.astype(np.uint8)


def _cast_shadows(tex: np.ndarray, objects: WorldObjects, sun_dir: np.ndarray, origin: tuple[float, float], res: float) -> None:
    """Darken the ground where objects block the sun: long shadows when the sun is low."""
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
            c = _to_px(center, origin, res) / 16
            cv2.ellipse(mask, (int(c[0]), int(c[1])), (int(axes[0]), int(axes[1])), ang, 0, 360, 255, -1, cv2.LINE_AA)
            trunk = band_outline(xy, perp, 0.2, away * (h - 2 * r) * stretch)
            cv2.fillPoly(mask, [_to_px(trunk, origin, res)], 255, cv2.LINE_AA, shift=4)
        else:
            poly = band_outline(xy, perp, band_half_width(shape, size), away * h * stretch)
            cv2.fillPoly(mask, [_to_px(poly, origin, res)], 255, cv2.LINE_AA, shift=4)
    ys, xs = np.nonzero(mask[::8, ::8])
    if len(ys) == 0:
        return
    r0, r1 = max(ys.min() * 8 - 8, 0), min(ys.max() * 8 + 16, tex.shape[0])
    c0, c1 = max(xs.min() * 8 - 8, 0), min(xs.max() * 8 + 16, tex.shape[1])
    m = cv2.GaussianBlur(mask[r0:r1, c0:c1], (5, 5), 0).astype(np.float32) * (0.5 / 255)
    roi = tex[r0:r1, c0:c1].astype(np.float32)
    tex[r0:r1, c0:c1] = (roi * (1.0 - m[..., None])).astype(np.uint8)


# --- sky -----------------------------------------------------------------------------------


def _panorama(pal: Palette, rng: np.random.Generator, brightness: float) -> tuple[np.ndarray, float]:
    """Sky gradient, clouds and two ridges of hills over 360° of azimuth, 0..45° of elevation."""
    wp, hp, max_el = 2048, 256, math.radians(45.0)
    el = np.linspace(max_el, 0.0, hp)[:, None, None]
    t = np.sqrt(el / max_el)
    sky = np.array(pal.haze, np.float32) * (1 - t) + np.array(pal.sky_zenith, np.float32) * t
    pano = np.broadcast_to(sky, (hp, wp, 3)).copy()
    for _ in range(int(rng.integers(4, 12))):  # clouds
        cx, cy = rng.uniform(0, wp), rng.uniform(0.1 * hp, 0.7 * hp)
        for _ in range(4):
            c = (int(cx + rng.uniform(-40, 40)), int(cy + rng.uniform(-6, 6)))
            cv2.ellipse(pano, c, (int(rng.uniform(30, 80)), int(rng.uniform(6, 14))), 0, 0, 360, (245, 245, 248), -1, cv2.LINE_AA)
    pano = cv2.GaussianBlur(pano, (0, 0), 3)
    az = np.linspace(0, 2 * np.pi, wp, endpoint=False)
    for color, base_deg, amp_deg, harmonics in ((pal.hills_far, 2.5, 3.0, (3, 7, 13)), (pal.hills_near, 1.0, 1.6, (5, 11, 23))):
        prof = np.zeros(wp)
        for k in harmonics:
            prof += rng.uniform(0.3, 1.0) * np.cos(k * az + rng.uniform(0, 2 * np.pi)) / len(harmonics)
        top_deg = base_deg + amp_deg * (prof + 1) / 2
        rows = (hp - 1) * (1 - np.radians(top_deg) / max_el)
        mask = np.arange(hp)[:, None] >= rows[None, :]
        col = np.array(color, np.float32)
        pano[mask] = col
    # distant haze softens the ridges towards the horizon
    fade = np.clip((np.arange(hp) - (hp - 30)) / 30.0, 0, 1)[:, None, None] * 0.6
    pano = pano * (1 - fade) + np.array(pal.haze, np.float32) * fade
    pano[-2:] = pal.haze
    return np.clip(pano * brightness, 0, 255).astype(np.uint8), max_el


# --- objects ---------------------------------------------------------------------------------


def _place_objects(track: Track, cfg: WorldConfig, rng: np.random.Generator) -> WorldObjects:
    kinds, xys, yaws, sizes, colors, obst = [], [], [], [], [], []
    half = track.road_half_width_m + track.config.shoulder_width_m
    car_colors = [(180, 30, 30), (30, 60, 160), (220, 220, 220), (40, 40, 45), (200, 170, 40), (60, 130, 80)]

    def add(
        kind: str, xy: np.ndarray, yaw: float, size: tuple[float, float, float], color: tuple[int, int, int], on_road: bool = False
    ) -> None:
        kinds.append(kind_index(kind))
        xys.append(xy)
        yaws.append(yaw)
        sizes.append(size)
        colors.append(color)
        obst.append(on_road)

    if cfg.scenery:
        for side in (-1.0, 1.0):
            s = rng.uniform(0, cfg.scenery_spacing_m)
            while s < track.length_m - 5:
                u = rng.random()
                h = float(track.heading_at(s))
                if u < 0.5:
                    off = half + rng.uniform(3.0, 18.0)
                    r = rng.uniform(1.2, 2.6)
                    g = rng.uniform(0.7, 1.1)
                    add(
                        "tree",
                        track.point_at(s, side * off)[0],
                        0.0,
                        (2 * r, r, rng.uniform(4.0, 8.0)),
                        (int(50 * g), int(110 * g), int(45 * g)),
                    )
                elif u < 0.65:
                    add(
                        "lamp", track.point_at(s, side * (half + 1.2))[0], h - side * math.pi / 2, (0.2, 0.2, 6.0), (150, 150, 155)
                    )  # arm over the road
                elif u < 0.82:
                    off = half + rng.uniform(2.5, 5.0)
                    c = car_colors[int(rng.integers(len(car_colors)))]
                    add("parked_car", track.point_at(s, side * off)[0], h + rng.normal(0, 0.1), (4.4, 1.8, 1.5), c)
                else:
                    off = half + rng.uniform(2.0, 8.0)
                    for k in range(int(rng.integers(2, 6))):  # a wall as straight 6 m segments
                        ss = s + 6.0 * k
                        add(
                            "wall",
                            track.point_at(ss + 3.0, side * off)[0],
                            float(track.heading_at(ss + 3.0)),
                            (6.0, 0.4, 1.3),
                            (175, 170, 160),
                        )
                    s += 12.0
                s += rng.exponential(cfg.scenery_spacing_m) + 2.0
    if not kinds:
        return WorldObjects.empty()
    objs = WorldObjects(
        np.array(kinds), np.array(xys, float), np.array(yaws, float), np.array(sizes, float), np.array(colors, np.uint8), np.array(obst)
    )
    # drop roadside objects that landed on another stretch of the road (the loop passes nearby)
    p = track.project(objs.xy)
    reach = np.hypot(*objs.footprint_half_extents().T)
    keep = objs.obstacle | (np.abs(p.road_offset_m) > half + reach + 0.5)
    return WorldObjects(objs.kind[keep], objs.xy[keep], objs.yaw[keep], objs.size[keep], objs.color[keep], objs.obstacle[keep])
