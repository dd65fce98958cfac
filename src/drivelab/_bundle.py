"""A folder as one blob and back: what ships a pilot's folder to another machine (and a worker's recording back).

Packed as an uncompressed tar, byte for byte the same for the same files, so its SHA-256 names it; unpacked with
tarfile's ``data`` filter (no links out of the folder, no absolute paths, no devices), atomically.
"""

from __future__ import annotations

import io
import os
import shutil
import tarfile
import tempfile
from pathlib import Path


def pack_folder(folder: str | os.PathLike[str], leave_out: tuple[str, ...] = ()) -> bytes:
    """A folder as an uncompressed tar, byte for byte the same for the same files (sorted, no times or owners); files
    named in ``leave_out`` and the frame caches stay behind."""
    root = Path(folder)
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w") as tar:
        files = (p for p in root.rglob("*") if p.is_file() and ".drivelab_cache" not in p.parts and p.name not in leave_out)
        for path in sorted(files):
            info = tarfile.TarInfo(path.relative_to(root).as_posix())
            info.size = path.stat().st_size
            info.mode = 0o644
            with open(path, "rb") as f:
                tar.addfile(info, f)
    return buf.getvalue()


def unpack_folder(blob: bytes, digest: str, root: str | os.PathLike[str] | None = None) -> Path:
    """``blob`` (of :func:`pack_folder`) unpacked once per machine under ``root/digest`` (atomically: a folder under
    its final name is complete). Members are extracted with tarfile's ``data`` filter: no links out, no absolute paths.
    The default root is this user's own (``drivelab-shipped-<uid>`` in the temp folder, mode 0700): a folder another
    user made there is refused, so nobody can put a model in a digest's place."""
    base = Path(root) if root is not None else Path(tempfile.gettempdir()) / f"drivelab-shipped-{os.getuid()}"
    base.mkdir(mode=0o700, parents=True, exist_ok=True)
    if root is None and (base.stat().st_uid != os.getuid() or base.stat().st_mode & 0o077):
        raise PermissionError(f"{base} is not this user's own folder (mode 0700): refusing to load shipped pilots from it")
    final = base / digest
    if final.is_dir():
        return final
    tmp = Path(tempfile.mkdtemp(prefix=f".{digest[:12]}-", dir=base))
    try:
        with tarfile.open(fileobj=io.BytesIO(blob), mode="r") as tar:
            tar.extractall(tmp, filter="data")
        os.rename(tmp, final)
    except OSError:
        shutil.rmtree(tmp, ignore_errors=True)
        if not final.is_dir():  # not another worker on this machine that got there first
            raise
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return final
