"""``record``: drive the expert on tracks and record every frame in the Udacity format (the data for cloning)."""

from __future__ import annotations

import os
import time
from dataclasses import replace
from datetime import datetime

from drivelab.data.record import Recorder
from drivelab.driving.loop import drive
from drivelab.driving.parts import RecorderPart
from drivelab.driving.pilots import ExpertPilot
from drivelab.sim.camera import select_cameras
from drivelab.sim.expert import ExpertConfig
from drivelab.sim.simulator import SimConfig, Simulator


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
) -> dict:
    """Drive the expert on each track and append the frames to ``out_dir``. Returns a summary."""
    cfg = sim_config or SimConfig()
    select_cameras(cfg.cameras, list(cameras))  # unknown names fail before anything is written
    if fps > 1 / cfg.dt_s + 1e-9:
        cfg = replace(cfg, dt_s=1.0 / fps)
    wall = time.perf_counter()
    rec = Recorder(out_dir, cameras=cameras, fps=fps, header=header, clock_start=clock_start, relative_paths=relative_paths)
    results = []
    try:
        for k, track in enumerate(tracks):
            sim = Simulator(track, cfg)
            part = RecorderPart(rec, {"laps": laps, "seconds": seconds, "noise_std": noise_std, "speed_mph": speed_mph, "seed": seed + k})
            pilot = ExpertPilot(ExpertConfig(speed_mph=speed_mph, noise_std=noise_std), seed=seed + k)
            res = drive(sim, pilot, laps=laps, max_seconds=seconds, parts=[part], progress=progress)
            results.append(res.summary())
    finally:
        rec.close()
    wall = time.perf_counter() - wall
    simulated = sum(r["elapsed_s"] for r in results)
    return {"rows": rec.rows, "out": str(out_dir), "drives": results, "wall_s": wall, "realtime_factor": simulated / wall if wall else 0.0}
