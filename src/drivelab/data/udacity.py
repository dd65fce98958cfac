"""The Udacity simulator's recording format: ``driving_log.csv`` + ``IMG/``.

7 columns, no header: ``center,left,right,steering,throttle,brake,speed``; steering in [-1, 1]
(positive = right), throttle and brake in [0, 1], speed in mph; images are JPEG files named
``IMG/{center|left|right}_yyyy_MM_dd_HH_mm_ss_fff.jpg`` (local time, milliseconds).
"""

from __future__ import annotations

import json
import math
import os
import re
from dataclasses import dataclass, field
from datetime import datetime, timedelta
from pathlib import Path

from drivelab.errors import FileFormatError
from drivelab.sim.camera import CameraConfig

COLUMNS = ("center", "left", "right", "steering", "throttle", "brake", "speed")
IMAGE_COLUMNS = ("center", "left", "right")
NUMERIC_COLUMNS = ("steering", "throttle", "brake", "speed")
LOG_NAME = "driving_log.csv"
IMG_DIR = "IMG"
GROUND_TRUTH_NAME = "ground_truth.csv"
META_NAME = "drivelab.json"
OBSTACLES_NAME = "obstacles.csv"  #: drivelab's obstacle labels, one row per recorded frame of a drive with obstacles
#: the nearest obstacle on the car's lane ahead (within 60 m): in_path 0 leaves kind empty and the distances nan
OBSTACLE_COLUMNS = ("center", "track", "time_s", "scenario", "scenario_seed", "in_path", "kind", "distance_m", "lateral_m")
GROUND_TRUTH_COLUMNS = (
    "center",
    "track",
    "time_s",
    "lateral_offset_m",
    "heading_error_rad",
    "curvature_inv_m",
    "lane_curvature_inv_m",
    "x_m",
    "y_m",
    "yaw_rad",
    "speed_mps",
    "executed_steering",
    "command",
)
#: a route's high-level command as ``ground_truth.csv`` writes it: CARLA 0.8's codes (2 on a loop)
COMMAND_CODES = {"follow": 2, "left": 3, "right": 4, "straight": 5}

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


def shift_stamp(name: str, by: timedelta) -> str:
    """An image file name with its time moved by ``by`` (``center_2000_01_01_00_00_01_500.jpg`` -> ``center_..._02_500.jpg``)."""
    m = _STAMP.search(name)
    when = stamp_of(name)
    if m is None or when is None or m.start() < 1 or name[m.start() - 1] != "_":
        raise ValueError(f"not an image name with a time (camera_yyyy_MM_dd_HH_mm_ss_fff.jpg): {name!r}")
    return image_name(name[: m.start() - 1], when + by)


def fmt(value: float) -> str:
    """A float as the log writes it: '.' as decimal point whatever the locale, no exponent noise."""
    text = repr(round(float(value), 7))
    return "0" if text in ("0.0", "-0.0") else text


def read_json_object(path: str | os.PathLike[str], what: str) -> dict:
    """A JSON file that must hold an object; any problem is one error naming the file and what is wrong."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except UnicodeDecodeError as e:
        raise FileFormatError(p, f"not a {what}: not UTF-8 text ({e.reason} at byte {e.start})") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as e:
        raise FileFormatError(p, f"not a valid {what}: invalid JSON at line {e.lineno}, column {e.colno}: {e.msg}") from None
    if not isinstance(data, dict):
        raise FileFormatError(p, f"not a valid {what}: expected a JSON object, got {type(data).__name__}")
    return data


@dataclass(frozen=True)
class RecordingMeta:
    """``drivelab.json``: what a drivelab recording adds beside the Udacity log (rig, rate, tracks, settings)."""

    path: str
    raw: dict = field(repr=False)  #: the whole document (kept when a recording appends to it)
    fps: float | None
    cameras: dict[str, CameraConfig]  #: the rig as recorded, by camera name
    tracks: tuple[int, ...]
    simulator_version: str | None

    @classmethod
    def read(cls, path: str | os.PathLike[str]) -> RecordingMeta:
        raw = read_json_object(path, f"drivelab recording description ({META_NAME})")

        def bad(problem: str) -> FileFormatError:
            return FileFormatError(path, f"{problem} (delete or fix {META_NAME}; the driving log itself does not need it)")

        fps = raw.get("fps")
        if fps is not None and not (isinstance(fps, (int, float)) and math.isfinite(fps) and fps > 0):
            raise bad(f"field 'fps' must be a positive number, got {fps!r}")
        cams_raw = raw.get("cameras", {})
        if not isinstance(cams_raw, dict):
            raise bad(f"field 'cameras' must be an object of camera name -> {{'config': ...}}, got {type(cams_raw).__name__}")
        cameras = {}
        for name, c in cams_raw.items():
            conf = c.get("config") if isinstance(c, dict) else None
            if not isinstance(conf, dict):
                raise bad(f"field 'cameras.{name}.config' must be an object")
            try:
                cameras[name] = CameraConfig(**conf)
            except (TypeError, ValueError) as e:
                raise bad(f"field 'cameras.{name}.config': {e}") from None
        tracks = raw.get("tracks", [])
        if not isinstance(tracks, list) or not all(isinstance(t, int) for t in tracks):
            raise bad(f"field 'tracks' must be a list of track seeds, got {tracks!r}")
        return cls(os.fspath(path), raw, float(fps) if fps is not None else None, cameras, tuple(tracks), raw.get("simulator_version"))
