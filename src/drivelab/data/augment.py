"""The paper's augmentations: side cameras, flat-ground viewpoint shifts, and photometric ones.

Label corrections follow NVIDIA's rule: the command that would bring the car back to the lane
center, with the lane's heading, within ``recovery_s`` (2 s) at the recorded speed. We use the
cubic path y(x) from (offset, heading error) to (0, 0) over the distance D = v · 2 s; its
initial curvature is ``-(6 · offset + 4 · D · tan(heading)) / D²`` (left +), which is added to
the recorded command's curvature. Every function takes a ``numpy.random.Generator``: the same
seed gives the same augmented sample.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import cv2
import numpy as np

from drivelab import _validate as v
from drivelab.data.preprocess import PreprocessConfig, crop_resize, output_from_frame, to_model_colors
from drivelab.data.udacity import RecordingMeta
from drivelab.sim.camera import Camera, udacity_rig
from drivelab.sim.vehicle import SteeringGeometry, VehicleConfig
from drivelab.types import MPH_TO_MPS


def recovery_curvature(
    offset_m: float, heading_rad: float, speed_mps: float, recovery_s: float = 2.0, min_distance_m: float = 5.0
) -> float:
    """Curvature (1/m, left +) that starts the return from a lateral offset and heading error (left +)."""
    d = max(speed_mps * recovery_s, min_distance_m)
    return -(6.0 * offset_m + 4.0 * d * math.tan(heading_rad)) / d**2


def corrected_steering(
    geometry: SteeringGeometry, steering: float, offset_m: float, heading_rad: float, speed_mps: float, recovery_s: float = 2.0
) -> float:
    """The command for a car displaced by (offset, heading) from where ``steering`` was recorded."""
    k_right = geometry.curvature(steering) - recovery_curvature(offset_m, heading_rad, speed_mps, recovery_s)
    return geometry.steering(k_right)


# --- flat-ground viewpoint transform ---------------------------------------------------------


def viewpoint_homographies(camera: Camera, shift_m: float, yaw_rad: float) -> tuple[np.ndarray, np.ndarray]:
    """Homographies mapping pixels of the camera on a car moved by (shift left +, yaw left +) to the
    original camera's pixels: one for the ground plane, one for points at infinity (above the horizon)."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    r_move = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    r_new = r_move @ camera.R_car_from_cam
    p_new = r_move @ camera.position_car + np.array([0.0, shift_m, 0.0])
    rt = r_new.T
    h_new = camera.K @ np.column_stack([rt[:, 0], rt[:, 1], -rt @ p_new])
    ground = camera.H_img_from_ground @ np.linalg.inv(h_new)
    k_inv = np.linalg.inv(camera.K)
    sky = camera.K @ camera.R_car_from_cam.T @ r_new @ k_inv
    return ground / ground[2, 2], sky / sky[2, 2]


def shift_viewpoint(img: np.ndarray, camera: Camera, shift_m: float, yaw_rad: float, border: int = cv2.BORDER_REPLICATE) -> np.ndarray:
    """The frame the camera would see from a car moved by (shift, yaw), assuming that everything
    below the horizon lies on flat ground and everything above it is infinitely far away."""
    if img.shape[:2] != (camera.height, camera.width):
        raise ValueError(f"image {img.shape[:2]} does not match camera {camera.name!r} ({camera.height}, {camera.width})")
    h_ground, h_sky = viewpoint_homographies(camera, shift_m, yaw_rad)
    h, w = img.shape[:2]
    split = int(np.clip(math.floor(camera.horizon_row) + 1, 0, h))
    out = np.empty_like(img)
    flags = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
    if split > 0:
        cv2.warpPerspective(img, h_sky, (w, split), dst=out[:split], flags=flags, borderMode=border)
    if split < h:
        shifted = h_ground @ np.array([[1.0, 0, 0], [0, 1.0, split], [0, 0, 1.0]])
        cv2.warpPerspective(img, shifted, (w, h - split), dst=out[split:], flags=flags, borderMode=border)
    return out


def valid_mask(camera: Camera, shift_m: float, yaw_rad: float) -> np.ndarray:
    """Pixels of :func:`shift_viewpoint`'s output that come from inside the original frame."""
    ones = np.full((camera.height, camera.width, 3), 255, np.uint8)
    return shift_viewpoint(ones, camera, shift_m, yaw_rad, border=cv2.BORDER_CONSTANT)[..., 0] == 255


