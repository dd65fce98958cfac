"""Writing recordings in the Udacity simulator's format, plus drivelab's ground truth.

The drive loop's recorder part (:class:`drivelab.driving.parts.RecorderPart`) hands this
writer the frames, the label and the ground truth of each step it records.

Writes, per recorded frame: the JPEG images (each to a temporary name, then renamed, so a file
under its final name is always complete), a row of ``ground_truth.csv``, and last a row of
``driving_log.csv``, flushed. A recording killed at any moment (Ctrl-C or ``kill -9``) thus
leaves a valid log whose every row has its images. JPEG encoding and file writes run on a
background thread (OpenCV releases the GIL) while the main thread simulates and renders.
"""

from __future__ import annotations

import csv
import json
import os
import queue
import threading
from dataclasses import asdict
from datetime import datetime, timedelta
from pathlib import Path
from typing import TextIO

import cv2
import numpy as np

from drivelab._io import atomic_write_bytes, atomic_write_text
from drivelab.data.udacity import (
    COMMAND_CODES,
    GROUND_TRUTH_COLUMNS,
    GROUND_TRUTH_NAME,
    IMG_DIR,
    LOG_NAME,
    META_NAME,
    OBSTACLE_COLUMNS,
    OBSTACLES_NAME,
    RecordingMeta,
    fmt,
    image_name,
    stamp_of,
)
from drivelab.errors import FileFormatError
from drivelab.sim.avoidance import nearest_in_path
from drivelab.sim.simulator import SIM_VERSION, GroundTruth, Simulator
from drivelab.types import MPH_TO_MPS, Controls


def camera_meta(sim: Simulator) -> dict[str, dict]:
    """Intrinsics and extrinsics of every camera, as the data and cloning stages need them."""
    out = {}
    for name, cam in sim.cameras.items():
        out[name] = {"config": asdict(cam.config), "K": cam.K.tolist(), "T_car_from_cam": cam.T_car_from_cam.tolist()}
    return out


def drop_partial_row(path: Path) -> None:
    """A log cut mid-row by a kill ends without a newline: drop that partial row before appending."""
    if not path.exists() or path.stat().st_size == 0:
        return
    with open(path, "rb+") as f:
        data = f.read()
        if not data.endswith(b"\n"):
            f.truncate(data.rfind(b"\n") + 1)


def require_header(path: Path, header: str) -> None:
    """A drivelab CSV that exists must have ``header``: rows of other columns would be unreadable under it."""
    if not path.exists() or path.stat().st_size == 0:
        return
    with open(path, encoding="utf-8", newline="") as f:
        found = f.readline().rstrip("\r\n")
    if found != header:
        raise FileFormatError(path, f"its columns are {found!r}, and this drivelab writes {header!r}: record into a new folder")


def open_for_append(path: Path, header: str | None, same_header: bool = False) -> TextIO:
    """A CSV opened to append rows: a partial last row (a killed run) dropped, ``header`` written if the file is new.

    ``same_header``: a file that exists must have that header (drivelab's own files: rows of other columns would be
    unreadable under it)."""
    new = not path.exists() or path.stat().st_size == 0
    if same_header and header is not None:
        require_header(path, header)
    drop_partial_row(path)
    f = open(path, "a", newline="", encoding="utf-8")  # noqa: SIM115 - closed by the recorder
    if header is not None and new:
        f.write(header + "\n")
        f.flush()
    return f


def image_prefix(folder: Path, relative_paths: bool) -> str:
    """What a log's image paths start with: ``IMG/`` (relative, as Udacity's sample data) or the folder's absolute
    ``IMG`` path (as the simulator writes them)."""
    return f"{IMG_DIR}/" if relative_paths else str((folder / IMG_DIR).resolve()) + os.sep


def latest_stamp(folder: Path) -> datetime | None:
    """The latest time in the names of ``folder/IMG``'s images (None: none yet); half-written images of a killed
    recording (``.NAME.tmp``, which no row names) are deleted."""
    img_dir = folder / IMG_DIR
    for name in os.listdir(img_dir):
        if name.startswith(".") and name.endswith(".tmp"):
            os.unlink(img_dir / name)
    stamps = [stamp_of(n) for n in os.listdir(img_dir)]
    stamps = [s for s in stamps if s is not None]
    return max(stamps) if stamps else None


