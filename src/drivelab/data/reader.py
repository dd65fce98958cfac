"""One reader for every Udacity-style driving log, drivelab's and the world's.

Accepts: logs with or without a header (a header may reorder columns); absolute image paths
from another machine (``C:\\...\\IMG\\center_...jpg``, ``/Users/.../IMG/...``), resolved by file
name against the log's own ``IMG/`` folder; ``", "`` separators; scientific notation; several
logs combined. Refuses, naming the file, row and field: a wrong column count, non-numeric
values, steering outside [-1, 1], and comma-decimal logs (with how to fix them). Missing or
unreadable images are counted and the first few named; ``strict=True`` makes them fatal, and
otherwise the rows concerned are dropped — never a silent ``None`` image. Nothing is executed
or unpickled: a log is text and JPEG files.
"""

from __future__ import annotations

import csv
import os
import re
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from drivelab.data.udacity import (
    COLUMNS,
    COMMAND_CODES,
    GROUND_TRUTH_NAME,
    IMAGE_COLUMNS,
    IMG_DIR,
    LOG_NAME,
    META_NAME,
    NUMERIC_COLUMNS,
    RecordingMeta,
    stamp_of,
)
from drivelab.errors import DrivelabError


class LogError(DrivelabError, ValueError):
    """A driving log that cannot be read; the message names the file, row and field."""


class MissingImagesWarning(UserWarning):
    pass


_DIGITS = re.compile(r"^-?\d+$")


@dataclass
class DrivingLog:
    """Rows of one or more logs. Image paths are resolved (absolute) or '' when a camera is absent."""

    center: np.ndarray  #: (N,) str
    left: np.ndarray
    right: np.ndarray
    steering: np.ndarray  #: (N,) float32, [-1, 1], positive = right
    throttle: np.ndarray
    brake: np.ndarray
    speed_mph: np.ndarray
    source: np.ndarray  #: (N,) index into ``logs``
    row: np.ndarray  #: (N,) 1-based line number in its file
    logs: list[Path] = field(default_factory=list)
    meta: list[RecordingMeta | None] = field(default_factory=list)  #: each log's drivelab.json, if any

    @property
    def recording(self) -> RecordingMeta | None:
        """The first log's drivelab.json (rig and rate), if any log has one."""
        return next((m for m in self.meta if m), None)

    #: per row, when every log has ground_truth.csv: the columns all of them have (``command``: see _combine_ground_truth)
    ground_truth: dict[str, np.ndarray] | None = None
    dropped: int = 0  #: rows dropped for missing images

    def __len__(self) -> int:
        return len(self.steering)

    def images(self, camera: str) -> np.ndarray:
        if camera not in IMAGE_COLUMNS:
            raise ValueError(f"unknown camera column {camera!r}; valid: {list(IMAGE_COLUMNS)}")
        return getattr(self, camera)

    def subset(self, idx: np.ndarray) -> DrivingLog:
        gt = {k: v[idx] for k, v in self.ground_truth.items()} if self.ground_truth is not None else None
        return DrivingLog(
            self.center[idx],
            self.left[idx],
            self.right[idx],
            self.steering[idx],
            self.throttle[idx],
            self.brake[idx],
            self.speed_mph[idx],
            self.source[idx],
            self.row[idx],
            self.logs,
            self.meta,
            gt,
            self.dropped,
        )

    def timestamps_s(self) -> np.ndarray:
        """Per row, seconds since the first row of its log, from the image file names (NaN if none)."""
        out = np.full(len(self), np.nan)
        first: dict[int, float] = {}
        for i, (c, lft, r, src) in enumerate(zip(self.center, self.left, self.right, self.source, strict=False)):
            st = stamp_of(os.path.basename(c or lft or r))
            if st is not None:
                t = st.timestamp()
                first.setdefault(int(src), t)
                out[i] = t - first[int(src)]
        return out

    def fingerprint(self) -> str:
        """A short hash of the rows (names and labels), to tie a trained model to its data."""
        import hashlib

        h = hashlib.sha256()
        for c, s in zip(self.center, self.steering, strict=False):
            h.update(os.path.basename(c).encode())
            h.update(np.float32(s).tobytes())
        return h.hexdigest()[:16]


def _log_file(path: str | os.PathLike[str]) -> Path:
    p = Path(path)
    if p.is_dir():
        p = p / LOG_NAME
    if not p.exists():
        raise FileNotFoundError(f"no driving log at {p} (expected a {LOG_NAME} file or a folder holding one)")
    return p


def resolve_image(field_text: str, log_dir: Path) -> str:
    """An image path as written in a log, resolved on this machine: the log's own IMG/ folder first."""
    text = field_text.strip()
    if not text:
        return ""
    name = re.split(r"[\\/]", text)[-1]
    candidate = log_dir / IMG_DIR / name
    if candidate.exists():
        return str(candidate)
    rel = log_dir / text.replace("\\", "/")
    if rel.exists():
        return str(rel)
    if os.path.isabs(text) and os.path.exists(text):
        return text
    return str(candidate)  # the expected place; reported as missing below