def rig_cameras(meta: RecordingMeta | None, width: int = 320, height: int = 160) -> dict[str, Camera]:
    """Cameras of a recording: from drivelab.json when present, else the Udacity rig at the image size."""
    if meta is not None and meta.cameras:
        return {name: Camera(conf) for name, conf in meta.cameras.items()}
    return {c.name: Camera(c) for c in udacity_rig(width, height)}


# --- photometric and geometric image augmentations --------------------------------------------


def flip(img: np.ndarray, steering: float) -> tuple[np.ndarray, float]:
    return cv2.flip(img, 1), -steering


def brightness(img: np.ndarray, rng: np.random.Generator, low: float = 0.7, high: float = 1.3) -> np.ndarray:
    """Scale brightness (HSV's value, hence all channels alike); saturated at 255, never wrapped around."""
    return cv2.convertScaleAbs(img, alpha=float(rng.uniform(low, high)))


def shadow(img: np.ndarray, rng: np.random.Generator, low: float = 0.4, high: float = 0.8) -> np.ndarray:
    """Darken one side of a random line across the image by a factor in [low, high]."""
    h, w = img.shape[:2]
    x1, x2 = rng.uniform(0, w, 2)
    # the polygon left of the line from (x1, 0) to (x2, h), or the one right of it
    poly = [(0, 0), (x1, 0), (x2, h), (0, h)] if rng.random() < 0.5 else [(x1, 0), (w, 0), (w, h), (x2, h)]
    mask = np.zeros((h, w), np.uint8)
    cv2.fillPoly(mask, [np.round(np.array(poly) * 16).astype(np.int32)], 1, cv2.LINE_8, shift=4)
    out = img.copy()
    cv2.copyTo(cv2.convertScaleAbs(img, alpha=float(rng.uniform(low, high))), mask, out)
    return out


def translate(
    img: np.ndarray, steering: float, rng: np.random.Generator, range_x: float = 100, range_y: float = 10, per_px: float = 0.002
) -> tuple[np.ndarray, float]:
    """The Udacity projects' random shift: x in [-range_x/2, range_x/2) px, steering + 0.002 per px."""
    tx = range_x * (rng.random() - 0.5)
    ty = range_y * (rng.random() - 0.5)
    m = np.array([[1.0, 0.0, tx], [0.0, 1.0, ty]])
    out = cv2.warpAffine(img, m, (img.shape[1], img.shape[0]), borderMode=cv2.BORDER_REPLICATE)
    return out, max(-1.0, min(1.0, steering + tx * per_px))


@dataclass(frozen=True)
class AugmentConfig:
    side_cameras: bool = True  #: pick center, left or right with equal probability
    side_correction: Literal["geometric"] | float = "geometric"  #: or a fixed value such as Udacity's 0.2
    viewpoint_prob: float = 0.5
    shift_std_m: float = 0.35  #: lateral shift ~ N(0, σ), clipped at 2.5 σ
    yaw_std_deg: float = 2.0  #: rotation ~ N(0, σ), clipped at 2.5 σ
    recovery_s: float = 2.0
    flip_prob: float = 0.5
    brightness_prob: float = 0.5
    brightness_range: tuple[float, float] = (0.7, 1.3)
    shadow_prob: float = 0.3
    shadow_range: tuple[float, float] = (0.4, 0.8)
    translate_prob: float = 0.0  #: the Udacity projects' random translation (off by default)

    def __post_init__(self) -> None:
        o = "AugmentConfig"
        for f in ("viewpoint_prob", "flip_prob", "brightness_prob", "shadow_prob", "translate_prob"):
            v.in_range(o, f, getattr(self, f), 0.0, 1.0)
        v.non_negative(o, "shift_std_m", self.shift_std_m)
        v.non_negative(o, "yaw_std_deg", self.yaw_std_deg)
        v.positive(o, "recovery_s", self.recovery_s)
        if self.side_correction != "geometric" and not isinstance(self.side_correction, (int, float)):
            raise ValueError(f"{o}.side_correction must be 'geometric' or a number, got {self.side_correction!r}")


