"""Recordings as episodes: ``record`` (the expert's drives for cloning) and :func:`record_episodes`, which drives any
recording episodes on a backend and appends them to one Udacity log.

Every episode carries a :class:`~drivelab.driving.parts.RecordingRecipe`. In this process the
episodes record straight into the destination, one after the other (a Ctrl-C keeps the rows so
far); on workers (``--jobs N``, ``--ray``) each records a folder of its own, appended to the
destination by :func:`~drivelab.data.merge.append_recording` in the episodes' order as soon as it
and every episode before it are done. The appended log
is the one this process would have written, file for file (tested), and an interrupted run leaves
the finished episodes in a valid log that the next run appends to.
"""

from __future__ import annotations

import os
import shutil
import time
from collections.abc import Sequence
from dataclasses import replace
from datetime import datetime
from pathlib import Path

from drivelab._bundle import unpack_folder
from drivelab.data.merge import append_recording
from drivelab.driving.backends import Backend, InProcess, run_episodes
from drivelab.driving.episodes import Episode, EpisodeResult
from drivelab.driving.parts import Recorded, RecordingRecipe
from drivelab.driving.pilots import ExpertSpec
from drivelab.sim.camera import select_cameras
from drivelab.sim.expert import ExpertConfig
from drivelab.sim.simulator import SimConfig

SCRATCH_NAME = ".drivelab_episodes"  #: the folder in the destination where workers' recordings wait to be appended


def _recording_part(episode: Episode, k: int) -> int:
    found = [j for j, p in enumerate(episode.parts) if isinstance(p, RecordingRecipe)]
    if len(found) != 1:
        raise ValueError(f"episode {k}: a recording episode has one RecordingRecipe among its parts, it has {len(found)}")
    return found[0]


def record_episodes(
    out_dir: str | os.PathLike[str],
    episodes: Sequence[Episode],
    backend: Backend | None = None,
    clock_start: datetime | None = None,
    header: bool = False,
    relative_paths: bool = False,
    progress: bool = True,
    desc: str = "recording",
) -> tuple[list[EpisodeResult], int]:
    """Drive ``episodes`` (each with one :class:`RecordingRecipe`) on ``backend`` and append their frames to ``out_dir``
    as one Recorder with ``clock_start`` (default: now, in whole seconds), ``header`` and ``relative_paths`` would.
    The rows follow the order of ``episodes``. Returns the results in that order and the rows appended."""
    out = Path(out_dir)
    backend = backend or InProcess()
    clock = clock_start or datetime.now().replace(microsecond=0)
    clock = clock.replace(microsecond=clock.microsecond // 1000 * 1000)  # names move exactly by whole milliseconds
    at = [_recording_part(e, k) for k, e in enumerate(episodes)]
    direct = isinstance(backend, InProcess) and not backend.runner.portable
    if direct:  # in the order given (workers drive track by track; their recordings are appended in this order)
        backend = InProcess(backend.runner, in_order=True)  # type: ignore[union-attr]
    scratch = out / SCRATCH_NAME
    if direct:
        options = {"out": str(out), "clock_start": clock, "header": header, "relative_paths": relative_paths}
    else:
        options = {"scratch": str(scratch), "out": None}
    episodes = [
        replace(e, parts=tuple(replace(p, **options) if j == at[k] else p for j, p in enumerate(e.parts)))  # type: ignore[type-var]
        for k, e in enumerate(episodes)
    ]
    finished: dict[int, EpisodeResult] = {}
    state = {"next": 0, "rows": 0}

    def append(r: EpisodeResult) -> None:
        got: Recorded = r.outputs[at[r.index]]
        folder = got.folder
        if got.packed is not None:
            folder = str(unpack_folder(got.packed, f"episode_{r.index:06d}", scratch))
        if folder is not None:
            state["rows"] += append_recording(out, folder, clock, header=header, relative_paths=relative_paths)
        else:
            state["rows"] += got.rows
        r.outputs = tuple(Recorded(got.rows) if j == at[r.index] else o for j, o in enumerate(r.outputs))  # the bytes go

    def on_result(r: EpisodeResult) -> None:
        finished[r.index] = r
        while state["next"] in finished:
            append(finished.pop(state["next"]))
            state["next"] += 1

    shutil.rmtree(scratch, ignore_errors=True)  # what a killed run left (never appended: its rows are not in the log)
    try:
        results = run_episodes(episodes, backend, progress=progress, desc=desc, on_result=on_result)
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    return results, state["rows"]


def record(
    out_dir: str | os.PathLike[str],
    tracks: list[int],
    laps: int | None = 1,
    seconds: float | None = None,
    fps: float = 30.0,
    noise_std: float = 0.0,
    speed_mph: float = 20.0,
    cameras: tuple[str, ...] = ("center", "left", "right"),
    header: bool = False,
    sim_config: SimConfig | None = None,
    seed: int = 0,
    progress: bool = True,
    clock_start: datetime | None = None,
    relative_paths: bool = False,
    backend: Backend | None = None,
    routes: Sequence[tuple[int, int, str]] = (),
) -> dict:
    """Drive the expert (noise seed ``seed + k`` on the k-th drive) on each track, then on each route (town seed, route
    seed, task: from its start to its goal), and append the frames to ``out_dir``, on ``backend`` (default: in this
    process). Returns a summary."""
    cfg = sim_config or SimConfig()
    select_cameras(cfg.cameras, list(cameras))  # unknown names fail before anything is written
    if fps > 1 / cfg.dt_s + 1e-9:
        cfg = replace(cfg, dt_s=1.0 / fps)
    wall = time.perf_counter()
    episodes = []
    drives: list[tuple[int, int | None, str]] = [(t, None, "") for t in tracks] + [tuple(r) for r in routes]  # type: ignore[misc]
    for k, (track, route, task) in enumerate(drives):
        settings = {"laps": laps, "seconds": seconds, "noise_std": noise_std, "speed_mph": speed_mph, "seed": seed + k}
        if route is not None:
            settings = {"route": route, "task": task, "noise_std": noise_std, "speed_mph": speed_mph, "seed": seed + k}
        recipe = RecordingRecipe(tuple(cameras), fps, tuple(settings.items()))
        pilot = ExpertSpec(ExpertConfig(speed_mph=speed_mph, noise_std=noise_std), seed=seed + k)
        if route is None:
            episodes.append(Episode(pilot, track, sim_config=cfg, laps=laps, max_seconds=seconds, parts=(recipe,)))
        else:
            episodes.append(Episode(pilot, track, sim_config=cfg, parts=(recipe,), route=route, task=task))
    results, rows = record_episodes(
        out_dir, episodes, backend, clock_start=clock_start, header=header, relative_paths=relative_paths, progress=progress
    )
    wall = time.perf_counter() - wall
    drives = [r.drive.summary() for r in results]
    simulated = sum(r["elapsed_s"] for r in drives)
    return {"rows": rows, "out": str(out_dir), "drives": drives, "wall_s": wall, "realtime_factor": simulated / wall if wall else 0.0}
