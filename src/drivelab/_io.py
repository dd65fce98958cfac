"""Atomic file writes: a file under its final name is always complete (temporary name, then rename).

Text files (logs' metadata, model cards, checkpoint states) are fsync'd before the rename; the
bytes of recorded images are not, since a recording writes hundreds per second and a lost image
after a power cut only drops its row (rows are written after their images).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import numpy as np


def atomic_write_text(path: str | os.PathLike[str], text: str) -> None:
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "w", encoding="utf-8") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes | memoryview | np.ndarray) -> None:
    """``data``: anything with the buffer protocol (an encoder's array is written without a copy).

    Plain ``os`` calls, not ``open()``'s buffered file object: a recording writes a thousand images
    per wall second, and the file object and path arithmetic cost more CPU than the write itself.
    """
    head, name = os.path.split(os.fspath(path))
    tmp = os.path.join(head, f".{name}.tmp")
    view = memoryview(data).cast("B")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o666)
    try:
        while view:  # a regular file takes it all at once, save on a signal or a full disk
            view = view[os.write(fd, view) :]
    finally:
        os.close(fd)
    os.replace(tmp, path)