def start_clock(folder: Path, clock_start: datetime) -> datetime:
    """The clock of a recording appended to ``folder``: ``clock_start``, or 2 s after the folder's latest image where
    that is not earlier (names stay unique and in order). Creates ``folder/IMG``."""
    (folder / IMG_DIR).mkdir(parents=True, exist_ok=True)
    latest = latest_stamp(folder)
    if latest is not None and clock_start <= latest:
        return latest + timedelta(seconds=2)
    return clock_start


class Recorder:
    """Writes frames at ``fps`` to a Udacity-style folder (appending); fed by the drive loop's recorder part."""

    def __init__(
        self,
        out_dir: str | os.PathLike[str],
        cameras: tuple[str, ...] = ("center", "left", "right"),
        fps: float = 30.0,
        header: bool = False,
        jpeg_quality: int = 90,
        clock_start: datetime | None = None,
        queue_size: int = 64,
        relative_paths: bool = False,
    ) -> None:
        if not 0 < fps <= 1000:
            raise ValueError(f"fps must be in (0, 1000], got {fps}")
        if not cameras:
            raise ValueError("record at least one camera")
        self.out = Path(out_dir)
        (self.out / IMG_DIR).mkdir(parents=True, exist_ok=True)
        self.cameras, self.fps, self.quality = tuple(cameras), fps, int(jpeg_quality)
        # the simulator writes absolute paths; relative ones (IMG/...) are like Udacity's sample data
        self._img_prefix = image_prefix(self.out, relative_paths)
        # the ground truth first: an old file is refused before anything is written
        self._gt = open_for_append(self.out / GROUND_TRUTH_NAME, ",".join(GROUND_TRUTH_COLUMNS), same_header=True)
        self._log = open_for_append(self.out / LOG_NAME, "center,left,right,steering,throttle,brake,speed" if header else None)
        # file names carry a clock that advances with simulated time, so they are unique per frame
        # even though the simulator runs far faster than real time; appended recordings start later
        self._clock = start_clock(self.out, clock_start or datetime.now().replace(microsecond=0))
        self._last_when: datetime | None = None
        self._next_t = 0.0
        self.rows = 0
        self._obstacles = None  # obstacles.csv, opened by the first frame of a drive with obstacles
        self._queue: queue.Queue = queue.Queue(maxsize=queue_size)
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._writer, name="drivelab-recorder", daemon=True)
        self._thread.start()

    def start_track(self, sim: Simulator, settings: dict) -> None:
        """Called once per recorded drive: writes ``drivelab.json`` (atomically) with the rig and the track."""
        self._next_t = 0.0
        if self._last_when is not None:  # the next drive's clock starts after the previous one's last frame
            self._clock = max(self._clock, self._last_when + timedelta(seconds=2))
        meta_path = self.out / META_NAME
        meta = RecordingMeta.read(meta_path).raw if meta_path.exists() else {"format": "udacity-driving-log", "recordings": []}
        meta.update(
            {
                "simulator": "drivelab",
                "simulator_version": SIM_VERSION,
                "fps": self.fps,
                "cameras": camera_meta(sim),
                "dt_s": sim.config.dt_s,
                "track_config": asdict(sim.config.track),
                "world_config": asdict(sim.config.world),
                "scenario": {"name": sim.scenario.name, "seed": sim.scenario.seed, "obstacles": len(sim.scenario)},
            }
        )
        meta.setdefault("recordings", []).append(
            {"track": sim.track_seed, "started": self._clock.isoformat(timespec="milliseconds"), **settings}
        )
        meta["tracks"] = sorted({r["track"] for r in meta["recordings"]})
        atomic_write_text(meta_path, json.dumps(meta, indent=2))

    def due(self, time_s: float) -> bool:
        """Whether the frame at simulated time ``time_s`` is one to record (``fps`` frames per simulated second)."""
        return time_s + 1e-9 >= self._next_t

    def write(self, sim: Simulator, gt: GroundTruth, frames: dict[str, np.ndarray], label: Controls, executed: Controls) -> None:
        """Record one frame: the images of ``self.cameras``, the ``label`` as the log's command, and the ground truth."""
        if self._error is not None:
            raise RuntimeError(f"recording to {self.out} failed") from self._error
        self._next_t += 1.0 / self.fps
        when = self._clock + timedelta(seconds=gt.time_s)
        self._last_when = when
        frames = {c: frames[c] for c in self.cameras}
        names = {c: image_name(c, when) for c in self.cameras}
        curvature = sim.vehicle.curvature_inv_m(label.steering)
        row = [self._img_prefix + names[c] if c in names else "" for c in ("center", "left", "right")]
        log_row = row + [fmt(label.steering), fmt(label.throttle), fmt(label.brake), fmt(gt.speed_mps / MPH_TO_MPS)]
        gt_row = [
            row[0] or row[1] or row[2],
            str(sim.track_seed),
            fmt(gt.time_s),
            fmt(gt.lateral_offset_m),
            fmt(gt.heading_error_rad),
            fmt(curvature),
            fmt(gt.lane_curvature_inv_m),
            fmt(gt.x_m),
            fmt(gt.y_m),
            fmt(gt.yaw_rad),
            fmt(gt.speed_mps),
            fmt(executed.steering),
            str(COMMAND_CODES[gt.command]),
        ]
        ob_row = self._obstacle_row(sim, gt, gt_row[0]) if sim.scenario.obstacles else None
        self._queue.put((frames, names, log_row, gt_row, ob_row))

    def _obstacle_row(self, sim: Simulator, gt: GroundTruth, center: str) -> list[str]:
        """The label of the nearest in-path obstacle (ground truth) for ``obstacles.csv``; the file is created on first use."""
        if self._obstacles is None:
            self._obstacles = open_for_append(self.out / OBSTACLES_NAME, ",".join(OBSTACLE_COLUMNS), same_header=True)
        o = nearest_in_path(sim.track, sim.scenario, gt, sim.config.vehicle)
        head = [
            center,
            str(sim.track_seed),
            fmt(gt.time_s),
            sim.scenario.name,
            str(sim.scenario.seed if sim.scenario.seed is not None else ""),
        ]
        if o is None:
            return head + ["0", "", "nan", "nan"]
        return head + ["1", o.kind, fmt(max(o.distance_m, 0.0)), fmt(o.lateral_m - gt.lateral_offset_m)]

    def _writer(self) -> None:
        params = [cv2.IMWRITE_JPEG_QUALITY, self.quality]
        img_dir = os.path.join(self.out, IMG_DIR)
        log_w, gt_w = csv.writer(self._log, lineterminator="\n"), csv.writer(self._gt, lineterminator="\n")
        while True:
            item = self._queue.get()
            if item is None:
                return
            if self._error is not None:
                continue  # drain after a failure
            try:
                frames, names, log_row, gt_row, ob_row = item
                for cam, img in frames.items():
                    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(img, cv2.COLOR_RGB2BGR), params)
                    if not ok:
                        raise OSError(f"JPEG encoding failed for {names[cam]}")
                    atomic_write_bytes(os.path.join(img_dir, names[cam]), buf)
                gt_w.writerow(gt_row)
                self._gt.flush()
                if ob_row is not None and self._obstacles is not None:
                    csv.writer(self._obstacles, lineterminator="\n").writerow(ob_row)
                    self._obstacles.flush()
                log_w.writerow(log_row)  # last: a row appears only once everything it names is on disk
                self._log.flush()
                self.rows += 1
            except BaseException as e:  # reported on the main thread at the next step or at close
                self._error = e

    def close(self) -> None:
        if self._thread.is_alive():
            self._queue.put(None)
            self._thread.join()
        self._log.close()
        self._gt.close()
        if self._obstacles is not None:
            self._obstacles.close()
        if self._error is not None:
            raise RuntimeError(f"recording to {self.out} failed") from self._error
