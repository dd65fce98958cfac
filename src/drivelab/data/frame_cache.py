"""Decoded camera frames of driving logs, cached once beside each log as memory-mapped uint8 arrays.

JPEG decoding (~0.4 ms a 320×160 frame) is the training loader's largest cost, and on 2 cores it is
taken from the training threads. The cache holds what a sample reads before any augmentation:

- **What**: the full decoded RGB frames, exactly as :func:`~drivelab.data.preprocess.read_rgb`
  returns them, of each camera column the training reads (all three with side cameras, the center
  one otherwise and for validation). Full frames, not the 66×200 model input: the viewpoint shift
  and the translation warp the whole frame, rows outside the crop included, so only full frames
  give the very samples of decoding. Augmentation still runs per sample. A 320×160 frame is
  150 KiB: the demo's recording (6 tracks × 60 s × 30 fps = 10 800 rows) takes 1.6 GB a camera,
  5.0 GB for three. A build that would leave less than 1 GiB free on its disk is not started.
- **Where**: ``<log folder>/.drivelab_cache/<log file stem>.<camera>.npy``, its header
  ``<log file stem>.<camera>.json`` beside it. A log whose folder cannot be written (a read-only
  recording) or lacks the space is decoded per sample, with a :class:`FrameCacheWarning`.
- **Format**: a plain ``.npy`` of shape (rows, H, W, 3) uint8, opened with ``np.load(mmap_mode="r",
  allow_pickle=False)``: nothing in it is executed. Frame k is the k-th row of the log (as read:
  rows with missing images dropped) that names an image of that camera. The JSON header names the
  format and version, the log file, the camera column, the image shape, the row count and the log's
  fingerprint: a hash of those rows' line numbers and their images' names, sizes and modification
  times. The labels are not in it, since the frames do not depend on them.
- **Invalidation**: another fingerprint (rows added or dropped, images re-recorded) rebuilds the
  cache. A build removes the old header, writes the frames under a temporary name, renames them and
  writes the header last: an interrupted build leaves no header, and the next run builds again. A
  header or frames file that cannot be read or does not match (damaged, foreign) is rebuilt, with a
  warning naming the file. Runs that start on one log together take turns (a lock beside the cache,
  POSIX only): the first builds, the others find it built. A run whose cache another run rebuilt
  meanwhile (its log changed) stops with an error naming the file rather than read other frames.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import sys
import warnings
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

import numpy as np
from tqdm import tqdm

from drivelab._io import atomic_write_text
from drivelab.data.preprocess import read_rgb
from drivelab.data.reader import DrivingLog
from drivelab.data.udacity import read_json_object
from drivelab.errors import FileFormatError

CACHE_DIR = ".drivelab_cache"
CACHE_FORMAT = "drivelab-frame-cache"
CACHE_VERSION = 1
MIN_FREE_BYTES = 1 << 30  #: what a build leaves free on the disk at least


class FrameCacheWarning(UserWarning):
    """A log's frames are decoded per sample instead of cached, or a damaged cache is rebuilt."""


@dataclass(frozen=True)
class CacheFile:
    """A log's cached frames of one camera."""

    path: Path
    file_id: tuple[int, int]  #: (st_dev, st_ino) when it was checked: a rebuild by another run is another file
    index_of_line: np.ndarray  #: frame index of each line number of the log, -1 where none

    def map(self) -> np.ndarray:
        frames = np.load(self.path, mmap_mode="r", allow_pickle=False)
        st = os.stat(self.path)  # after mapping: a file replaced before or meanwhile is seen
        if (st.st_dev, st.st_ino) != self.file_id:
            raise FileFormatError(self.path, "rebuilt by another run while this one trained (its log changed); run this one again")
        return frames


