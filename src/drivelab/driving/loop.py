"""The drive loop: any pilot steers the simulated car while parts (video, recorder, labeller) watch.

As in Donkeycar, driving is a pipeline. Each step the loop renders every camera that the pilot
or a part needs — once — and builds one :class:`~drivelab.types.Observation`; the pilot turns it
into controls; every part then sees the same :class:`Step` (the observation, the controls, the
expert's label when there is one) before the car moves.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from tqdm import tqdm

from drivelab.driving.interventions import InterventionRule, autonomy
from drivelab.sim.avoidance import nearest_in_path
from drivelab.sim.scenario import Scenario, ScenarioConfig
from drivelab.sim.simulator import GroundTruth, Simulator
from drivelab.types import MPH_TO_MPS, Controls, Observation, Pilot


@dataclass
class Step:
    """One step of a drive, as the parts see it (parts may fill in ``label``)."""

    index: int
    sim: Simulator
    observation: Observation  #: the frames and state when the controls were chosen
    controls: Controls
    label: Controls | None  #: the expert's clean command for this state, when known
    intervention: bool = False

    @property
    def gt(self) -> GroundTruth:
        assert self.observation.ground_truth is not None  # the embedded simulator always reports it
        return self.observation.ground_truth


class Part(Protocol):
    """A drive-loop part. ``cameras(index, time_s)``: the frames it needs at that step (rendered once, shared)."""

    def start(self, sim: Simulator) -> None: ...

    def cameras(self, index: int, time_s: float) -> tuple[str, ...]: ...

    def on_step(self, step: Step) -> None: ...

    def close(self) -> None: ...


class BasePart:
    """Defaults for parts: no cameras, nothing to start or close."""

    def start(self, sim: Simulator) -> None:
        pass

    def cameras(self, index: int, time_s: float) -> tuple[str, ...]:
        return ()

    def on_step(self, step: Step) -> None:
        pass

    def close(self) -> None:
        pass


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
    interventions: int  #: all of them, stalls included
    scenario: str = "none"
    stalls: int = 0  #: interventions for making no progress (see :class:`InterventionRule`)
    penalty_s: float = 6.0
    trajectory_xy: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), np.float32), repr=False)
    offsets_m: np.ndarray = field(default_factory=lambda: np.zeros(0, np.float32), repr=False)
    intervention_xy: list[tuple[float, float]] = field(default_factory=list, repr=False)

    @property
    def autonomy_pct(self) -> float:
        return autonomy(self.interventions, self.elapsed_s, self.penalty_s)

    @property
    def clean_laps(self) -> int:
        """Laps completed without any intervention in the drive."""
        return self.laps_completed if self.interventions == 0 else 0

    def summary(self) -> dict[str, object]:
        keys = (
            "track",
            "pilot",
            "scenario",
            "steps",
            "elapsed_s",
            "laps_completed",
            "lap_times_s",
            "mean_abs_offset_m",
            "max_abs_offset_m",
            "rmse_offset_m",
            "mean_speed_mph",
            "off_road_steps",
            "collision_steps",
            "interventions",
            "stalls",
        )
        out = {k: getattr(self, k) for k in keys}
        out["autonomy_pct"] = self.autonomy_pct
        return out


def _cameras_needed(pilot: Pilot, parts: list[Part] | tuple[Part, ...], index: int, time_s: float) -> list[str]:
    names = list(pilot.cameras)
    for part in parts:
        for c in part.cameras(index, time_s):
            if c not in names:
                names.append(c)
    return names


def _stalled(sim: Simulator, gt: GroundTruth, progress_m: np.ndarray, n: int, window: int, rule: InterventionRule) -> bool:
    """Too little progress over the last ``window`` steps, with nothing in the way that the car should wait for."""
    if progress_m[n] - progress_m[n - window] >= rule.stall_progress_m:
        return False
    return nearest_in_path(sim.track, sim.scenario, gt, sim.config.vehicle, max_distance_m=rule.stall_blocked_m) is None


def drive(
    sim: Simulator,
    pilot: Pilot,
    laps: int | None = 1,
    max_seconds: float | None = None,
    parts: list[Part] | tuple[Part, ...] = (),
    intervention: InterventionRule | None = None,
    progress: bool = True,
    start_s_m: float = 0.0,
    scenario: Scenario | ScenarioConfig | None = None,
    until_progress_m: float | None = None,
) -> DriveResult:
    """Drive ``laps`` laps, or until ``max_seconds`` (``laps=None``: for that long), or until the car has driven
    ``until_progress_m`` along the track (a route's end).

    With an ``intervention`` rule, a safety driver puts the car back on the lane center whenever
    the rule triggers, and the drive goes on (NVIDIA's evaluation protocol). ``scenario``
    replaces the simulator's obstacles for this drive.
    """
    tr = sim.track
    if laps is None:
        if max_seconds is None:
            raise ValueError("give laps or max_seconds")
        laps = 1 << 30
    elif laps < 1:
        raise ValueError(f"laps must be >= 1, got {laps}")
    if max_seconds is None:
        max_seconds = laps * tr.length_m / 2.0 + 30.0  # a car slower than 2 m/s on average is stuck
    check_rig = getattr(pilot, "check_rig", None)  # pilots trained on one camera refuse another
    if check_rig is not None:
        check_rig({name: cam.config for name, cam in sim.cameras.items()})
    gt = sim.reset(s_m=start_s_m, scenario=scenario)
    pilot.reset()
    for part in parts:
        part.start(sim)
    dt = sim.config.dt_s
    max_steps = int(math.ceil(max_seconds / dt))
    xy = np.zeros((max_steps, 2), np.float32)
    offsets = np.zeros(max_steps, np.float32)
    speeds = np.zeros(max_steps, np.float32)
    progress_m = np.zeros(max_steps, np.float64)
    stall_steps = round(intervention.stall_s / dt) if intervention is not None and intervention.stall_s else 0
    last_stall = 0  # a stall window starts after the last stall intervention
    lap_times: list[float] = []
    off_road = collision_steps = interventions = stalls = 0
    intervention_xy: list[tuple[float, float]] = []
    by_time = laps >= 1 << 30
    bar = tqdm(
        total=round(max_seconds) if by_time else round(laps * tr.length_m),
        unit="s" if by_time else "m",
        desc=f"{pilot.name} track {sim.track_seed}",
        disable=not progress,
        leave=False,
        mininterval=0.2 if sys.stderr.isatty() else 10.0,
    )
    n = 0
    try:
        while n < max_steps and gt.lap < laps and (until_progress_m is None or gt.progress_m < until_progress_m):
            frames = sim.render(_cameras_needed(pilot, parts, n, gt.time_s))
            obs = Observation(
                frames=frames,
                speed_mps=gt.speed_mps,
                time_s=gt.time_s,
                dt_s=dt,
                ground_truth=gt,
                track=tr,
                scenario=sim.scenario,
                vehicle=sim.config.vehicle,
            )
            controls = pilot.act(obs)
            hit = intervention is not None and intervention.triggered(gt)
            progress_m[n] = gt.progress_m
            if not hit and stall_steps and n - last_stall >= stall_steps and _stalled(sim, gt, progress_m, n, stall_steps, intervention):
                hit = True
                stalls += 1
                last_stall = n
            step = Step(n, sim, obs, controls, getattr(pilot, "last_label", None), hit)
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
        track=sim.track_seed,
        pilot=pilot.name,
        steps=n,
        elapsed_s=n * dt,
        laps_completed=gt.lap,
        lap_times_s=lap_times,
        mean_abs_offset_m=float(np.abs(off).mean()) if n else 0.0,
        max_abs_offset_m=float(np.abs(off).max()) if n else 0.0,
        rmse_offset_m=float(np.sqrt((off**2).mean())) if n else 0.0,
        mean_speed_mph=float(speeds[:n].mean() / MPH_TO_MPS) if n else 0.0,
        off_road_steps=int(off_road),
        collision_steps=int(collision_steps),
        interventions=interventions,
        scenario=sim.scenario.name,
        stalls=stalls,
        penalty_s=intervention.penalty_s if intervention else 6.0,
        trajectory_xy=xy[:n].copy(),
        offsets_m=off.astype(np.float32),
        intervention_xy=intervention_xy,
    )
