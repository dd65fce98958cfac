"""Where a run's episodes drive: in this process, in a local process pool, or on a Ray cluster.

:func:`run_episodes` maps a list of :class:`~drivelab.driving.episodes.Episode` over a backend and
returns their results in the list's order, whatever order they finished in, with one progress
bar across every worker. The backends differ only in where the drives happen:

- :class:`InProcess` — one :class:`~drivelab.driving.episodes.EpisodeRunner` here (pilot objects
  allowed; the default, and what tests and the cockpit use);
- :class:`ProcessPool` — ``jobs`` local worker processes (``--jobs N``), each with its own runner;
- :class:`RayBackend` — Ray tasks on a local instance or a cluster (``--ray [ADDRESS]``, the
  ``ray`` extra). Pilot and perception folders travel through Ray's object store, not a shared
  filesystem, and part outputs come back as bytes; a task whose node dies is rerun elsewhere.

Ctrl-C, SIGTERM or a failed episode stops the run at once: a pool's workers are terminated (and
each worker also exits by itself when its caller has gone, even after ``kill -9``), Ray's pending
tasks are cancelled.
"""

from __future__ import annotations

import hashlib
import io
import os
import signal
import tarfile
import tempfile
import threading
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any, Protocol

from drivelab.driving.episodes import Episode, EpisodeResult, EpisodeRunner, track_major


class Backend(Protocol):
    """Runs episodes somewhere and hands each result to ``on_result`` as it comes."""

    name: str

    def map(self, episodes: Sequence[Episode], on_result: Callable[[EpisodeResult], None]) -> None: ...


def run_episodes(
    episodes: Sequence[Episode],
    backend: Backend | None = None,
    progress: bool = True,
    desc: str = "driving",
    unit: str = "drive",
    on_result: Callable[[EpisodeResult], None] | None = None,
) -> list[EpisodeResult]:
    """Every episode on ``backend`` (default: in this process); the results in the order of ``episodes``.

    ``on_result`` sees each result as it comes, in the order they finish (a recording appends the finished ones)."""
    from tqdm import tqdm

    backend = backend or InProcess()
    results: list[EpisodeResult | None] = [None] * len(episodes)
    with tqdm(total=len(episodes), unit=unit, desc=desc, disable=not progress, leave=False) as bar:

        def collect(r: EpisodeResult) -> None:
            results[r.index] = r
            if on_result is not None:
                on_result(r)
            bar.update(1)

        backend.map(episodes, collect)
    missing = [i for i, r in enumerate(results) if r is None]
    if missing:  # a backend that drops episodes is a bug, never a shorter table
        raise RuntimeError(f"{backend.name}: episodes {missing[:5]} returned no result")
    return results  # type: ignore[return-value]


def backend_for(jobs: int = 1, ray: str | bool | None = None) -> Backend:
    """The backend the CLI's ``--jobs N`` and ``--ray [ADDRESS]`` ask for (``ray=True``: a local Ray instance)."""
    if jobs < 1:
        raise ValueError(f"--jobs must be >= 1, got {jobs}")
    if ray:
        return RayBackend(address=ray if isinstance(ray, str) else None, num_cpus=jobs if jobs > 1 else None)
    return ProcessPool(jobs) if jobs > 1 else InProcess()


# --- in this process ---------------------------------------------------------------------------


class InProcess:
    """Every episode here, one after the other, track by track (each simulator built once); with ``in_order``, in the
    order given (a recording's rows follow it)."""

    name = "in-process"

    def __init__(self, runner: EpisodeRunner | None = None, in_order: bool = False) -> None:
        self.runner = runner or EpisodeRunner()
        self.in_order = in_order

    def map(self, episodes: Sequence[Episode], on_result: Callable[[EpisodeResult], None]) -> None:
        for i in range(len(episodes)) if self.in_order else track_major(episodes):
            on_result(self.runner.run(episodes[i], i))


# --- local worker processes --------------------------------------------------------------------

_worker_runner: EpisodeRunner | None = None


def _init_worker(caller_pid: int) -> None:
    import cv2

    cv2.setNumThreads(1)  # one process per core
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:  # pragma: no cover - torch is a core dependency
        pass
    global _worker_runner
    _worker_runner = EpisodeRunner()
    _exit_with(caller_pid)


def _exit_with(caller_pid: int, every_s: float = 0.5) -> None:
    """Exit this worker when the process that started the run is gone (killed with no chance to terminate us)."""

    def watch() -> None:
        import time

        while True:
            time.sleep(every_s)
            try:
                os.kill(caller_pid, 0)
            except ProcessLookupError:
                os._exit(1)
            except PermissionError:  # pragma: no cover - a pid reused by another user's process: ours is gone
                os._exit(1)

    threading.Thread(target=watch, name="drivelab-caller-watch", daemon=True).start()