def _image_ok(path: str) -> bool:
    """Present, non-empty and not truncated (JPEG ends with FFD9, PNG with IEND)."""
    try:
        size = os.path.getsize(path)
        if size < 16:
            return False
        with open(path, "rb") as f:
            f.seek(-12, os.SEEK_END)
            tail = f.read()
    except OSError:
        return False
    low = path.lower()
    if low.endswith((".jpg", ".jpeg")):
        return tail.rstrip(b"\x00").endswith(b"\xff\xd9")
    if low.endswith(".png"):
        return b"IEND" in tail
    return True


def read_log(path: str | os.PathLike[str], strict: bool = False) -> DrivingLog:
    return read_logs([path], strict=strict)


def read_logs(paths: list[str | os.PathLike[str]] | tuple, strict: bool = False) -> DrivingLog:
    """Read and combine logs. ``strict``: a missing or truncated image is an error, not a dropped row."""
    if not paths:
        raise ValueError("no driving logs given")
    cols: dict[str, list] = {k: [] for k in (*COLUMNS, "source", "row")}
    logs, metas, gts = [], [], []
    for src, p in enumerate(paths):
        log_path = _log_file(p)
        rows = _parse(log_path)
        logs.append(log_path)
        meta_path = log_path.parent / META_NAME
        metas.append(RecordingMeta.read(meta_path) if meta_path.exists() else None)
        for line_no, rec in rows:
            for c in IMAGE_COLUMNS:
                cols[c].append(resolve_image(rec[c], log_path.parent))
            for c in NUMERIC_COLUMNS:
                cols[c].append(rec[c])
            cols["source"].append(src)
            cols["row"].append(line_no)
        keys = [re.split(r"[\\/]", str(r["center"] or r["left"] or r["right"]))[-1] for _, r in rows]
        gts.append(_read_ground_truth(log_path.parent, keys))
    log = DrivingLog(
        center=np.array(cols["center"], dtype=object),
        left=np.array(cols["left"], dtype=object),
        right=np.array(cols["right"], dtype=object),
        steering=np.array(cols["steering"], np.float32),
        throttle=np.array(cols["throttle"], np.float32),
        brake=np.array(cols["brake"], np.float32),
        speed_mph=np.array(cols["speed"], np.float32),
        source=np.array(cols["source"], np.int32),
        row=np.array(cols["row"], np.int32),
        logs=logs,
        meta=metas,
    )
    if all(g is not None for g in gts) and gts:
        log.ground_truth = _combine_ground_truth(gts, np.bincount(log.source, minlength=len(gts)))  # type: ignore[arg-type]
    return _check_images(log, strict)


def _combine_ground_truth(gts: list[dict[str, np.ndarray]], rows: np.ndarray) -> dict[str, np.ndarray]:
    """The columns every log has; ``command`` where any log has it, with follow for the rows of a log recorded
    before routes (a loop: its only command is follow)."""
    follow = float(COMMAND_CODES["follow"])
    if any("command" in g for g in gts):
        gts = [g if "command" in g else {**g, "command": np.full(int(n), follow)} for g, n in zip(gts, rows, strict=True)]
    names = [k for k in gts[0] if all(k in g for g in gts)]
    return {k: np.concatenate([g[k] for g in gts]) for k in names}


def _parse(log_path: Path) -> list[tuple[int, dict[str, object]]]:
    text = log_path.read_text(encoding="utf-8-sig", errors="replace")
    if text and not text.endswith("\n") and "\n" in text:
        # a recording cut mid-row: drop the partial last line
        warnings.warn(f"{log_path}: the last line is incomplete (recording interrupted?) and was ignored", stacklevel=3)
        text = text[: text.rfind("\n") + 1]
    out: list[tuple[int, dict[str, object]]] = []
    order = list(COLUMNS)
    reader = csv.reader(text.splitlines(), skipinitialspace=True)
    for line_no, fields in enumerate(reader, start=1):
        fields = [f.strip() for f in fields]
        if not fields or all(not f for f in fields):
            continue
        if line_no == 1 and _is_header(fields):
            names = [f.lower() for f in fields]
            missing = [c for c in COLUMNS if c not in names]
            if missing:
                raise LogError(f"{log_path}: row 1: the header lacks the column(s) {missing}; expected {','.join(COLUMNS)}")
            order = names
            continue
        if len(fields) != len(order):
            raise LogError(_column_count_message(log_path, line_no, fields, len(order)))
        rec = dict(zip(order, fields, strict=False))
        parsed: dict[str, object] = {c: rec[c] for c in IMAGE_COLUMNS}
        for c in NUMERIC_COLUMNS:
            try:
                val = float(rec[c])
            except ValueError:
                raise LogError(f"{log_path}: row {line_no}: column '{c}' must be a number, got {rec[c]!r}") from None
            if not np.isfinite(val):
                raise LogError(f"{log_path}: row {line_no}: column '{c}' must be finite, got {rec[c]!r}")
            parsed[c] = val
        if not -1.0 <= parsed["steering"] <= 1.0:  # type: ignore[operator]
            raise LogError(
                f"{log_path}: row {line_no}: steering must be in [-1, 1] (normalised wheel angle, 1 = 25° right), got {rec['steering']}"
            )
        if not rec["center"] and not rec["left"] and not rec["right"]:
            raise LogError(f"{log_path}: row {line_no}: no image path in columns center, left, right")
        out.append((line_no, parsed))
    if not out:
        raise LogError(f"{log_path}: no data rows")
    return out


