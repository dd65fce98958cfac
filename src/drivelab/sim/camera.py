"""Pinhole cameras mounted on the car, and the flat-ground geometry they need.

Frames:
- car frame: x forward, y left, z up; origin at the car's reference point on the ground.
- camera frame (OpenCV): x right, y down, z along the optical axis.
- pixels: (u, v) = (column, row) with integer values at pixel CENTERS (OpenCV's convention),
  principal point at the image center ((W-1)/2, (H-1)/2).

Everything a later stage needs for exact viewpoint transforms is here: :attr:`Camera.K`
(intrinsics), :attr:`Camera.T_car_from_cam` (extrinsics) and the ground-plane homographies.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from drivelab import _validate as v


@dataclass(frozen=True)
class CameraConfig:
    """One camera: resolution, vertical field of view (as Unity's) and mounting on the car."""

    name: str = "center"
    width_px: int = 320
    height_px: int = 160
    vfov_deg: float = 60.0
    forward_m: float = 1.0  #: ahead of the car's reference point
    left_m: float = 0.0  #: to the left of the car's center line
    height_m: float = 1.2  #: above the ground
    pitch_deg: float = 9.5  #: downwards
    yaw_deg: float = 0.0  #: to the left

    def __post_init__(self) -> None:
        o = f"CameraConfig({self.name!r})"
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"CameraConfig.name must be a non-empty string, got {self.name!r}")
        for f in ("width_px", "height_px"):
            val = getattr(self, f)
            if not isinstance(val, int) or not 8 <= val <= 4096:
                raise ValueError(f"{o}.{f} must be an integer in [8, 4096], got {val!r}")
        v.in_range(o, "vfov_deg", self.vfov_deg, 1.0, 180.0, open_high=True)
        if self.vfov_deg >= 179.0:
            raise ValueError(f"{o}.vfov_deg must be below 180 (a pinhole camera), got {self.vfov_deg!r}")
        v.positive(o, "height_m", self.height_m)
        v.in_range(o, "pitch_deg", self.pitch_deg, -60.0, 89.0)
        v.in_range(o, "yaw_deg", self.yaw_deg, -180.0, 180.0)
        for f in ("forward_m", "left_m"):
            v.in_range(o, f, getattr(self, f), -20.0, 20.0)

    def resized(self, width_px: int, height_px: int) -> CameraConfig:
        return replace(self, width_px=width_px, height_px=height_px)


def udacity_rig(width_px: int = 320, height_px: int = 160, vfov_deg: float = 60.0) -> tuple[CameraConfig, ...]:
    """The Udacity simulator's three cameras: 1.2 m high, 1.0 m ahead, ~9.5° down, ±0.8 m apart."""
    common = dict(width_px=width_px, height_px=height_px, vfov_deg=vfov_deg, forward_m=1.0, height_m=1.2, pitch_deg=9.5)
    return (
        CameraConfig(name="center", left_m=0.0, **common),
        CameraConfig(name="left", left_m=0.8, **common),
        CameraConfig(name="right", left_m=-0.8, **common),
    )


def validate_rig(cameras: tuple[CameraConfig, ...]) -> None:
    if not cameras:
        raise ValueError("the camera rig needs at least one camera")
    names = [c.name for c in cameras]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ValueError(f"camera names must be unique, repeated: {dup}")


def select_cameras(cameras: tuple[CameraConfig, ...], names: tuple[str, ...] | list[str]) -> tuple[CameraConfig, ...]:
    """Cameras by name, in the order given; an unknown name lists the valid ones."""
    by_name = {c.name: c for c in cameras}
    for n in names:
        if n not in by_name:
            raise ValueError(f"unknown camera name {n!r}; valid names: {sorted(by_name)}")
    return tuple(by_name[n] for n in names)


class Camera:
    """Intrinsics, extrinsics and flat-ground projection of one mounted camera."""

    def __init__(self, config: CameraConfig) -> None:
        self.config = config
        w, h = config.width_px, config.height_px
        self.width, self.height = w, h
        fy = (h / 2) / math.tan(math.radians(config.vfov_deg) / 2)
        self.K = np.array([[fy, 0.0, (w - 1) / 2], [0.0, fy, (h - 1) / 2], [0.0, 0.0, 1.0]])
        pitch, yaw = math.radians(config.pitch_deg), math.radians(config.yaw_deg)
        # columns: the camera's x (right), y (down), z (optical axis) in car coordinates, before pitch/yaw
        base = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
        cp, sp = math.cos(pitch), math.sin(pitch)
        r_pitch = np.array([[1.0, 0.0, 0.0], [0.0, cp, sp], [0.0, -sp, cp]])  # optical axis tilts down
        cy_, sy_ = math.cos(yaw), math.sin(yaw)
        r_yaw = np.array([[cy_, -sy_, 0.0], [sy_, cy_, 0.0], [0.0, 0.0, 1.0]])
        self.R_car_from_cam = r_yaw @ base @ r_pitch
        self.position_car = np.array([config.forward_m, config.left_m, config.height_m])
        self.T_car_from_cam = np.eye(4)
        self.T_car_from_cam[:3, :3] = self.R_car_from_cam
        self.T_car_from_cam[:3, 3] = self.position_car
        rt = self.R_car_from_cam.T
        #: homography from ground points (X, Y, 1) in the car frame to pixels (u, v, 1)
        self.H_img_from_ground = self.K @ np.column_stack([rt[:, 0], rt[:, 1], -rt @ self.position_car])
        self.H_ground_from_img = np.linalg.inv(self.H_img_from_ground)
        # row of the horizon (rays parallel to the ground), valid for cameras without roll
        r = self.R_car_from_cam
        self.horizon_row = float(self.K[1, 2] - fy * r[2, 2] / r[2, 1]) if abs(r[2, 1]) > 1e-9 else -math.inf

    @property
    def name(self) -> str:
        return self.config.name

    @property
    def focal_px(self) -> float:
        return float(self.K[0, 0])

    def rays_car(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Unit-free ray directions (M, 3) in the car frame through pixels (u, v)."""
        d_cam = np.stack(
            [
                (np.asarray(u, float) - self.K[0, 2]) / self.K[0, 0],
                (np.asarray(v, float) - self.K[1, 2]) / self.K[1, 1],
                np.ones(np.shape(u)),
            ],
            axis=-1,
        )
        return d_cam @ self.R_car_from_cam.T

    def ground_from_pixel(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Ground points (M, 2) in the car frame seen at pixels; NaN above the horizon."""
        d = self.rays_car(u, v)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = -self.position_car[2] / d[..., 2]
        t = np.where(d[..., 2] < 0, t, np.nan)
        return self.position_car[:2] + d[..., :2] * t[..., None]

    def project_car(self, points_car: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Project car-frame points (M, 3) to pixels (M, 2); also returns depth along the optical axis."""
        p_cam = (np.asarray(points_car, float) - self.position_car) @ self.R_car_from_cam
        depth = p_cam[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = (p_cam[:, :2] / depth[:, None]) * np.diag(self.K)[:2] + self.K[:2, 2]
        return uv, depth

    def ground_distance_of_row(self, row: np.ndarray | float) -> np.ndarray:
        """Forward distance (m, along the camera's heading) of the ground line seen at an image row."""
        p = self.ground_from_pixel(np.full(np.shape(row), self.K[0, 2]), np.asarray(row, float))
        heading = np.array([math.cos(math.radians(self.config.yaw_deg)), math.sin(math.radians(self.config.yaw_deg))])
        return (p - self.position_car[:2]) @ heading
