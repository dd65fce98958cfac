"""Procedural closed-loop tracks, open polylines, and their lane geometry (pure numpy, no rendering).

World frame: x east, y north, metres; headings in radians counter-clockwise from +x.
Tracks run counter-clockwise. Lateral offsets are signed, positive to the LEFT of the
reference line (the car's lane center unless a name says ``road``).

A ``Track`` is closed (a loop: arc length wraps) or open (``closed=False``: a road or lane
of a town, a route). Open tracks extend along their end tangents beyond both ends, so a
car a little past an end still has a position, heading and waypoints.

The centerline is a star-shaped polar curve ``r(θ) = R0 (1 + Σ a_k cos(kθ + p_k))``: smooth
(continuous curvature), never self-intersecting while r > 0, and its harmonic amplitudes are
scaled down until the minimum curve radius and the clearance between distant parts hold.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from drivelab import _validate as v

#: Track seeds 0..TRAIN_SEED_LIMIT-1 are for training; seeds >= HELDOUT_SEED_START are held out.
TRAIN_SEED_LIMIT = 10_000
HELDOUT_SEED_START = 10_000


def is_heldout_seed(seed: int) -> bool:
    """True for evaluation tracks (never used for recording training data by default)."""
    return seed >= HELDOUT_SEED_START


@dataclass(frozen=True)
class TrackConfig:
    """Road layout and procedural generation settings.

    layout: ``"two_way"`` (``lanes_per_direction`` lanes each way, the car drives in the
        rightmost lane of its direction) or ``"single"`` (one wide lane, car on the road
        center, like the Udacity lake track).
    """

    layout: Literal["two_way", "single"] = "two_way"
    lane_width_m: float = 3.7
    lanes_per_direction: int = 1
    shoulder_width_m: float = 1.2
    min_radius_m: float = 15.0
    mean_radius_range_m: tuple[float, float] = (70.0, 190.0)
    harmonics: int = 7
    curviness: tuple[float, float] = (0.55, 1.0)
    sample_spacing_m: float = 0.25

    def __post_init__(self) -> None:
        o = "TrackConfig"
        v.one_of(o, "layout", self.layout, ("two_way", "single"))
        v.positive(o, "lane_width_m", self.lane_width_m)
        if not isinstance(self.lanes_per_direction, int) or self.lanes_per_direction < 1:
            raise ValueError(f"{o}.lanes_per_direction must be an integer >= 1, got {self.lanes_per_direction!r}")
        v.non_negative(o, "shoulder_width_m", self.shoulder_width_m)
        v.positive(o, "min_radius_m", self.min_radius_m)
        lo, hi = self.mean_radius_range_m
        v.positive(o, "mean_radius_range_m[0]", lo)
        if hi < lo:
            raise ValueError(f"{o}.mean_radius_range_m must be (low, high) with low <= high, got {self.mean_radius_range_m}")
        if lo < 2 * self.min_radius_m:
            raise ValueError(f"{o}.mean_radius_range_m[0] must be >= 2 * min_radius_m, got {lo}")
        if not isinstance(self.harmonics, int) or self.harmonics < 2:
            raise ValueError(f"{o}.harmonics must be an integer >= 2, got {self.harmonics!r}")
        c_lo, c_hi = self.curviness
        v.in_range(o, "curviness[0]", c_lo, 0.0, 1.0)
        v.in_range(o, "curviness[1]", c_hi, c_lo, 1.0)
        v.in_range(o, "sample_spacing_m", self.sample_spacing_m, 0.01, 2.0)
        if self.road_half_width_m >= self.min_radius_m:
            raise ValueError(f"{o}: road half width {self.road_half_width_m} m must be below min_radius_m")

    @property
    def road_half_width_m(self) -> float:
        """Distance from the road centerline to each road edge (the edge lines' outer side)."""
        if self.layout == "single":
            return self.lane_width_m / 2
        return self.lanes_per_direction * self.lane_width_m

    @property
    def lane_offset_m(self) -> float:
        """Lateral offset of the driving lane's center from the road centerline (left +)."""
        if self.layout == "single":
            return 0.0
        return -(self.lanes_per_direction - 0.5) * self.lane_width_m


def wrap_angle(a: np.ndarray | float) -> np.ndarray | float:
    """Wrap radians to [-π, π)."""
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi if isinstance(a, np.ndarray) else (a + math.pi) % (2 * math.pi) - math.pi


@dataclass(frozen=True)
class Projection:
    """Nearest point on the road centerline for each query point (arrays of shape (M,))."""

    index: np.ndarray  #: segment start index into Track arrays
    s_m: np.ndarray  #: arc length of the nearest point along the centerline
    road_offset_m: np.ndarray  #: signed lateral offset from the road centerline, left +
    lateral_offset_m: np.ndarray  #: signed lateral offset from the driving lane center, left +
    heading_rad: np.ndarray  #: centerline tangent heading at the nearest point
    curvature_inv_m: np.ndarray  #: centerline curvature (1/m, left turn +)


@dataclass
class Track:
    """A centerline sampled uniformly in arc length, plus lane queries.

    Closed (default): sample N-1 is followed by sample 0 and every arc length wraps. Open: the
    line runs from sample 0 (s = 0) to sample N-1 (s = length_m) and continues straight along
    the end tangents beyond them: positions extrapolate, heading and curvature hold the end value.
    """

    xy: np.ndarray  #: (N, 2) centerline points, metres
    heading_rad: np.ndarray  #: (N,) tangent heading
    curvature_inv_m: np.ndarray  #: (N,) signed curvature, left turn +
    spacing_m: float
    config: TrackConfig = field(default_factory=TrackConfig)
    seed: int | None = None
    closed: bool = True

    def __post_init__(self) -> None:
        self.n = len(self.xy)
        if not self.closed and self.n < 2:
            raise ValueError(f"an open Track needs at least 2 samples, got {self.n}")
        self.s_m = np.arange(self.n) * self.spacing_m
        self.length_m = self.n * self.spacing_m if self.closed else (self.n - 1) * self.spacing_m
        self._tangent = np.stack([np.cos(self.heading_rad), np.sin(self.heading_rad)], axis=1)
        self._normal = np.stack([-self._tangent[:, 1], self._tangent[:, 0]], axis=1)  # left normal
        # plain lists for the per-step single-point queries (numpy's per-call overhead dominates there)
        self._xl, self._yl = self.xy[:, 0].tolist(), self.xy[:, 1].tolist()
        self._hl, self._kl = self.heading_rad.tolist(), self.curvature_inv_m.tolist()

    # --- construction -------------------------------------------------------------------
    @classmethod
    def generate(cls, seed: int, config: TrackConfig | None = None) -> Track:
        """The track of an integer seed: the same seed always gives the same track."""
        if not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ValueError(f"track seed must be an integer >= 0, got {seed!r}")
        cfg = config or TrackConfig()
        rng = np.random.default_rng(np.random.SeedSequence([0x7A3C, int(seed)]))
        r0 = rng.uniform(*cfg.mean_radius_range_m)
        ks = np.arange(2, cfg.harmonics + 1)
        amp = rng.uniform(-1.0, 1.0, len(ks)) / ks**0.8
        phase = rng.uniform(0, 2 * np.pi, len(ks))
        curviness = rng.uniform(*cfg.curviness)
        theta = np.linspace(0, 2 * np.pi, 4096, endpoint=False)
        clearance = 2 * (cfg.road_half_width_m + cfg.shoulder_width_m) + 12.0
        # the search below only scales the amplitudes: the sines and cosines are the same at every try (computed once)
        harmonics, circle = _harmonics(theta, ks, phase), (np.cos(theta), np.sin(theta))

        def feasible(scale: float) -> bool:
            r, dr, ddr = _polar_of(r0, scale * amp, ks, *harmonics)
            if r.min() < 0.3 * r0:
                return False
            _, _, kappa = _polar_geometry(theta, r, dr, ddr, circle)
            if 1.0 / max(np.abs(kappa).max(), 1e-9) < cfg.min_radius_m * 1.08:
                return False
            return _min_far_distance(r * circle[0], r * circle[1]) > clearance

        lo, hi = 0.0, 1.0 / max(np.abs(amp).sum(), 1e-9)
        if feasible(hi):
            lo = hi
        else:
            for _ in range(16):
                mid = (lo + hi) / 2
                lo, hi = (mid, hi) if feasible(mid) else (lo, mid)
        return cls.from_polar(r0, lo * curviness * amp, ks, phase, cfg, seed=int(seed))

    @classmethod
    def from_polar(
        cls, r0: float, amp: np.ndarray, ks: np.ndarray, phase: np.ndarray, config: TrackConfig, seed: int | None = None
    ) -> Track:
        dense = np.linspace(0, 2 * np.pi, 16384, endpoint=False)
        r, dr, _ = _polar(dense, r0, amp, ks, phase)
        speed = np.sqrt(r**2 + dr**2)  # |d(xy)/dθ|
        s_dense = np.concatenate([[0.0], np.cumsum((speed + np.roll(speed, -1)) / 2 * (dense[1] - dense[0]))])
        length = s_dense[-1]
        n = max(int(round(length / config.sample_spacing_m)), 16)
        spacing = length / n
        theta = np.interp(np.arange(n) * spacing, s_dense, np.append(dense, 2 * np.pi))
        r, dr, ddr = _polar(theta, r0, amp, ks, phase)
        heading, _, kappa = _polar_geometry(theta, r, dr, ddr)
        xy = np.stack([r * np.cos(theta), r * np.sin(theta)], axis=1)
        return cls(xy=xy, heading_rad=heading, curvature_inv_m=kappa, spacing_m=spacing, config=config, seed=seed)

    @classmethod
    def from_polyline(
        cls,
        xy: np.ndarray,
        config: TrackConfig,
        closed: bool,
        spacing_m: float = 0.25,
        seed: int | None = None,
        *,
        heading_rad: np.ndarray | None = None,
        curvature_inv_m: np.ndarray | None = None,
    ) -> Track:
        """A polyline (N, 2) resampled uniformly in arc length (a closed one without repeating its first point).

        Heading and signed curvature (left +) come from ``heading_rad`` / ``curvature_inv_m`` when the
        caller knows them (exact geometry: interpolated at the new samples), else numerically from a
        local linear fit of the segment headings (Gaussian weights over a few metres, so chord
        polylines of arcs give their radius, and the fit stays unbiased at open ends).
        """
        return _from_polyline(cls, xy, config, closed, spacing_m, seed, heading_rad, curvature_inv_m)

    @classmethod
    def circle(cls, radius_m: float, config: TrackConfig | None = None) -> Track:
        """A circular track (for tests and calibration)."""
        cfg = config or TrackConfig()
        return cls.from_polar(radius_m, np.zeros(1), np.array([2]), np.zeros(1), cfg)

    # --- queries ------------------------------------------------------------------------
    @property
    def lane_offset_m(self) -> float:
        return self.config.lane_offset_m

    @property
    def road_half_width_m(self) -> float:
        return self.config.road_half_width_m

    def nearest_index(self, points: np.ndarray, hint: np.ndarray | int | None = None, window: int = 48) -> np.ndarray:
        """Index of the nearest centerline sample to each point; O(window) per point with a hint."""
        pts = np.atleast_2d(np.asarray(points, dtype=np.float64))
        if hint is None:
            out = np.empty(len(pts), dtype=np.int64)
            for start in range(0, len(pts), 256):  # chunks bound the (M, N) distance matrix
                chunk = pts[start : start + 256]
                d2 = (chunk[:, None, 0] - self.xy[None, :, 0]) ** 2 + (chunk[:, None, 1] - self.xy[None, :, 1]) ** 2
                out[start : start + 256] = np.argmin(d2, axis=1)
            return out
        hint = np.broadcast_to(np.asarray(hint, dtype=np.int64), (len(pts),))
        if self.closed:
            idx = (hint[:, None] + np.arange(-window, window + 1)[None, :]) % self.n
        else:  # the window is clipped at the ends, never wrapped
            idx = np.clip(hint[:, None] + np.arange(-window, window + 1)[None, :], 0, self.n - 1)
        cand = self.xy[idx]
        d2 = ((cand - pts[:, None, :]) ** 2).sum(axis=2)
        best = idx[np.arange(len(pts)), np.argmin(d2, axis=1)]
        # a point that jumped farther than the window (teleport) falls back to the global search
        far = ((self.xy[best] - pts) ** 2).sum(axis=1) > (window * self.spacing_m * 0.5) ** 2
        if far.any():
            best[far] = self.nearest_index(pts[far])
        return best

    def project(self, points: np.ndarray, hint: np.ndarray | int | None = None) -> Projection:
        """Project points (M, 2) onto the centerline, refined on the neighbouring segments.

        On an open track a point beyond an end projects onto the end tangent: s < 0 or s > length_m,
        not clamped, so ``point_at(project(p).s_m, project(p).road_offset_m)`` gives p back there too.
        """
        pts = np.atleast_2d(np.asarray(points, dtype=np.float64))
        i = self.nearest_index(pts, hint)
        if not self.closed:
            return self._project_open(pts, i)
        # choose the segment [i-1, i] or [i, i+1] on which the point projects
        t_fwd = ((pts - self.xy[i]) * self._tangent[i]).sum(axis=1)
        i0 = np.where(t_fwd >= 0, i, (i - 1) % self.n)
        i1 = (i0 + 1) % self.n
        seg = self.xy[i1] - self.xy[i0]
        seg_len2 = (seg**2).sum(axis=1)
        t = np.clip(((pts - self.xy[i0]) * seg).sum(axis=1) / seg_len2, 0.0, 1.0)
        foot = self.xy[i0] + seg * t[:, None]
        rel = pts - foot
        seg_len = np.sqrt(seg_len2)
        road_offset = (seg[:, 0] * rel[:, 1] - seg[:, 1] * rel[:, 0]) / seg_len
        dh = wrap_angle(self.heading_rad[i1] - self.heading_rad[i0])
        heading = wrap_angle(self.heading_rad[i0] + t * dh)
        kappa = self.curvature_inv_m[i0] * (1 - t) + self.curvature_inv_m[i1] * t
        s = (self.s_m[i0] + t * self.spacing_m) % self.length_m
        return Projection(
            index=i0,
            s_m=s,
            road_offset_m=road_offset,
            lateral_offset_m=road_offset - self.lane_offset_m,
            heading_rad=heading,
            curvature_inv_m=kappa,
        )

    def project_point(self, x: float, y: float, hint: int | None = None) -> tuple[int, float, float, float, float]:
        """Fast projection of one point: (segment index, s, road offset, heading, curvature).

        With a hint (the index found on the previous step) it walks along the polyline to the
        local minimum of the distance, a few samples per step; without one it searches globally.
        """
        if not self.closed:
            return self._project_point_open(x, y, hint)
        n, xs, ys = self.n, self._xl, self._yl
        if hint is None:
            i = int(self.nearest_index(np.array([[x, y]]))[0])
        else:
            i = hint % n
            d = (xs[i] - x) ** 2 + (ys[i] - y) ** 2
            jumped = False
            for step in (1, -1):
                moved = 0
                while moved < 400:
                    j = (i + step) % n
                    dj = (xs[j] - x) ** 2 + (ys[j] - y) ** 2
                    if dj >= d:
                        break
                    i, d, moved = j, dj, moved + 1
                jumped = jumped or moved >= 400  # either way: a forward walk's count was lost to the backward one
            if jumped:  # a jump (teleport): search globally
                i = int(self.nearest_index(np.array([[x, y]]))[0])
        h = self._hl[i]
        if (x - xs[i]) * math.cos(h) + (y - ys[i]) * math.sin(h) < 0:
            i = (i - 1) % n
        i1 = (i + 1) % n
        sx, sy = xs[i1] - xs[i], ys[i1] - ys[i]
        l2 = sx * sx + sy * sy
        rx, ry = x - xs[i], y - ys[i]
        t = min(max((rx * sx + ry * sy) / l2, 0.0), 1.0)
        off = (sx * (ry - t * sy) - sy * (rx - t * sx)) / math.sqrt(l2)
        dh = (self._hl[i1] - h + math.pi) % (2 * math.pi) - math.pi
        heading = (h + t * dh + math.pi) % (2 * math.pi) - math.pi
        kappa = self._kl[i] * (1 - t) + self._kl[i1] * t
        s = (i + t) * self.spacing_m % self.length_m
        return i, s, off, heading, kappa

    def offset_within(self, x: float, y: float, hint: int, limit_m: float) -> bool:
        """Whether ``|road offset| <= limit_m`` at (x, y), as ``project_point(x, y, hint)`` measures the offset.

        Without projecting where the point is nearer than ``limit_m`` to sample ``hint``: the projection's walk starts
        there and only gets nearer, and its offset is the distance to a line through the sample it stops at, so it is
        at most that distance (a car's wheels, tested every step, are that near their car's sample most of the time).
        """
        if not self.closed:
            return abs(self.project_point(x, y, hint)[2]) <= limit_m
        dx, dy = x - self._xl[hint % self.n], y - self._yl[hint % self.n]
        if dx * dx + dy * dy < (limit_m - 1e-6) ** 2:  # the margin covers the rounding of both distances
            return True
        return abs(self.project_point(x, y, hint)[2]) <= limit_m

    def heading_error(self, yaw_rad: np.ndarray | float, projection: Projection) -> np.ndarray:
        """Car heading minus lane heading, wrapped; positive = car points left of the lane."""
        return wrap_angle(np.asarray(yaw_rad, dtype=np.float64) - projection.heading_rad)

    def lane_curvature_inv_m(self, s_m: np.ndarray | float) -> np.ndarray:
        """Curvature of the driving lane center (an offset curve of the centerline) at arc length s."""
        k = self.interp(self.curvature_inv_m, s_m)
        return k / (1.0 - k * self.lane_offset_m)

    def interp(self, values: np.ndarray, s_m: np.ndarray | float) -> np.ndarray:
        """Linear interpolation of a per-sample array at arc lengths (wrapping around a loop; holding
        the end values beyond the ends of an open track)."""
        if not self.closed:
            i0, t = self._open_index(s_m)
            return values[i0] * (1 - t) + values[i0 + 1] * t
        s = np.asarray(s_m, dtype=np.float64) % self.length_m
        f = s / self.spacing_m
        i0 = np.floor(f).astype(np.int64) % self.n
        t = f - np.floor(f)
        return values[i0] * (1 - t) + values[(i0 + 1) % self.n] * t

    def point_at(self, s_m: np.ndarray | float, offset_m: np.ndarray | float = 0.0) -> np.ndarray:
        """World point at arc length s and lateral offset from the road centerline (left +)."""
        s = np.atleast_1d(np.asarray(s_m, dtype=np.float64))
        x = self.interp(self.xy[:, 0], s)
        y = self.interp(self.xy[:, 1], s)
        if not self.closed:  # beyond an end: straight on along the end tangent
            before, beyond = np.minimum(s, 0.0), np.maximum(s - self.length_m, 0.0)
            x = x + before * self._tangent[0, 0] + beyond * self._tangent[-1, 0]
            y = y + before * self._tangent[0, 1] + beyond * self._tangent[-1, 1]
        h = self.heading_at(s)
        off = np.broadcast_to(np.asarray(offset_m, dtype=np.float64), s.shape)
        return np.stack([x - np.sin(h) * off, y + np.cos(h) * off], axis=-1)

    def heading_at(self, s_m: np.ndarray | float) -> np.ndarray:
        if not self.closed:
            i0, t = self._open_index(s_m)
            h0 = self.heading_rad[i0]
            return wrap_angle(h0 + t * wrap_angle(self.heading_rad[i0 + 1] - h0))
        s = np.asarray(s_m, dtype=np.float64) % self.length_m
        f = s / self.spacing_m
        i0 = np.floor(f).astype(np.int64) % self.n
        t = f - np.floor(f)
        h0 = self.heading_rad[i0]
        return wrap_angle(h0 + t * wrap_angle(self.heading_rad[(i0 + 1) % self.n] - h0))

    def lane_pose(self, s_m: float, lateral_offset_m: float = 0.0) -> tuple[float, float, float]:
        """(x, y, yaw) of a car on the driving lane at arc length s, offset laterally (left +)."""
        p = self.point_at(s_m, self.lane_offset_m + lateral_offset_m)[0]
        return float(p[0]), float(p[1]), float(self.heading_at(s_m))

    def waypoints(self, x: float, y: float, yaw: float, s_m: float, count: int, spacing_m: float) -> np.ndarray:
        """The next ``count`` lane-center points ahead of arc length s, in the car frame (x fwd, y left)."""
        if not self.closed:  # an open track extends past its ends: point_at knows how
            p = self.point_at(s_m + spacing_m * np.arange(1, count + 1), self.lane_offset_m) - np.array([x, y])
            c, sn = math.cos(yaw), math.sin(yaw)
            return np.stack([c * p[:, 0] + sn * p[:, 1], -sn * p[:, 0] + c * p[:, 1]], axis=1)
        # point_at's arithmetic, operation for operation, on Python floats (the same IEEE doubles) and numpy's sin and cos:
        # an RL env asks every step, and numpy's per-call cost on ten points was most of it (the same values, bit for bit)
        n, sp, off, pi, two_pi = self.n, self.spacing_m, self.lane_offset_m, math.pi, 2 * math.pi
        xs, ys, hs = self._xl, self._yl, self._hl
        lerped, headings = [], []
        for k in range(1, count + 1):
            f = (s_m + spacing_m * k) % self.length_m / sp
            i0 = math.floor(f)
            t = f - i0
            i0 %= n
            i1 = (i0 + 1) % n
            h0 = hs[i0]
            headings.append((h0 + t * ((hs[i1] - h0 + pi) % two_pi - pi) + pi) % two_pi - pi)
            lerped.append((xs[i0] * (1 - t) + xs[i1] * t, ys[i0] * (1 - t) + ys[i1] * t))
        h = np.array(headings, np.float64)
        c, sn = math.cos(yaw), math.sin(yaw)
        out = []
        for (lx, ly), sin_h, cos_h in zip(lerped, np.sin(h).tolist(), np.cos(h).tolist(), strict=True):
            px, py = lx - sin_h * off - x, ly + cos_h * off - y
            out.append((c * px + sn * py, -sn * px + c * py))
        return np.array(out, np.float64).reshape(count, 2)

    def bounds(self, margin_m: float) -> tuple[float, float, float, float]:
        """(x_min, y_min, x_max, y_max) of the centerline grown by a margin."""
        lo = self.xy.min(axis=0) - margin_m
        hi = self.xy.max(axis=0) + margin_m
        return float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])

    # --- open tracks (closed ones never reach these: their arithmetic stays as it was) ---------
    def _open_index(self, s_m: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """Segment start index and fraction of arc lengths clamped to [0, length_m]."""
        f = np.clip(np.asarray(s_m, dtype=np.float64), 0.0, self.length_m) / self.spacing_m
        i0 = np.minimum(np.floor(f).astype(np.int64), self.n - 2)
        return i0, f - i0

    def _project_open(self, pts: np.ndarray, i: np.ndarray) -> Projection:
        # segments are clipped to [0, n-2]; a point beyond an end projects onto the end tangent
        # with s < 0 or s > length_m, the inverse of point_at's extrapolation
        t_fwd = ((pts - self.xy[i]) * self._tangent[i]).sum(axis=1)
        i0 = np.clip(np.where(t_fwd >= 0, i, i - 1), 0, self.n - 2)
        i1 = i0 + 1
        seg = self.xy[i1] - self.xy[i0]
        seg_len2 = (seg**2).sum(axis=1)
        t = np.clip(((pts - self.xy[i0]) * seg).sum(axis=1) / seg_len2, 0.0, 1.0)
        rel = pts - (self.xy[i0] + seg * t[:, None])
        road_offset = (seg[:, 0] * rel[:, 1] - seg[:, 1] * rel[:, 0]) / np.sqrt(seg_len2)
        heading = wrap_angle(self.heading_rad[i0] + t * wrap_angle(self.heading_rad[i1] - self.heading_rad[i0]))
        kappa = self.curvature_inv_m[i0] * (1 - t) + self.curvature_inv_m[i1] * t
        s = self.s_m[i0] + t * self.spacing_m
        for end, mask_sign in ((0, -1.0), (self.n - 1, 1.0)):
            rel_end = pts - self.xy[end]
            along = (rel_end * self._tangent[end]).sum(axis=1)
            out = (i0 == min(end, self.n - 2)) & (along * mask_sign > 0)
            if out.any():
                s[out] = self.s_m[end] + along[out]
                road_offset[out] = (rel_end[out] * self._normal[end]).sum(axis=1)
                heading[out] = self.heading_rad[end]
                kappa[out] = self.curvature_inv_m[end]
        return Projection(
            index=i0,
            s_m=s,
            road_offset_m=road_offset,
            lateral_offset_m=road_offset - self.lane_offset_m,
            heading_rad=heading,
            curvature_inv_m=kappa,
        )

    def _project_point_open(self, x: float, y: float, hint: int | None) -> tuple[int, float, float, float, float]:
        # project_point's walk and plain-float arithmetic, clipped at the ends instead of wrapped; beyond an
        # end the end tangent, as in _project_open
        n, xs, ys = self.n, self._xl, self._yl
        if hint is None:
            i = int(self.nearest_index(np.array([[x, y]]))[0])
        else:
            i = min(max(hint, 0), n - 1)
            d = (xs[i] - x) ** 2 + (ys[i] - y) ** 2
            jumped = False
            for step in (1, -1):
                moved = 0
                while moved < 400 and 0 <= i + step < n:
                    j = i + step
                    dj = (xs[j] - x) ** 2 + (ys[j] - y) ** 2
                    if dj >= d:
                        break
                    i, d, moved = j, dj, moved + 1
                jumped = jumped or moved >= 400
            if jumped:
                i = int(self.nearest_index(np.array([[x, y]]))[0])
        if (x - xs[i]) * math.cos(self._hl[i]) + (y - ys[i]) * math.sin(self._hl[i]) < 0:
            i -= 1
        i = min(max(i, 0), n - 2)
        for end in (0, n - 1):
            if i == min(end, n - 2):
                he = self._hl[end]
                ce, se = math.cos(he), math.sin(he)
                along = (x - xs[end]) * ce + (y - ys[end]) * se
                if (along < 0) if end == 0 else (along > 0):
                    off = -(x - xs[end]) * se + (y - ys[end]) * ce
                    return i, end * self.spacing_m + along, off, he, self._kl[end]
        i1 = i + 1
        sx, sy = xs[i1] - xs[i], ys[i1] - ys[i]
        l2 = sx * sx + sy * sy
        rx, ry = x - xs[i], y - ys[i]
        t = min(max((rx * sx + ry * sy) / l2, 0.0), 1.0)
        off = (sx * (ry - t * sy) - sy * (rx - t * sx)) / math.sqrt(l2)
        h = self._hl[i]
        heading = (h + t * ((self._hl[i1] - h + math.pi) % (2 * math.pi) - math.pi) + math.pi) % (2 * math.pi) - math.pi
        return i, (i + t) * self.spacing_m, off, heading, self._kl[i] * (1 - t) + self._kl[i1] * t


def _polar(theta: np.ndarray, r0: float, amp: np.ndarray, ks: np.ndarray, phase: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return _polar_of(r0, amp, ks, *_harmonics(theta, ks, phase))


def _harmonics(theta: np.ndarray, ks: np.ndarray, phase: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """cos and sin of every harmonic's angle k θ + phase, (len(θ), len(ks))."""
    arg = ks[None, :] * theta[:, None] + phase[None, :]
    return np.cos(arg), np.sin(arg)


def _polar_of(
    r0: float, amp: np.ndarray, ks: np.ndarray, cos_arg: np.ndarray, sin_arg: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """r(θ) = r0 (1 + Σ a_k cos(k θ + φ_k)) and its first two derivatives, from :func:`_harmonics`."""
    r = r0 * (1 + (amp * cos_arg).sum(axis=1))
    dr = r0 * (-(amp * ks * sin_arg).sum(axis=1))
    ddr = r0 * (-(amp * ks**2 * cos_arg).sum(axis=1))
    return r, dr, ddr


def _polar_geometry(
    theta: np.ndarray, r: np.ndarray, dr: np.ndarray, ddr: np.ndarray, circle: tuple[np.ndarray, np.ndarray] | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(heading, speed, curvature) of the polar curve; ``circle``: (cos θ, sin θ) if computed already."""
    c, s = circle if circle is not None else (np.cos(theta), np.sin(theta))
    dx, dy = dr * c - r * s, dr * s + r * c
    ddx = ddr * c - 2 * dr * s - r * c
    ddy = ddr * s + 2 * dr * c - r * s
    speed = np.hypot(dx, dy)
    kappa = (dx * ddy - dy * ddx) / speed**3
    return np.arctan2(dy, dx), speed, kappa


def _min_far_distance(x: np.ndarray, y: np.ndarray) -> float:
    """Smallest distance between parts of a closed curve more than ~60 m apart along it."""
    step = max(len(x) // 512, 1)
    px, py = x[::step], y[::step]
    seg = np.hypot(np.diff(px, append=px[0]), np.diff(py, append=py[0]))
    s = np.concatenate([[0.0], np.cumsum(seg)[:-1]])
    total = seg.sum()
    # np.hypot's least over the far pairs, to the bit, at a tenth of the cost of one (n, n) matrix of it (a track's
    # generation asks ~17 times): the pairs in blocks of rows that fit the cache, each pair once (i <= j, distances are
    # symmetric), squares to find the nearest, and hypot of those within 1e-9 (relative) of the least square only —
    # rounding moves a square by ~1e-16, so the pair of the least hypot is among them
    blocks, least = [], np.inf
    for a in range(0, len(px), _FAR_ROWS):
        ds = np.abs(s[a : a + _FAR_ROWS, None] - s[None, a:])
        ds = np.minimum(ds, total - ds)
        dx, dy = px[a : a + _FAR_ROWS, None] - px[None, a:], py[a : a + _FAR_ROWS, None] - py[None, a:]
        d2 = dx * dx + dy * dy
        d2[ds < 60.0] = np.inf
        blocks.append((dx, dy, d2))
        least = min(least, float(d2.min()))
    if not math.isfinite(least):
        return least
    limit = least * (1 + 1e-9)
    return min(float(np.hypot(dx[d2 <= limit], dy[d2 <= limit]).min()) for dx, dy, d2 in blocks if d2.min() <= limit)


_FAR_ROWS = 64  #: rows of a block of :func:`_min_far_distance` (64 × 512 float64 per array)


def _from_polyline(
    cls: type[Track],
    xy: np.ndarray,
    config: TrackConfig,
    closed: bool,
    spacing_m: float,
    seed: int | None,
    heading_rad: np.ndarray | None,
    curvature_inv_m: np.ndarray | None,
) -> Track:
    pts = np.asarray(xy, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) < 2 or not np.isfinite(pts).all():
        raise ValueError(f"Track.from_polyline: xy must be a finite (N, 2) array with N >= 2, got shape {pts.shape}")
    v.positive("Track.from_polyline", "spacing_m", spacing_m)
    extra = {"heading_rad": heading_rad, "curvature_inv_m": curvature_inv_m}
    for name, a in extra.items():
        if a is not None and np.shape(a) != (len(pts),):
            raise ValueError(f"Track.from_polyline: {name} must have shape ({len(pts)},) like xy, got {np.shape(a)}")
    known = {k: np.asarray(a, dtype=np.float64) for k, a in extra.items() if a is not None}
    if "heading_rad" in known:
        known["heading_rad"] = np.unwrap(known["heading_rad"])
    if closed and np.hypot(*(pts[-1] - pts[0])) < 1e-9:  # the loop's first point repeated at its end
        pts, known = pts[:-1], {k: a[:-1] for k, a in known.items()}
    if closed:  # close the loop for the arc length; the headings continue by the loop's winding
        pts = np.vstack([pts, pts[:1]])
        known = {k: np.append(a, a[0]) for k, a in known.items()}
        if "heading_rad" in known:
            h = known["heading_rad"]
            h[-1] = h[-2] + wrap_angle(h[-1] - h[-2])
    seg = np.hypot(*np.diff(pts, axis=0).T)
    keep = np.concatenate([[True], seg > 1e-9])  # repeated points would give zero-length steps
    pts, known = pts[keep], {k: a[keep] for k, a in known.items()}
    s_dense = np.concatenate([[0.0], np.cumsum(seg[seg > 1e-9])])
    length = float(s_dense[-1])
    if length <= 0:
        raise ValueError("Track.from_polyline: the polyline has zero length")
    if closed:
        n = max(int(round(length / spacing_m)), 3)
        spacing = length / n
        s_new = np.arange(n) * spacing
    else:
        m = max(int(round(length / spacing_m)), 1)
        spacing = length / m
        s_new = np.arange(m + 1) * spacing
        s_new[-1] = length  # the end point exactly, not one rounding away
    new_xy = np.stack([np.interp(s_new, s_dense, pts[:, 0]), np.interp(s_new, s_dense, pts[:, 1])], axis=1)
    if len(known) < 2:
        heading_fit, kappa_fit = _heading_fit(new_xy, spacing, closed, sigma_m=max(1.0, 1.5 * float(np.median(seg)), 2 * spacing))
    heading = wrap_angle(np.interp(s_new, s_dense, known["heading_rad"])) if "heading_rad" in known else heading_fit
    kappa = np.interp(s_new, s_dense, known["curvature_inv_m"]) if "curvature_inv_m" in known else kappa_fit
    return cls(xy=new_xy, heading_rad=heading, curvature_inv_m=kappa, spacing_m=spacing, config=config, seed=seed, closed=closed)


def _heading_fit(xy: np.ndarray, spacing: float, closed: bool, sigma_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Heading and curvature at each sample: a Gaussian-weighted line fitted to the segment headings around it.

    A line (not a plain average) so that constant curvature comes out exact, also at open ends
    where the window is one-sided; the width smooths the kinks of chord polylines away.
    """
    d = np.diff(np.vstack([xy, xy[:1]]) if closed else xy, axis=0)
    psi = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))  # segment j's heading, at arc length (j + 0.5) * spacing
    m, n = len(psi), len(xy)
    k = max(int(math.ceil(3 * sigma_m / spacing)), 1)
    offsets = np.arange(-k, k)
    j = np.arange(n)[:, None] + offsets[None, :]
    delta = (offsets + 0.5) * spacing
    w = np.broadcast_to(np.exp(-0.5 * (delta / sigma_m) ** 2), j.shape).copy()
    if closed:  # periodic: one loop further on, the heading has turned by the loop's winding
        turn = 2 * math.pi * round((psi[-1] - psi[0] + wrap_angle(psi[0] - psi[-1])) / (2 * math.pi))
        vals = psi[j % m] + turn * np.floor_divide(j, m)
    else:
        inside = (j >= 0) & (j < m)
        w[~inside] = 0.0
        vals = psi[np.clip(j, 0, m - 1)]
    s0, s1, s2 = w.sum(axis=1), (w * delta).sum(axis=1), (w * delta**2).sum(axis=1)
    t0, t1 = (w * vals).sum(axis=1), (w * delta * vals).sum(axis=1)
    det = s0 * s2 - s1**2
    slope = np.where(det > 1e-12 * np.maximum(s0 * s2, 1e-300), (s0 * t1 - s1 * t0) / np.where(det > 0, det, 1.0), 0.0)
    return wrap_angle((t0 - slope * s1) / s0), slope