class FrameCache:
    """The cached frames of a combined log's rows, per (log index, camera).

    Pickles as file names and row slots, so loader workers map the files themselves on first use.
    """

    def __init__(self, files: dict[tuple[int, str], CacheFile]) -> None:
        self.files = files  #: by (index into the log's ``logs``, camera)
        self._mapped: dict[Path, np.ndarray] = {}

    def frame(self, camera: str, source: int, line: int) -> np.ndarray | None:
        """The decoded RGB frame of a log's line (``DrivingLog.source``, ``.row``), or None when not cached."""
        entry = self.files.get((source, camera))
        if entry is None:
            return None
        k = int(entry.index_of_line[line]) if line < len(entry.index_of_line) else -1
        if k < 0:
            return None  # a row the cache was not built from: decoded instead, as without a cache
        frames = self._mapped.get(entry.path)
        if frames is None:
            frames = self._mapped[entry.path] = entry.map()
        return np.asarray(frames[k])

    def __getstate__(self) -> dict:
        return {"files": self.files, "_mapped": {}}


def cache_frames(log: DrivingLog, cameras: Iterable[str], progress: bool = True) -> FrameCache:
    """The frame caches of every log in ``log`` for ``cameras``, each built on first use or when its log changed.

    ``log`` as read (:func:`~drivelab.data.reader.read_logs`), before any subset: a cache holds
    a whole log. A log named twice (oversampled) shares one cache.
    """
    files: dict[tuple[int, str], CacheFile] = {}
    opened: dict[tuple[Path, str], CacheFile | None] = {}
    for source, log_path in enumerate(log.logs):
        rows = np.nonzero(log.source == source)[0]
        for camera in cameras:
            paths = log.images(camera)[rows]
            named = paths != ""
            key = (Path(log_path).resolve(), camera)
            if key not in opened:
                opened[key] = _open_or_build(Path(log_path), camera, log.row[rows][named], list(paths[named]), progress)
            entry = opened[key]
            if entry is not None:
                files[(source, camera)] = entry
    return FrameCache(files)


def cache_paths(log_path: Path, camera: str) -> tuple[Path, Path]:
    """(frames .npy, header .json) of a log's camera."""
    folder = log_path.parent / CACHE_DIR
    return folder / f"{log_path.stem}.{camera}.npy", folder / f"{log_path.stem}.{camera}.json"


def rows_fingerprint(lines: np.ndarray, paths: list[str]) -> str:
    """A short hash of rows' line numbers and their images' names, sizes and modification times."""
    h = hashlib.sha256()
    for line, path in zip(lines, paths, strict=True):
        st = os.stat(path)
        h.update(f"{int(line)},{os.path.basename(path)},{st.st_size},{st.st_mtime_ns}\n".encode())
    return h.hexdigest()[:16]


def _open_or_build(log_path: Path, camera: str, lines: np.ndarray, paths: list[str], progress: bool) -> CacheFile | None:
    """A log's cached frames of one camera, built if needed; None: decode them per sample."""
    if not paths:
        return None
    npy, header = cache_paths(log_path, camera)
    fingerprint = rows_fingerprint(lines, paths)
    with _build_lock(npy):
        if not _is_current(npy, header, fingerprint, camera, len(paths)) and not _build(log_path, camera, paths, fingerprint, progress):
            return None
        st = os.stat(npy)
    index_of_line = np.full(int(lines.max()) + 1, -1, np.int32)
    index_of_line[lines] = np.arange(len(lines), dtype=np.int32)
    return CacheFile(npy, (st.st_dev, st.st_ino), index_of_line)


@contextmanager
def _build_lock(npy: Path) -> Iterator[None]:
    """Held while a cache is checked and built: a second run on the same log waits, then finds it built."""
    try:
        import fcntl
    except ImportError:  # not POSIX: simultaneous first runs on one log are not serialised
        yield
        return
    try:
        npy.parent.mkdir(exist_ok=True)
        lock = open(npy.with_name(f".{npy.name}.lock"), "a")  # closed below
    except OSError:
        yield  # a folder that cannot be written: nothing is built there
        return
    with lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        yield