def _run_in_worker(episode: Episode, index: int) -> EpisodeResult:
    assert _worker_runner is not None, "the pool's initializer did not run"
    return _worker_runner.run(episode, index)


class ProcessPool:
    """``jobs`` worker processes on this machine (forkserver), each keeping its simulator and pilots between episodes.

    Episodes go out track by track, so a worker mostly gets the next episode of a track it has built."""

    def __init__(self, jobs: int) -> None:
        if jobs < 1:
            raise ValueError(f"jobs must be >= 1, got {jobs}")
        self.jobs = jobs
        self.name = f"{jobs} processes"

    def map(self, episodes: Sequence[Episode], on_result: Callable[[EpisodeResult], None]) -> None:
        import multiprocessing as mp
        from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

        ctx = mp.get_context("forkserver" if "forkserver" in mp.get_all_start_methods() else "spawn")
        pool = ProcessPoolExecutor(max_workers=self.jobs, mp_context=ctx, initializer=_init_worker, initargs=(os.getpid(),))
        try:
            with sigterm_as_exit():
                pending = {pool.submit(_run_in_worker, episodes[i], i) for i in track_major(episodes)}
                while pending:
                    done, pending = wait(pending, return_when=FIRST_COMPLETED)
                    for f in done:
                        on_result(f.result())
        except BaseException:
            # Ctrl-C, SIGTERM or a failed drive: stop the other drives now, or the workers would go on driving their
            # queued episodes for minutes after this call has returned
            terminate_workers(pool)
            raise
        pool.shutdown()


def terminate_workers(pool: object) -> None:
    """Cancel what a ``ProcessPoolExecutor`` has queued and terminate its worker processes."""
    processes = list((getattr(pool, "_processes", None) or {}).values())  # the executor offers no public handle on them
    pool.shutdown(wait=False, cancel_futures=True)  # type: ignore[attr-defined]
    for p in processes:
        if p.is_alive():
            p.terminate()
    for p in processes:
        p.join(timeout=5)


@contextmanager
def sigterm_as_exit() -> Iterator[None]:
    """SIGTERM raises SystemExit in the main thread while the block runs (Python's default would kill this process
    without a chance to stop its workers); elsewhere, or where a handler is already set, nothing changes."""
    if threading.current_thread() is not threading.main_thread() or signal.getsignal(signal.SIGTERM) is not signal.SIG_DFL:
        yield
        return

    def handler(signum: int, frame: object) -> None:
        raise SystemExit(128 + signum)

    signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, signal.SIG_DFL)


# --- Ray -------------------------------------------------------------------------------------------


def pack_folder(folder: str | os.PathLike[str]) -> bytes:
    """A folder as an uncompressed tar, byte for byte the same for the same files (sorted, no times or owners)."""
    root = Path(folder)
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w") as tar:
        for path in sorted(p for p in root.rglob("*") if p.is_file() and ".drivelab_cache" not in p.parts):
            info = tarfile.TarInfo(path.relative_to(root).as_posix())
            info.size = path.stat().st_size
            info.mode = 0o644
            with open(path, "rb") as f:
                tar.addfile(info, f)
    return buf.getvalue()


def unpack_folder(blob: bytes, digest: str, root: str | os.PathLike[str] | None = None) -> Path:
    """``blob`` (of :func:`pack_folder`) unpacked once per machine under ``root/digest`` (atomically: a folder under
    its final name is complete). Members are extracted with tarfile's ``data`` filter: no links out, no absolute paths."""
    base = Path(root) if root is not None else Path(tempfile.gettempdir()) / "drivelab-shipped"
    final = base / digest
    if final.is_dir():
        return final
    base.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{digest[:12]}-", dir=base))
    with tarfile.open(fileobj=io.BytesIO(blob), mode="r") as tar:
        tar.extractall(tmp, filter="data")
    try:
        os.rename(tmp, final)
    except OSError:  # another worker on this machine got there first
        import shutil

        shutil.rmtree(tmp, ignore_errors=True)
    return final


