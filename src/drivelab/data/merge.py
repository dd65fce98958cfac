"""Appending one recording to another, as if one :class:`~drivelab.data.record.Recorder` had written both in turn.

Recordings made apart (an episode's drive in a worker process, on a Ray node) come back as folders
of their own, each on a clock of its own (:data:`EPISODE_CLOCK`). :func:`append_recording` appends
such a folder to the destination log: the image names are re-stamped onto the destination's clock
(the clock a Recorder opened on the destination with the same ``clock_start`` would have: that
time, or 2 s after the latest image there), the images are moved (renamed: no copy on one
filesystem), and then the rows are appended — ground truth and obstacles before the driving log's,
as the Recorder writes them — after ``drivelab.json`` has its ``recordings`` entry. An interruption
at any moment leaves a valid log: a row appears only once its images are in place, and the next
append starts after every image there (rows of an interrupted append may be missing, never broken;
its ``recordings`` entry in ``drivelab.json`` then names a drive with fewer rows, or none, as a killed
Recorder's does).
"""

from __future__ import annotations

import csv
import errno
import json
import os
import shutil
from datetime import datetime
from pathlib import Path

from drivelab._io import atomic_write_text
from drivelab.data.record import image_prefix, open_for_append, require_header, start_clock
from drivelab.data.udacity import (
    GROUND_TRUTH_COLUMNS,
    GROUND_TRUTH_NAME,
    IMG_DIR,
    LOG_NAME,
    META_NAME,
    OBSTACLE_COLUMNS,
    OBSTACLES_NAME,
    RecordingMeta,
    shift_stamp,
)
from drivelab.errors import FileFormatError, MissingFileError

#: the clock of a recording made to be appended (a whole second: re-stamping by whole milliseconds is exact)
EPISODE_CLOCK = datetime(2000, 1, 1)

LOG_HEADER = "center,left,right,steering,throttle,brake,speed"


def _read_rows(path: Path, header: bool) -> list[list[str]]:
    with open(path, newline="", encoding="utf-8") as f:
        rows = [r for r in csv.reader(f) if r]
    if header and rows:
        rows = rows[1:]
    elif rows and rows[0][0] == "center":  # a driving log written with --header
        rows = rows[1:]
    return rows


def _started(path: Path, entry: object, k: int) -> datetime:
    try:
        return datetime.fromisoformat(entry["started"])  # type: ignore[index]
    except (TypeError, KeyError, ValueError):
        raise FileFormatError(path, f"recordings[{k}].started must be an ISO time (as the recorder writes it)") from None


def _move(src: Path, dst: Path) -> None:
    """``src`` to ``dst``: a rename, or across filesystems a copy under a temporary name, then a rename."""
    try:
        os.rename(src, dst)
    except OSError as e:
        if e.errno != errno.EXDEV:
            raise
        tmp = dst.with_name(f".{dst.name}.tmp")  # the recorder deletes such leftovers
        shutil.copyfile(src, tmp)
        os.replace(tmp, dst)
        os.unlink(src)


def append_recording(
    dst: str | os.PathLike[str],
    src: str | os.PathLike[str],
    clock_start: datetime,
    header: bool = False,
    relative_paths: bool = False,
    remove: bool = True,
) -> int:
    """Append the recording in folder ``src`` to the one in ``dst`` (created if need be) on ``dst``'s clock.

    ``clock_start`` (a whole millisecond), ``header`` and ``relative_paths`` are the destination
    Recorder's options; ``src``'s clock must have started on a whole millisecond (:data:`EPISODE_CLOCK`, or the
    recorder's default, the time of day in whole seconds), so its names move exactly. ``src`` is removed afterwards
    (``remove``). Returns the rows appended.
    """
    src, dst = Path(src), Path(dst)
    if clock_start.microsecond % 1000:
        raise ValueError(f"clock_start must be a whole millisecond, got {clock_start.isoformat()}")
    for name in (LOG_NAME, GROUND_TRUTH_NAME, META_NAME):
        if not (src / name).is_file():
            need = f"{LOG_NAME}, {GROUND_TRUTH_NAME} and {META_NAME}"
            raise MissingFileError(src / name, f"missing: {src} is not a drivelab recording to append (it needs {need})")
    meta_src = RecordingMeta.read(src / META_NAME).raw
    entries = meta_src.get("recordings")
    if not isinstance(entries, list) or not entries:
        raise FileFormatError(src / META_NAME, "field 'recordings' must list the recording's drives")
    log = _read_rows(src / LOG_NAME, header=False)
    gt = _read_rows(src / GROUND_TRUTH_NAME, header=True)
    ob = _read_rows(src / OBSTACLES_NAME, header=True) if (src / OBSTACLES_NAME).is_file() else None
    for name, columns in ((GROUND_TRUTH_NAME, GROUND_TRUTH_COLUMNS), (OBSTACLES_NAME, OBSTACLE_COLUMNS)):
        require_header(dst / name, ",".join(columns))  # before anything moves

    clock = start_clock(dst, clock_start)
    shift = clock - _started(src / META_NAME, entries[0], 0)  # whole milliseconds: names move exactly
    prefix = image_prefix(dst, relative_paths)
    names: dict[str, str] = {}

    def moved(path: str, where: Path, row: int) -> str:
        if not path:
            return path
        name = os.path.basename(path)
        if name not in names:
            try:
                names[name] = shift_stamp(name, shift)
            except ValueError as e:
                raise FileFormatError(where, f"row {row}: {e}") from None
        return prefix + names[name]

    log = [[moved(p, src / LOG_NAME, i + 1) for p in r[:3]] + r[3:] for i, r in enumerate(log)]
    gt = [[moved(r[0], src / GROUND_TRUTH_NAME, i + 2), *r[1:]] for i, r in enumerate(gt)]
    if ob is not None:
        ob = [[moved(r[0], src / OBSTACLES_NAME, i + 2), *r[1:]] for i, r in enumerate(ob)]

    # drivelab.json first, as the recorder writes it when a drive starts
    meta_path = dst / META_NAME
    meta = RecordingMeta.read(meta_path).raw if meta_path.exists() else {"format": "udacity-driving-log", "recordings": []}
    meta.update({k: v for k, v in meta_src.items() if k not in ("format", "recordings", "tracks")})
    for k, entry in enumerate(entries):
        moved_entry = dict(entry)
        moved_entry["started"] = (_started(src / META_NAME, entry, k) + shift).isoformat(timespec="milliseconds")
        meta.setdefault("recordings", []).append(moved_entry)
    meta["tracks"] = sorted({r["track"] for r in meta["recordings"]})
    atomic_write_text(meta_path, json.dumps(meta, indent=2))

    # the images, then the rows that name them
    for old, new in names.items():
        _move(src / IMG_DIR / old, dst / IMG_DIR / new)
    files = [(GROUND_TRUTH_NAME, ",".join(GROUND_TRUTH_COLUMNS), gt)]
    if ob is not None:
        files.append((OBSTACLES_NAME, ",".join(OBSTACLE_COLUMNS), ob))
    files.append((LOG_NAME, LOG_HEADER if header else None, log))  # last: its rows name what is now in place
    for name, head, rows in files:
        with open_for_append(dst / name, head) as f:
            csv.writer(f, lineterminator="\n").writerows(rows)
    if remove:
        shutil.rmtree(src, ignore_errors=True)
    return len(log)