def _is_current(npy: Path, header_path: Path, fingerprint: str, camera: str, rows: int) -> bool:
    if not header_path.exists():
        return False  # first use, or a build interrupted before its header
    try:
        header = read_json_object(header_path, "frame cache header")
    except FileFormatError as e:
        warnings.warn(f"{e}; rebuilding the cache", FrameCacheWarning, stacklevel=4)
        return False
    if header.get("format") != CACHE_FORMAT or header.get("version") != CACHE_VERSION or header.get("camera") != camera:
        warnings.warn(
            f"{header_path}: not a {CACHE_FORMAT} version {CACHE_VERSION} header of camera {camera!r}; rebuilding the cache",
            FrameCacheWarning,
            stacklevel=4,
        )
        return False
    if header.get("log_fingerprint") != fingerprint:
        return False  # the log changed
    try:
        frames = np.load(npy, mmap_mode="r", allow_pickle=False)
    except (OSError, ValueError) as e:
        warnings.warn(f"{npy}: not a readable frames file ({e}); rebuilding the cache", FrameCacheWarning, stacklevel=4)
        return False
    image_shape = header.get("image_shape")
    expected = (rows, *image_shape) if isinstance(image_shape, list) else (rows, "?")
    if frames.dtype != np.uint8 or frames.shape != expected or header.get("rows") != rows:
        warnings.warn(
            f"{npy}: {frames.shape} {frames.dtype} frames, where {header_path.name} and the log say {expected} uint8; rebuilding the cache",
            FrameCacheWarning,
            stacklevel=4,
        )
        return False
    return True


def _build(log_path: Path, camera: str, paths: list[str], fingerprint: str, progress: bool) -> bool:
    """Decode and write a log's frames of one camera; False (with a warning) where they cannot be cached."""
    npy, header_path = cache_paths(log_path, camera)
    tmp = npy.with_name(f".{npy.name}.tmp")
    first = read_rgb(paths[0])
    fallback = f"decoding {log_path}'s {camera} frames per sample"
    try:
        size_bytes, free_bytes = len(paths) * first.nbytes, shutil.disk_usage(log_path.parent).free
        if size_bytes + MIN_FREE_BYTES > free_bytes:
            warnings.warn(
                f"{npy}: {size_bytes / 1e9:.1f} GB of frames would leave less than 1 GiB of {free_bytes / 1e9:.1f} GB free; {fallback}",
                FrameCacheWarning,
                stacklevel=4,
            )
            return False
        npy.parent.mkdir(exist_ok=True)
        header_path.unlink(missing_ok=True)  # no header may name frames that are being replaced
        f = open(tmp, "wb")  # closed below, and removed if the build does not finish
    except OSError as e:
        warnings.warn(f"{npy.parent}: cannot write the frame cache ({e.strerror or e}); {fallback}", FrameCacheWarning, stacklevel=4)
        return False
    try:
        with f:
            odd = _write_frames(f, paths, first, f"caching {camera} frames of {log_path.parent.name}", progress)
            f.flush()
            os.fsync(f.fileno())  # on disk before the header names them, even across a power cut
        if odd is not None:
            warnings.warn(f"{odd}: a frame of another size than {paths[0]}'s {first.shape}; {fallback}", FrameCacheWarning, stacklevel=4)
            return False
        os.replace(tmp, npy)
    finally:
        tmp.unlink(missing_ok=True)  # left only by a build that did not finish
    header = {"format": CACHE_FORMAT, "version": CACHE_VERSION, "log": log_path.name, "log_fingerprint": fingerprint}
    header |= {"camera": camera, "image_shape": list(first.shape), "rows": len(paths)}
    atomic_write_text(header_path, json.dumps(header, indent=2))
    return True


def _write_frames(f: BinaryIO, paths: list[str], first: np.ndarray, desc: str, progress: bool) -> str | None:
    """The .npy of the decoded frames (``first``: the first one's); the path of a frame of another shape, if any."""
    np.lib.format.write_array_header_1_0(
        f, {"descr": np.lib.format.dtype_to_descr(first.dtype), "fortran_order": False, "shape": (len(paths), *first.shape)}
    )
    f.write(first.tobytes())
    for path in tqdm(
        paths[1:],
        desc=desc,
        total=len(paths),
        initial=1,
        unit="frame",
        disable=not progress,
        leave=False,
        mininterval=0.5 if sys.stderr.isatty() else 30.0,
    ):
        img = read_rgb(path)
        if img.shape != first.shape:
            return path
        f.write(img.tobytes())
    return None
