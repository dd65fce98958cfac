"""``serve --record DIR``: what was driven over the socket, as a Udacity-format log.

``DIR/driving_log.csv`` (7 columns, no header, absolute image paths, mph) and ``DIR/IMG/center_*.jpg``.
Each frame is written as the JPEG bytes the simulator sent (no re-encoding), first under a
temporary name and then renamed, and its row is appended and flushed only after that, so a
server killed at any moment leaves a log whose every row has its image. The steering and
throttle columns are the command the server sent for that frame (a negative throttle, which
brakes, goes to the brake column); speed is the simulator's. Writes run on a background
thread so the reply is not held up by the disk.
"""

from __future__ import annotations

import csv
import logging
import os
import queue
import threading
from datetime import datetime, timedelta
from pathlib import Path

from drivelab._io import atomic_write_bytes
from drivelab.data.record import drop_partial_row
from drivelab.data.udacity import IMG_DIR, LOG_NAME, fmt, image_name

log = logging.getLogger("drivelab.bridge")


class DriveLogWriter:
    """Appends frames and the commands sent for them to ``out_dir`` (created if missing)."""

    def __init__(self, out_dir: str | os.PathLike[str], queue_size: int = 256) -> None:
        self.out = Path(out_dir)
        self.img_dir = self.out / IMG_DIR
        self.img_dir.mkdir(parents=True, exist_ok=True)
        self._prefix = str(self.img_dir.resolve()) + os.sep
        log_path = self.out / LOG_NAME
        drop_partial_row(log_path)
        self._log = open(log_path, "a", newline="", encoding="utf-8")
        self._csv = csv.writer(self._log, lineterminator="\n")
        self._last_when: datetime | None = None
        self.rows = 0
        self.dropped = 0
        self._queue: queue.Queue = queue.Queue(maxsize=queue_size)
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="drivelab-bridge-record", daemon=True)
        self._thread.start()

    def _name(self) -> str:
        """A file name from the local clock, at least 1 ms after the previous one (names must be unique per frame)."""
        when = datetime.now()
        if self._last_when is not None and when <= self._last_when + timedelta(microseconds=999):
            when = self._last_when + timedelta(milliseconds=1)
        when = when.replace(microsecond=when.microsecond // 1000 * 1000)
        self._last_when = when
        return image_name("center", when)

    def add(self, image_jpeg: bytes, steering: float, throttle: float, speed_mph: float) -> None:
        """Queue one frame (called on the server's event loop: never blocks; a full queue drops the frame, counted)."""
        if self._error is not None:
            raise RuntimeError(f"recording to {self.out} failed: {self._error}") from self._error
        name = self._name()
        row = [self._prefix + name, "", "", fmt(steering), fmt(max(throttle, 0.0)), fmt(max(-throttle, 0.0)), fmt(speed_mph)]
        try:
            self._queue.put_nowait((name, image_jpeg, row))
        except queue.Full:
            self.dropped += 1

    def _run(self) -> None:
        while True:
            item = self._queue.get()
            if item is None:
                return
            if self._error is not None:
                continue
            name, data, row = item
            try:
                atomic_write_bytes(self.img_dir / name, data)
                self._csv.writerow(row)  # after the image: a row never names a missing file
                self._log.flush()
                self.rows += 1
            except OSError as e:
                self._error = e
                log.error("recording to %s failed: %s", self.out, e)

    def close(self) -> None:
        if self._thread.is_alive():
            self._queue.put(None)
            self._thread.join()
        self._log.close()
        if self.dropped:
            log.warning("recording: %d frames dropped (the disk did not keep up)", self.dropped)
