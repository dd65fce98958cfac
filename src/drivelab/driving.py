"""The drive loop: a pilot steers the simulated car while parts (video, recorder, ...) watch.

As in Donkeycar, driving is a pipeline: each step the pilot reads the car's state (and its
cameras, if it wants them) and returns controls; every part then sees the step (the ground
truth before the controls act, the controls and the expert's label) before the car moves.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass, field
from typing import Protocol

import cv2
import numpy as np
from tqdm import tqdm

from drivelab.sim.expert import Controls, ExpertConfig, ExpertDriver
from drivelab.sim.render import track_minimap
from drivelab.sim.simulator import GroundTruth, Simulator
from drivelab.sim.vehicle import MPH_TO_MPS
from drivelab.video import VideoWriter, dashboard


class Pilot(Protocol):
    name: str

    def reset(self, sim: Simulator) -> None: ...

    def act(self, sim: Simulator, gt: GroundTruth) -> Controls: ...


class ExpertPilot:
    """The ground-truth expert; ``last_label`` is its clean command (the recording label)."""

    name = "expert"

    def __init__(self, config: ExpertConfig | None = None, seed: int = 0) -> None:
        self.config, self.seed = config or ExpertConfig(), seed
        self.driver: ExpertDriver | None = None
        self.last_label: Controls | None = None

    def reset(self, sim: Simulator) -> None:
        self.driver = ExpertDriver(sim, self.config, self.seed)

    def act(self, sim: Simulator, gt: GroundTruth) -> Controls:
        assert self.driver is not None, "reset() the pilot first"
        executed, self.last_label = self.driver.act(gt)
        return executed


@dataclass
class Step:
    index: int
    sim: Simulator
    gt: GroundTruth  #: state when the controls were chosen (what the cameras see now)
    controls: Controls
    label: Controls | None  #: the expert's command for this state, when the pilot has one
    intervention: bool = False


class Part(Protocol):
    def on_step(self, step: Step) -> None: ...

    def close(self) -> None: ...


@dataclass
class DriveResult:
    track: int
    pilot: str
    steps: int
    elapsed_s: float
    laps_completed: int
    lap_times_s: list[float]
    mean_abs_offset_m: float
    max_abs_offset_m: float
    rmse_offset_m: float
    mean_speed_mph: float
    off_road_steps: int
    collision_steps: int
    interventions: int
    trajectory_xy: np.ndarray = field(repr=False)
    offsets_m: np.ndarray = field(repr=False)
    intervention_xy: list[tuple[float, float]] = field(default_factory=list, repr=False)

    @property
    def autonomy_pct(self) -> float:
        return autonomy(self.interventions, self.elapsed_s)

    def summary(self) -> dict[str, object]:
        keys = ("track", "pilot", "steps", "elapsed_s", "laps_completed", "lap_times_s", "mean_abs_offset_m", "max_abs_offset_m",
                "rmse_offset_m", "mean_speed_mph", "off_road_steps", "collision_steps", "interventions")
        out = {k: getattr(self, k) for k in keys}
        out["autonomy_pct"] = self.autonomy_pct
        return out


def autonomy(interventions: int, elapsed_s: float, penalty_s: float = 6.0) -> float:
    """NVIDIA's autonomy metric: (1 − interventions · 6 s / elapsed s) · 100, floored at 0."""
    if elapsed_s <= 0:
        raise ValueError(f"elapsed time must be positive, got {elapsed_s}")
    return max(0.0, (1.0 - interventions * penalty_s / elapsed_s) * 100.0)


