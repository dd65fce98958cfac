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

import atexit
import os
import signal
import threading
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from typing import Any, Protocol

from drivelab._ray import import_ray, init_ray
from drivelab.driving.episodes import Episode, EpisodeResult, EpisodeRunner, track_major
from drivelab.driving.shipping import ship_folders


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
        return RayBackend(address=ray if isinstance(ray, str) else None)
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
        try:
            for i in range(len(episodes)) if self.in_order else track_major(episodes):
                on_result(self.runner.run(episodes[i], i))
        finally:
            self.runner.close()  # its scratch folder (the results have been handed on); pilots and simulator stay


# --- local worker processes --------------------------------------------------------------------

_worker_runner: EpisodeRunner | None = None


def _init_worker(caller_pid: int) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C reaches the whole process group: the caller stops the pool
    _exit_with(caller_pid)  # first: a caller killed while this worker imports torch (seconds) leaves it no work to start
    _one_thread_each()
    global _worker_runner
    _worker_runner = EpisodeRunner()
    atexit.register(_worker_runner.close)


def _one_thread_each() -> None:
    """A worker beside others: one OpenCV and one torch thread each, not one per core each."""
    import cv2
    import torch

    cv2.setNumThreads(1)
    torch.set_num_threads(1)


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
                    # the finished ones first, in order, then a failure: a drive that failed beside them loses them nothing
                    ok = sorted((f.result() for f in done if f.exception() is None), key=lambda r: r.index)
                    for r in ok:
                        on_result(r)
                    failed = [f for f in done if f.exception() is not None]
                    if failed:
                        failed[0].result()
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


_ray_runner: EpisodeRunner | None = None


def _run_on_ray(episode: Episode, index: int) -> EpisodeResult:
    global _ray_runner
    if _ray_runner is None:
        _one_thread_each()
        _ray_runner = EpisodeRunner(portable=True)
        atexit.register(_ray_runner.close)
    import ray

    result = _ray_runner.run(episode, index)
    result.worker = f"ray node {ray.get_runtime_context().get_node_id()[:12]}:{os.getpid()}"
    return result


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
                for i in track_major(shipped):  # one at a time: an interruption here cancels what was submitted
                    pending[task.remote(shipped[i], i)] = i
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
