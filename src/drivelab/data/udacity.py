"""The Udacity simulator's recording format: ``driving_log.csv`` + ``IMG/``.

7 columns, no header: ``center,left,right,steering,throttle,brake,speed``; steering in [-1, 1]
(positive = right), throttle and brake in [0, 1], speed in mph; images are JPEG files named
``IMG/{center|left|right}_yyyy_MM_dd_HH_mm_ss_fff.jpg`` (local time, milliseconds).
"""

from __future__ import annotations

import re
from datetime import datetime

COLUMNS = ("center", "left", "right", "steering", "throttle", "brake", "speed")
IMAGE_COLUMNS = ("center", "left", "right")
NUMERIC_COLUMNS = ("steering", "throttle", "brake", "speed")
LOG_NAME = "driving_log.csv"
IMG_DIR = "IMG"
GROUND_TRUTH_NAME = "ground_truth.csv"
META_NAME = "drivelab.json"
GROUND_TRUTH_COLUMNS = ("center", "track", "time_s", "lateral_offset_m", "heading_error_rad", "curvature_inv_m",
                        "lane_curvature_inv_m", "x_m", "y_m", "yaw_rad", "speed_mps", "executed_steering")

_STAMP = re.compile(r"(\d{4})_(\d{2})_(\d{2})_(\d{2})_(\d{2})_(\d{2})_(\d{3})")


def image_name(camera: str, when: datetime) -> str:
    """``center_2016_12_01_13_30_48_287.jpg`` for a camera and a time."""
    return f"{camera}_{when:%Y_%m_%d_%H_%M_%S}_{when.microsecond // 1000:03d}.jpg"


def stamp_of(name: str) -> datetime | None:
    """The time encoded in an image file name, or None."""
    m = _STAMP.search(name)
    if not m:
        return None
    y, mo, d, h, mi, s, ms = (int(g) for g in m.groups())
    try:
        return datetime(y, mo, d, h, mi, s, ms * 1000)
    except ValueError:
        return None


def fmt(value: float) -> str:
    """A float as the log writes it: '.' as decimal point whatever the locale, no exponent noise."""
    text = repr(round(float(value), 7))
    return "0" if text in ("0.0", "-0.0") else text