class VideoPart:
    """Writes the dashboard (three cameras, top-down view, track map, telemetry) to an MP4."""

    def __init__(self, path: str, cameras: list[str] | None = None, fps: float = 30.0, every: int = 1) -> None:
        self.writer = VideoWriter(path, fps / every)
        self.cameras, self.every = cameras, every
        self._minimap: tuple[np.ndarray, np.ndarray] | None = None
        self._trail: list[tuple[float, float]] = []

    def on_step(self, step: Step) -> None:
        sim, gt = step.sim, step.gt
        self._trail.append((gt.x_m, gt.y_m))
        if step.index % self.every:
            return
        if self._minimap is None:
            self._minimap = track_minimap(sim.world, 240)
        base, a = self._minimap
        mm = base.copy()
        p = a @ np.array([gt.x_m, gt.y_m, 1.0])
        cv2.circle(mm, (int(p[0]), int(p[1])), 5, (250, 210, 30), -1, cv2.LINE_AA)
        names = self.cameras or [n for n in ("left", "center", "right") if n in sim.cameras] or sim.camera_names
        frames = sim.render(names)
        cams = [frames[n] for n in names]
        h = cams[0].shape[0]
        topdown = sim.render_topdown(240, 50.0, np.array(self._trail[-600:]))
        lines = [f"track {sim.track_seed}  t {gt.time_s:6.1f} s  lap {gt.lap}", f"speed {gt.speed_mps / MPH_TO_MPS:5.1f} mph",
                 f"offset d {gt.lateral_offset_m:+.2f} m", f"heading err {math.degrees(gt.heading_error_rad):+.1f} deg"]
        if step.intervention:
            lines.append("INTERVENTION")
        steer = {"command": (step.controls.steering, (250, 210, 30))}
        if step.label is not None:
            steer["expert"] = (step.label.steering, (90, 200, 255))
        frame = dashboard([c if c.shape[0] == h else cv2.resize(c, (c.shape[1] * h // c.shape[0], h)) for c in cams], topdown, mm, lines, steer)
        self.writer.write(frame)

    def close(self) -> None:
        self.writer.close()


def drive(sim: Simulator, pilot: Pilot, laps: int | None = 1, max_seconds: float | None = None, parts: list[Part] | tuple[Part, ...] = (),
          intervention_offset_m: float | None = None, progress: bool = True, start_s_m: float = 0.0) -> DriveResult:
    """Drive ``laps`` laps, or until ``max_seconds`` (``laps=None``: for that long). With ``intervention_offset_m`` set, a safety
    driver puts the car back on the lane center whenever it is farther than that from it, leaves
    the road or collides, and the run goes on (NVIDIA's evaluation protocol)."""
    tr = sim.track
    if laps is None:
        if max_seconds is None:
            raise ValueError("give laps or max_seconds")
        laps = 1 << 30
    elif laps < 1:
        raise ValueError(f"laps must be >= 1, got {laps}")
    if max_seconds is None:
        max_seconds = laps * tr.length_m / 2.0 + 30.0  # a car slower than 2 m/s on average is stuck
    gt = sim.reset(s_m=start_s_m)
    pilot.reset(sim)
    max_steps = int(math.ceil(max_seconds / sim.config.dt_s))
    xy = np.zeros((max_steps, 2), np.float32)
    offsets = np.zeros(max_steps, np.float32)
    speeds = np.zeros(max_steps, np.float32)
    lap_times: list[float] = []
    off_road = collision_steps = interventions = 0
    intervention_xy: list[tuple[float, float]] = []
    by_time = laps >= 1 << 30
    bar = tqdm(total=round(max_seconds) if by_time else round(laps * tr.length_m), unit="s" if by_time else "m", desc=f"{pilot.name} track {sim.track_seed}", disable=not progress, leave=False,
               mininterval=0.2 if sys.stderr.isatty() else 10.0)
    n = 0
    try:
        while n < max_steps and gt.lap < laps:
            controls = pilot.act(sim, gt)
            label = getattr(pilot, "last_label", None)
            hit = False
            if intervention_offset_m is not None and (abs(gt.lateral_offset_m) > intervention_offset_m or gt.off_road or gt.collision):
                hit = True
            step = Step(n, sim, gt, controls, label, hit)
            for part in parts:
                part.on_step(step)
            xy[n] = gt.x_m, gt.y_m
            offsets[n] = gt.lateral_offset_m
            speeds[n] = gt.speed_mps
            n += 1
            if hit:
                interventions += 1
                intervention_xy.append((gt.x_m, gt.y_m))
                sim.place_on_lane_center()
            prev_lap = gt.lap
            gt = sim.step(controls.throttle, controls.steering, controls.brake)
            off_road += gt.off_road
            collision_steps += gt.collision
            if gt.lap > prev_lap:
                lap_times.append(gt.time_s - (sum(lap_times)))
            done = gt.time_s if by_time else min(gt.progress_m, laps * tr.length_m)
            bar.update(max(0, round(done) - bar.n))
    finally:
        bar.close()
        for part in parts:
            part.close()
    off = offsets[:n].astype(np.float64)
    return DriveResult(
        track=sim.track_seed, pilot=pilot.name, steps=n, elapsed_s=n * sim.config.dt_s, laps_completed=gt.lap, lap_times_s=lap_times,
        mean_abs_offset_m=float(np.abs(off).mean()) if n else 0.0, max_abs_offset_m=float(np.abs(off).max()) if n else 0.0,
        rmse_offset_m=float(np.sqrt((off ** 2).mean())) if n else 0.0, mean_speed_mph=float(speeds[:n].mean() / MPH_TO_MPS) if n else 0.0,
        off_road_steps=int(off_road), collision_steps=int(collision_steps), interventions=interventions, trajectory_xy=xy[:n].copy(),
        offsets_m=off.astype(np.float32), intervention_xy=intervention_xy)
