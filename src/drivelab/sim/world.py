"""The world around a track or a town: a top-down ground texture, a sky panorama and upright objects.

Everything here is generated once per track or town (and appearance seed) and is read-only while
driving. Images are RGB uint8. The texture maps world (x, y) to pixels by
``col = (x - x0) / m_per_px`` and ``row = (y_top - y) / m_per_px`` (pixel centers at integers).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from drivelab import _validate as v
from drivelab.sim.ground import JunctionPaint, cast_shadows, paint_drivable, paint_ground, to_px
from drivelab.sim.objects import KIND_NAMES, OBJECT_KINDS, kind_index
from drivelab.sim.town import Junction, Town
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

    def subset(self, keep: np.ndarray) -> WorldObjects:
        return WorldObjects(self.kind[keep], self.xy[keep], self.yaw[keep], self.size[keep], self.color[keep], self.obstacle[keep])

    @classmethod
    def concatenate(cls, parts: list[WorldObjects]) -> WorldObjects:
        parts = [p for p in parts if len(p)]
        if len(parts) <= 1:
            return parts[0] if parts else cls.empty()
        return cls(*(np.concatenate([getattr(p, f) for p in parts]) for f in ("kind", "xy", "yaw", "size", "color", "obstacle")))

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


#: the resolution of a town's drivable-area mask (the off-road test), metres per pixel
DRIVABLE_M_PER_PX = 0.1


@dataclass
class World:
    """A loop's or a town's world. Its pictures — the ground texture and the sky — are painted when a renderer first asks
    for them (0.5 s of a 0.7 s build, ~170 MB): a simulator without cameras (an RL env on ground truth) never paints them."""

    track: Track | None  #: the loop (None in a town: its roads are in ``town``)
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
    town: Town | None = None  #: a town's roads, junctions and lanes (None: a loop)
    drivable: np.ndarray | None = None  #: a town's (H, W) bool asphalt mask at DRIVABLE_M_PER_PX, same origin as the texture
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

    @property
    def roads(self) -> list[Track]:
        """The centerlines of every road: the loop, or a town's roads."""
        return [r.centerline for r in self.town.roads.values()] if self.town is not None else [self.track]  # type: ignore[list-item]

    def on_road(self, points: np.ndarray | list[tuple[float, float]]) -> bool:
        """Whether every point is on the asphalt of a town (its roads and junctions)."""
        assert self.drivable is not None, "on_road is a town's test: a loop measures its road offset"
        x0, y_top = self.origin_xy
        h, w = self.drivable.shape
        for x, y in points:
            col, row = round((x - x0) / DRIVABLE_M_PER_PX), round((y_top - y) / DRIVABLE_M_PER_PX)
            if not (0 <= row < h and 0 <= col < w and self.drivable[row, col]):
                return False
        return True

    def _painted(self) -> tuple[list[np.ndarray], np.ndarray, float]:
        if self._pictures is None:  # idempotent: a fresh generator from the kept state, so a second painter paints the same
            rng = np.random.default_rng()
            rng.bit_generator.state = self.paint_rng_state
            self._pictures = _paint(self, rng)
        return self._pictures


def build_world(track: Track, config: WorldConfig | None = None) -> World:
    """The world of a loop."""
    return _build([track], [], track.bounds(margin_m=40.0), track.seed, config, track=track)


def build_town_world(town: Town, config: WorldConfig | None = None) -> World:
    """The world of a town: its roads and junctions painted, scenery along every road, and the drivable-area mask."""
    roads = [r.centerline for r in town.roads.values()]
    junctions = [_junction_paint(town, j) for j in town.junctions.values()]  # the drivable mask's (the ground's: when painted)
    return _build(roads, junctions, town.bounds(40.0), town.seed, config, town=town)


