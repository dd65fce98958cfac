"""The one preprocessing step shared by training and driving: crop, resize to 66×200, RGB → YUV.

Images are RGB uint8 everywhere in drivelab (the Udacity projects' BGR-in-training /
RGB-in-driving mix-up is a known silent bug); only :func:`read_rgb` touches OpenCV's BGR order.
"""

from __future__ import annotations

import os
from dataclasses import asdict, dataclass
from typing import Literal

import cv2
import numpy as np

from drivelab import _validate as v


@dataclass(frozen=True)
class PreprocessConfig:
    """Crop rows [top, bottom) as fractions of the height (60..135 of 160 by default), resize, convert."""

    crop_top: float = 60 / 160
    crop_bottom: float = 135 / 160
    width_px: int = 200
    height_px: int = 66
    color: Literal["yuv", "rgb"] = "yuv"

    def __post_init__(self) -> None:
        o = "PreprocessConfig"
        v.in_range(o, "crop_top", self.crop_top, 0.0, 1.0)
        v.in_range(o, "crop_bottom", self.crop_bottom, self.crop_top + 1e-3, 1.0)
        v.one_of(o, "color", self.color, ("yuv", "rgb"))
        for f in ("width_px", "height_px"):
            if not isinstance(getattr(self, f), int) or getattr(self, f) < 8:
                raise ValueError(f"{o}.{f} must be an integer >= 8, got {getattr(self, f)!r}")

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> PreprocessConfig:
        return cls(**d)


def read_rgb(path: str | os.PathLike[str]) -> np.ndarray:
    """An image file as RGB uint8; a clear error (naming the file) when it cannot be decoded."""
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise OSError(f"cannot read image {path} (missing, truncated or not an image)")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def crop_rows(height: int, config: PreprocessConfig) -> tuple[int, int]:
    return int(round(config.crop_top * height)), int(round(config.crop_bottom * height))


def crop_resize(img_rgb: np.ndarray, config: PreprocessConfig | None = None) -> np.ndarray:
    """Crop sky and hood, resize to the model's input size; still RGB."""
    cfg = config or PreprocessConfig()
    if img_rgb.ndim != 3 or img_rgb.shape[2] != 3 or img_rgb.dtype != np.uint8:
        raise ValueError(f"preprocess expects an (H, W, 3) uint8 RGB image, got {img_rgb.shape} {img_rgb.dtype}")
    top, bottom = crop_rows(img_rgb.shape[0], cfg)
    return cv2.resize(img_rgb[top:bottom], (cfg.width_px, cfg.height_px), interpolation=cv2.INTER_AREA)


def output_from_frame(height: int, width: int, config: PreprocessConfig) -> np.ndarray:
    """3×3 affine from full-frame pixels to model-input pixels (crop + resize, pixel centers at integers)."""
    top, bottom = crop_rows(height, config)
    sx, sy = config.width_px / width, config.height_px / (bottom - top)
    return np.array([[sx, 0.0, 0.5 * sx - 0.5], [0.0, sy, (0.5 - top) * sy - 0.5], [0.0, 0.0, 1.0]])


def to_model_colors(img_rgb: np.ndarray, config: PreprocessConfig | None = None) -> np.ndarray:
    cfg = config or PreprocessConfig()
    return cv2.cvtColor(img_rgb, cv2.COLOR_RGB2YUV) if cfg.color == "yuv" else img_rgb


def preprocess(img_rgb: np.ndarray, config: PreprocessConfig | None = None) -> np.ndarray:
    """(H, W, 3) RGB uint8 -> (66, 200, 3) uint8 in the model's colour space."""
    return to_model_colors(crop_resize(img_rgb, config), config)
