"""Atomic file writes: a file under its final name is always complete (temporary name, then rename).

Text files (logs' metadata, model cards, checkpoint states) are fsync'd before the rename; the
bytes of recorded images are not, since a recording writes hundreds per second and a lost image
after a power cut only drops its row (rows are written after their images).
"""

from __future__ import annotations

import os
from pathlib import Path


def atomic_write_text(path: str | os.PathLike[str], text: str) -> None:
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "w", encoding="utf-8") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> None:
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "wb") as f:
        f.write(data)
    os.replace(tmp, path)