def _build(
    roads: list[Track],
    junctions: list[JunctionPaint],
    bounds: tuple[float, float, float, float],
    world_seed: int | None,
    config: WorldConfig | None,
    track: Track | None = None,
    town: Town | None = None,
) -> World:
    cfg = config or WorldConfig()
    seed = cfg.appearance_seed if cfg.appearance_seed is not None else (world_seed or 0)
    rng = np.random.default_rng(np.random.SeedSequence([0x5CE7E, int(seed)]))
    palette = _PALETTES[int(rng.integers(len(_PALETTES)))] if cfg.vary_palette else _PALETTES[0]
    brightness = float(rng.uniform(0.7, 1.25)) if cfg.vary_lighting else 1.0
    sun_az = float(rng.uniform(0, 2 * math.pi)) if cfg.vary_lighting else math.radians(35.0)
    sun_el = float(rng.uniform(math.radians(12), math.radians(50))) if cfg.vary_lighting else math.radians(40.0)
    sun_dir = np.array([math.cos(sun_el) * math.cos(sun_az), math.cos(sun_el) * math.sin(sun_az), math.sin(sun_el)])

    x0, y0, x1, y1 = bounds
    drivable = None
    if town is not None:
        size = (int(math.ceil((x1 - x0) / DRIVABLE_M_PER_PX)) + 1, int(math.ceil((y1 - y0) / DRIVABLE_M_PER_PX)) + 1)
        drivable = paint_drivable(roads, junctions, (x0, y1), DRIVABLE_M_PER_PX, size)
    objects = WorldObjects.concatenate([_place_objects(road, cfg, rng) for road in roads])
    if drivable is not None:
        objects = _off_the_roads(objects, drivable, (x0, y1), roads[0].config.shoulder_width_m)
    res = cfg.texture_m_per_px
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
        town=town,
        drivable=drivable,
    )
    objects.color = np.clip(objects.color.astype(np.float32) * brightness, 0, 255).astype(np.uint8)  # the shadows need no colour
    return world


def _paint(world: World, rng: np.random.Generator) -> tuple[list[np.ndarray], np.ndarray, float]:
    """The ground texture's mip pyramid, the sky panorama and its top elevation, drawn from ``rng`` in this order."""
    res, origin, brightness = world.m_per_px, world.origin_xy, world.brightness
    junctions = [_junction_paint(world.town, j) for j in world.town.junctions.values()] if world.town is not None else []
    tex = paint_ground(world.roads, junctions, world.palette, origin, res, world.texture_size_px, rng)
    if world.config.shadows:
        cast_shadows(tex, world.objects, world.sun_dir, origin, res)
    if brightness != 1.0:
        tex = cv2.convertScaleAbs(tex, alpha=brightness)
    pyramid = [tex]
    while min(pyramid[-1].shape[:2]) > 64 and len(pyramid) < 7:
        pyramid.append(cv2.pyrDown(pyramid[-1]))
    pano, max_el = _panorama(world.palette, rng, brightness)
    return pyramid, pano, max_el


def _junction_paint(town: Town, junction: Junction) -> JunctionPaint:
    """What the ground shows of a junction: give-way lines where three roads meet, stop lines where four do, each across
    its lane from the road's center line to inside its edge line."""
    half_lane = town.config.lane_width_m / 2
    lines = []
    for stop in junction.stop_lines:
        left = np.array([-math.sin(stop.heading_rad), math.cos(stop.heading_rad)])
        xy = np.asarray(stop.xy, float)
        lines.append((xy + left * (half_lane - 0.1), xy - left * (half_lane - 0.3)))
    return JunctionPaint(np.asarray(junction.polygon, float), tuple(lines), give_way=junction.kind == "T")


def _off_the_roads(objects: WorldObjects, drivable: np.ndarray, origin: tuple[float, float], shoulder_m: float) -> WorldObjects:
    """The objects whose footprint keeps clear of every road's asphalt and shoulder (a town's roads pass near each other)."""
    if len(objects) == 0:
        return objects
    # the asphalt grown by the shoulder and a margin, on a 5x coarser grid (a cell counts where any of its pixels is asphalt)
    step = 5
    h, w = drivable.shape
    coarse = drivable[: h - h % step, : w - w % step].reshape(h // step, step, w // step, step).any(axis=(1, 3)).astype(np.uint8)
    res = DRIVABLE_M_PER_PX * step
    clear_px = int(math.ceil((shoulder_m + 0.5) / res))
    grown = cv2.dilate(coarse, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * clear_px + 1,) * 2))
    half = objects.footprint_half_extents()
    keep = np.ones(len(objects), bool)
    for i in range(len(objects)):
        c, sn = math.cos(objects.yaw[i]), math.sin(objects.yaw[i])
        hl, hw = half[i]
        pts = objects.xy[i] + np.array([[0, 0], [hl, hw], [hl, -hw], [-hl, hw], [-hl, -hw], [hl, 0], [-hl, 0]]) @ np.array(
            [[c, sn], [-sn, c]]
        )
        px = to_px(pts, origin, res) // 16
        inside = (px[:, 0] >= 0) & (px[:, 0] < grown.shape[1]) & (px[:, 1] >= 0) & (px[:, 1] < grown.shape[0])
        keep[i] = objects.obstacle[i] or not grown[px[inside, 1], px[inside, 0]].any()
    return objects.subset(keep)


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
    return objs.subset(keep)