class Augmenter:
    """Turns a recorded row into one augmented (image, steering) training sample."""

    def __init__(
        self, config: AugmentConfig | None = None, cameras: dict[str, Camera] | None = None, vehicle: VehicleConfig | None = None
    ) -> None:
        self.config = config or AugmentConfig()
        self.cameras = cameras or rig_cameras(None)
        self.geometry = SteeringGeometry(vehicle)

    def choose_camera(self, available: list[str], rng: np.random.Generator) -> str:
        if self.config.side_cameras and len(available) > 1:
            return available[int(rng.integers(len(available)))]
        return "center" if "center" in available else available[0]

    def side_camera_steering(self, camera: str, steering: float, speed_mps: float) -> float:
        cfg = self.config
        if camera == "center":
            return steering
        offset = (
            self.cameras[camera].config.left_m - self.cameras["center"].config.left_m
            if camera in self.cameras
            else (0.8 if camera == "left" else -0.8)
        )
        if cfg.side_correction == "geometric":
            return corrected_steering(self.geometry, steering, offset, 0.0, speed_mps, cfg.recovery_s)
        return max(-1.0, min(1.0, steering + math.copysign(float(cfg.side_correction), offset)))  # left camera: + (steer right)

    def __call__(
        self, img: np.ndarray, camera: str, steering: float, speed_mph: float, rng: np.random.Generator, pre: PreprocessConfig | None = None
    ) -> tuple[np.ndarray, float]:
        """A full RGB frame of ``camera`` -> (augmented model input in ``pre``'s size and colours, label).

        The viewpoint shift is composed with the crop and resize into one warp straight to the
        model's input size; the photometric augmentations then run on the small image.
        """
        small, steering, _ = self.augment(img, camera, steering, speed_mph, rng, pre)
        return small, steering

    def augment(
        self, img: np.ndarray, camera: str, steering: float, speed_mph: float, rng: np.random.Generator, pre: PreprocessConfig | None = None
    ) -> tuple[np.ndarray, float, bool]:
        """As :meth:`__call__`, and whether the sample was flipped (a flipped left turn is a right turn)."""
        cfg, pre = self.config, pre or PreprocessConfig()
        speed = speed_mph * MPH_TO_MPS
        steering = self.side_camera_steering(camera, steering, speed)
        if cfg.translate_prob and rng.random() < cfg.translate_prob:
            img, steering = translate(img, steering, rng)
        if cfg.viewpoint_prob and rng.random() < cfg.viewpoint_prob and camera in self.cameras:
            shift = float(np.clip(rng.normal(0, cfg.shift_std_m), -2.5 * cfg.shift_std_m, 2.5 * cfg.shift_std_m))
            yaw_std = math.radians(cfg.yaw_std_deg)
            yaw = float(np.clip(rng.normal(0, yaw_std), -2.5 * yaw_std, 2.5 * yaw_std))
            small = _shifted_input(img, self.cameras[camera], shift, yaw, pre)
            steering = corrected_steering(self.geometry, steering, shift, yaw, speed, cfg.recovery_s)
        else:
            small = crop_resize(img, pre)
        flipped = bool(cfg.flip_prob and rng.random() < cfg.flip_prob)
        if flipped:
            small, steering = flip(small, steering)
        if cfg.brightness_prob and rng.random() < cfg.brightness_prob:
            small = brightness(small, rng, *cfg.brightness_range)
        if cfg.shadow_prob and rng.random() < cfg.shadow_prob:
            small = shadow(small, rng, *cfg.shadow_range)
        return to_model_colors(small, pre), steering, flipped


def _shifted_input(img: np.ndarray, camera: Camera, shift_m: float, yaw_rad: float, pre: PreprocessConfig) -> np.ndarray:
    """crop_resize(shift_viewpoint(img)) in one warp per region (ground rows, and sky rows if the crop keeps any)."""
    h, w = img.shape[:2]
    if (h, w) != (camera.height, camera.width):
        raise ValueError(f"image {(h, w)} does not match camera {camera.name!r} ({camera.height}, {camera.width})")
    h_ground, h_sky = viewpoint_homographies(camera, shift_m, yaw_rad)
    frame_from_out = np.linalg.inv(output_from_frame(h, w, pre))
    out = np.empty((pre.height_px, pre.width_px, 3), np.uint8)
    # output rows whose full-frame row lies above the horizon see the sky
    rows_full = frame_from_out[1, 1] * np.arange(pre.height_px) + frame_from_out[1, 2]
    split = int(np.searchsorted(rows_full, camera.horizon_row, side="right"))
    flags = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
    for r0, r1, hom in ((0, split, h_sky), (split, pre.height_px, h_ground)):
        if r1 > r0:
            m = hom @ frame_from_out @ np.array([[1.0, 0, 0], [0, 1.0, r0], [0, 0, 1.0]])
            cv2.warpPerspective(img, m, (pre.width_px, r1 - r0), dst=out[r0:r1], flags=flags, borderMode=cv2.BORDER_REPLICATE)
    return out