def _is_header(fields: list[str]) -> bool:
    names = {f.lower() for f in fields}
    return "steering" in names and "center" in names


def _column_count_message(path: Path, line_no: int, fields: list[str], expected: int) -> str:
    base = f"{path}: row {line_no}: expected {expected} columns ({','.join(COLUMNS)}), got {len(fields)}"
    numeric = fields[3:]
    if len(fields) > expected and numeric and all(_DIGITS.match(f) for f in numeric):
        return (
            base + ". The numbers look written with a comma as decimal separator (e.g. '0,15' for 0.15), as the Udacity "
            "simulator does under a comma-decimal locale; such a log cannot be split unambiguously. Re-record with the "
            "system's number format set to use '.' (on Linux/macOS: LC_NUMERIC=C; on Windows: Region settings, decimal "
            "symbol '.'), or re-export the log with another column separator."
        )
    return base


def _read_ground_truth(log_dir: Path, centers: list[str]) -> dict[str, np.ndarray] | None:
    path = log_dir / GROUND_TRUTH_NAME
    if not path.exists():
        return None
    by_name: dict[str, list[float]] = {}
    with open(path, newline="", encoding="utf-8") as f:
        reader = csv.reader(f)
        header = next(reader, None)
        if not header:
            return None
        for fields in reader:
            if len(fields) != len(header):
                continue  # a partial last row of an interrupted recording
            try:
                by_name[os.path.basename(fields[0])] = [float(x) for x in fields[1:]]
            except ValueError:
                raise LogError(f"{path}: row {reader.line_num}: ground-truth values must be numbers") from None
    if not all(c in by_name for c in centers):
        return None
    arr = np.array([by_name[c] for c in centers], np.float64).reshape(len(centers), len(header) - 1)
    return {name: arr[:, k] for k, name in enumerate(header[1:])}


def _check_images(log: DrivingLog, strict: bool) -> DrivingLog:
    bad_rows: list[int] = []
    bad_names: list[str] = []
    for i in range(len(log)):
        row_bad = False
        for cam in IMAGE_COLUMNS:
            p = log.images(cam)[i]
            if p and not _image_ok(p):
                row_bad = True
                if len(bad_names) < 5:
                    bad_names.append(f"{log.logs[log.source[i]]}: row {log.row[i]}: {p}")
        if row_bad:
            bad_rows.append(i)
    if not bad_rows:
        return log
    msg = f"{len(bad_rows)} of {len(log)} rows name missing, empty or truncated images; first: " + "; ".join(bad_names)
    if strict:
        raise LogError(msg)
    warnings.warn(msg + ". Those rows were dropped (strict=True / --strict makes this an error).", MissingImagesWarning, stacklevel=3)
    keep = np.setdiff1d(np.arange(len(log)), bad_rows)
    out = log.subset(keep)
    out.dropped = len(bad_rows)
    return out


def read_obstacle_labels(folder: str | os.PathLike[str]) -> dict[str, dict[str, object]]:
    """drivelab's obstacle labels of a recording (``obstacles.csv``), by center image path; {} for a recording without.

    Each: ``in_path`` (bool), ``kind`` (str, "" when none), ``distance_m`` and ``lateral_m`` (float, nan when none; lateral
    relative to the car, left +), ``scenario``, ``track``.
    """
    from drivelab.data.udacity import OBSTACLE_COLUMNS, OBSTACLES_NAME
    from drivelab.errors import FileFormatError

    path = Path(folder) / OBSTACLES_NAME
    if not path.exists():
        return {}
    out: dict[str, dict[str, object]] = {}
    with open(path, newline="", encoding="utf-8") as f:
        rows = csv.reader(f)
        head = next(rows, None)
        if head is None or tuple(head[: len(OBSTACLE_COLUMNS)]) != OBSTACLE_COLUMNS:
            raise FileFormatError(path, f"expected the header {','.join(OBSTACLE_COLUMNS)}, got {head}")
        for n, row in enumerate(rows, start=2):
            if len(row) < len(OBSTACLE_COLUMNS):
                raise FileFormatError(path, f"line {n}: {len(row)} columns, expected {len(OBSTACLE_COLUMNS)}")
            try:
                out[row[0]] = {
                    "track": int(row[1]),
                    "scenario": row[3],
                    "in_path": row[5] == "1",
                    "kind": row[6],
                    "distance_m": float(row[7]),
                    "lateral_m": float(row[8]),
                }
            except ValueError as e:
                raise FileFormatError(path, f"line {n}: {e}") from None
    return out