@dataclass(frozen=True)
class Shipped:
    """A recipe whose folder (its ``path`` field) travels through Ray's object store: unpacked where it is built."""

    recipe: Any
    digest: str
    blob: Any  #: a Ray ObjectRef of the packed folder

    @property
    def cache_key(self) -> tuple[str, Any]:
        return self.digest, replace(self.recipe, path=None)

    @property
    def label(self) -> str:
        return self.recipe.label

    @property
    def options(self) -> Any:
        return getattr(self.recipe, "options", None)

    def build(self) -> Any:
        import ray

        path = unpack_folder(ray.get(self.blob), self.digest)
        return replace(self.recipe, path=str(path)).build()


def _has_folder(recipe: object) -> bool:
    try:
        return any(f.name == "path" for f in fields(recipe)) and getattr(recipe, "path", None) is not None  # type: ignore[arg-type]
    except TypeError:  # not a dataclass
        return False


def ship_folders(episodes: Sequence[Episode], put: Callable[[bytes], Any]) -> list[Episode]:
    """The episodes with each folder recipe (pilot, estimator) replaced by a :class:`Shipped` one; each folder is packed
    and put once."""
    shipped: dict[tuple[str, Any], Shipped] = {}

    def ship(recipe: Any) -> Any:
        if not _has_folder(recipe):
            return recipe
        key = (os.path.abspath(recipe.path), recipe)
        if key not in shipped:
            blob = pack_folder(recipe.path)
            shipped[key] = Shipped(recipe, hashlib.sha256(blob).hexdigest(), put(blob))
        return shipped[key]

    return [replace(e, pilot=ship(e.pilot), estimator=ship(e.estimator)) for e in episodes]


_ray_runner: EpisodeRunner | None = None


def _run_on_ray(episode: Episode, index: int) -> EpisodeResult:
    global _ray_runner
    if _ray_runner is None:
        _init_worker_threads()
        _ray_runner = EpisodeRunner(portable=True)
    import ray

    result = _ray_runner.run(episode, index)
    result.worker = f"ray node {ray.get_runtime_context().get_node_id()[:12]}:{os.getpid()}"
    return result


def _init_worker_threads() -> None:
    import cv2
    import torch

    cv2.setNumThreads(1)
    torch.set_num_threads(1)


class RayBackend:
    """Episodes as Ray tasks, one CPU each: on a local instance (``address`` None; ``num_cpus`` of this machine's cores)
    or on the cluster at ``address`` (``ray start --head`` prints it). A task lost with its node is rerun elsewhere
    (``max_retries``); the results do not depend on where an episode ran."""

    def __init__(self, address: str | None = None, num_cpus: int | None = None, max_retries: int = 3) -> None:
        self.address, self.num_cpus, self.max_retries = address, num_cpus, max_retries
        self.name = f"Ray at {address}" if address else "Ray (local)"

    def map(self, episodes: Sequence[Episode], on_result: Callable[[EpisodeResult], None]) -> None:
        ray = import_ray(local=not self.address)
        started = not ray.is_initialized()
        if started:
            init_ray(self.address, self.num_cpus)
        task = ray.remote(num_cpus=1, max_retries=self.max_retries)(_run_on_ray)
        pending: dict[Any, int] = {}
        try:
            with sigterm_as_exit():
                shipped = ship_folders(episodes, ray.put)
                pending = {task.remote(shipped[i], i): i for i in track_major(shipped)}
                while pending:
                    done, _ = ray.wait(list(pending), num_returns=1)
                    for ref in done:
                        pending.pop(ref)
                        on_result(ray.get(ref))
        except BaseException:
            for ref in pending:
                ray.cancel(ref, force=True)
            raise
        finally:
            if started:
                ray.shutdown()


#: Ray's single-machine mode: its nodes talk over 127.0.0.1, not the machine's network address (read when ray is imported)
RAY_LOOPBACK_ENV = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"


def import_ray(local: bool = False) -> Any:
    """Ray, or a clear error without the extra. ``local``: a first import for a local instance keeps it on loopback."""
    import sys

    if local and "ray" not in sys.modules:
        os.environ.setdefault(RAY_LOOPBACK_ENV, "0")
    try:
        import ray
    except ImportError as e:
        raise ImportError("--ray needs Ray: pip install -e '.[ray]'") from e
    return ray


def init_ray(address: str | None, num_cpus: int | None = None) -> None:
    """Join the cluster at ``address``, or start a local instance (quiet: no dashboard, workers' logs not echoed)."""
    ray = import_ray(local=not address)
    kwargs: dict[str, Any] = {"logging_level": "warning", "log_to_driver": False, "configure_logging": True}
    if address:
        ray.init(address=address, **kwargs)
    else:
        # "local": a new instance of this process's own, never a cluster someone else started on this machine
        ray.init(address="local", num_cpus=num_cpus or os.cpu_count(), include_dashboard=False, **kwargs)
