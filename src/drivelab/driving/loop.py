"""The drive loop: any pilot steers the simulated car while parts (video, recorder, labeller) watch.

As in Donkeycar, driving is a pipeline. Each step the loop renders every camera that the pilot
or a part needs — once — and builds one :class:`~drivelab.types.Observation`; the pilot turns it
into controls; every part then sees the same :class:`Step` (the observation, the controls, the
expert's label when there is one) before the car moves.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass, field, replace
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
    route_length_m: float = 0.0  #: on a route: its length as planned (0 on a loop)
    route_done_m: float = 0.0  #: on a route: how much of it was driven (planned length minus what was left at the end)
    goal_reached: bool = False
    wrong_turns: int = 0

    @property
    def route_completion(self) -> float:
        """The fraction of the route driven (1.0 at the goal; 0.0 on a loop)."""
        return min(max(self.route_done_m / self.route_length_m, 0.0), 1.0) if self.route_length_m > 0 else 0.0

    @property
    def success(self) -> bool:
        """A route driven to its goal with no intervention (CARLA's success)."""
        return self.goal_reached and self.interventions == 0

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
        if self.route_length_m > 0:
            out.update(
                route_length_m=self.route_length_m,
                route_completion=self.route_completion,
                goal_reached=self.goal_reached,
                wrong_turns=self.wrong_turns,
                success=self.success,
            )
        return out


def _cameras_needed(pilot: Pilot, parts: list[Part] | tuple[Part, ...], index: int, time_s: float) -> list[str]:
    names = list(pilot.cameras)
    for part in parts:
        for c in part.cameras(index, time_s):
            if c not in names:
                names.append(c)
    return names


class DriveLoop:
    """One drive in progress, a step at a time: :func:`drive` runs it to the end, an interactive application (the
    cockpit) steps it in real time and may change its parts, or the pilot's mind, between steps.

    :attr:`observation` is always the next step's: the frames of the car's current state, rendered when first asked
    for (by the next step, or by a viewer right after this one: what it shows then already shows the step's controls).
    """

    def __init__(
        self,
        sim: Simulator,
        pilot: Pilot,
        parts: list[Part] | tuple[Part, ...] = (),
        intervention: InterventionRule | None = None,
        start_s_m: float = 0.0,
        scenario: Scenario | ScenarioConfig | None = None,
    ) -> None:
        check_rig = getattr(pilot, "check_rig", None)  # pilots trained on one camera refuse another
        if check_rig is not None:
            check_rig({name: cam.config for name, cam in sim.cameras.items()})
        self.sim, self.pilot, self.intervention = sim, pilot, intervention
        self.gt = sim.reset(s_m=start_s_m, scenario=scenario)
        pilot.reset()
        self.parts: list[Part] = list(parts)
        for part in self.parts:
            part.start(sim)
        self.index = 0  #: steps driven
        self.lap_times_s: list[float] = []
        self.off_road_steps = self.collision_steps = self.interventions = self.stalls = 0
        self.intervention_xy: list[tuple[float, float]] = []
        self._xy: list[tuple[float, float]] = []
        self._offsets_m: list[float] = []
        self._speeds_mps: list[float] = []
        self._progress_m: list[float] = []
        self._last_stall = 0  # a stall window starts after the last stall intervention (or the rule's start)
        self._observation: Observation | None = None

    @property
    def observation(self) -> Observation:
        """The next step's observation, with a frame of every camera the pilot and the parts need now (a part that joined
        or a pilot that changed since it was rendered gets its cameras added, the others are not rendered again)."""
        needed = _cameras_needed(self.pilot, self.parts, self.index, self.gt.time_s)
        obs = self._observation
        if obs is None:
            obs = self._observe(needed)
        elif missing := [c for c in needed if c not in obs.frames]:
            obs = replace(obs, frames={**obs.frames, **self.sim.render(missing)})
        self._observation = obs
        return obs

    def place_on_lane_center(self) -> GroundTruth:
        """Put the car back on its lane center (the cockpit's reset); not counted as an intervention."""
        self.gt = self.sim.place_on_lane_center()
        self._observation = None
        return self.gt

    def _observe(self, cameras: list[str]) -> Observation:
        sim, gt = self.sim, self.gt
        return Observation(
            frames=sim.render(cameras),
            speed_mps=gt.speed_mps,
            time_s=gt.time_s,
            dt_s=sim.config.dt_s,
            ground_truth=gt,
            track=sim.track,
            scenario=sim.scenario,
            vehicle=sim.config.vehicle,
            command=gt.command,
        )

    def set_intervention(self, rule: InterventionRule | None) -> None:
        """From the next step on, the safety driver follows ``rule`` (None: nobody intervenes); a stall window starts now."""
        self.intervention, self._last_stall = rule, self.index

    @property
    def _stall_steps(self) -> int:
        rule = self.intervention
        return round(rule.stall_s / self.sim.config.dt_s) if rule is not None and rule.stall_s else 0

    def _stalled(self, window: int) -> bool:
        """Too little progress over the last ``window`` steps, with nothing in the way that the car should wait for."""
        rule, sim = self.intervention, self.sim
        assert rule is not None
        # from the end: a step whose part failed (the cockpit goes on after one) appended its progress all the same
        if self._progress_m[-1] - self._progress_m[-1 - window] >= rule.stall_progress_m:
            return False
        return nearest_in_path(sim.track, sim.scenario, self.gt, sim.config.vehicle, max_distance_m=rule.stall_blocked_m) is None

    def add_part(self, part: Part) -> None:
        """A part that joins the drive now (it sees the steps from the next one on, with the cameras it asks for)."""
        part.start(self.sim)
        self.parts.append(part)

    def remove_part(self, part: Part) -> None:
        self.parts.remove(part)
        part.close()

    def step(self) -> Step:
        """The pilot acts on :attr:`observation`, the parts see it, the safety driver steps in if the rule says so, and
        the car moves (the next observation is rendered when it is asked for)."""
        sim, gt, obs, rule = self.sim, self.gt, self.observation, self.intervention
        controls = self.pilot.act(obs)
        n = self.index
        hit = rule is not None and rule.triggered(gt)
        self._progress_m.append(gt.progress_m)
        window = self._stall_steps
        if not hit and window and n - self._last_stall >= window and self._stalled(window):
            hit = True
            self.stalls += 1
            self._last_stall = n
        step = Step(n, sim, obs, controls, getattr(self.pilot, "last_label", None), hit)
        for part in self.parts:
            part.on_step(step)
        self._xy.append((gt.x_m, gt.y_m))
        self._offsets_m.append(gt.lateral_offset_m)
        self._speeds_mps.append(gt.speed_mps)
        self.index += 1
        if hit:
            self.interventions += 1
            self.intervention_xy.append((gt.x_m, gt.y_m))
            sim.place_on_lane_center()
        prev_lap = gt.lap
        self.gt = gt = sim.step(controls.throttle, controls.steering, controls.brake)
        self.off_road_steps += gt.off_road
        self.collision_steps += gt.collision
        if gt.lap > prev_lap:
            self.lap_times_s.append(gt.time_s - sum(self.lap_times_s))
        self._observation = None
        return step

    def close(self) -> None:
        """Closes every part (the video's file, ...); the drive's figures stay readable."""
        for part in self.parts:
            part.close()

    def result(self) -> DriveResult:
        n, dt, rule = self.index, self.sim.config.dt_s, self.intervention
        off = np.array(self._offsets_m, np.float32).astype(np.float64)
        speeds = np.array(self._speeds_mps, np.float32)
        return DriveResult(
            track=self.sim.track_seed,
            pilot=self.pilot.name,
            steps=n,
            elapsed_s=n * dt,
            laps_completed=self.gt.lap,
            lap_times_s=list(self.lap_times_s),
            mean_abs_offset_m=float(np.abs(off).mean()) if n else 0.0,
            max_abs_offset_m=float(np.abs(off).max()) if n else 0.0,
            rmse_offset_m=float(np.sqrt((off**2).mean())) if n else 0.0,
            mean_speed_mph=float(speeds.mean() / MPH_TO_MPS) if n else 0.0,
            off_road_steps=int(self.off_road_steps),
            collision_steps=int(self.collision_steps),
            interventions=self.interventions,
            scenario=self.sim.scenario.name,
            stalls=self.stalls,
            penalty_s=rule.penalty_s if rule else 6.0,
            trajectory_xy=np.array(self._xy, np.float32).reshape(-1, 2),
            offsets_m=off.astype(np.float32),
            intervention_xy=list(self.intervention_xy),
            **self._route_figures(),
        )

    def _route_figures(self) -> dict[str, object]:
        sim = self.sim
        if sim.planned_route is None:
            return {}
        planned = sim.planned_route.goal_s_m - sim.planned_route.start_s_m
        left = max(sim.route_remaining_m, 0.0)
        return dict(route_length_m=planned, route_done_m=planned - left, goal_reached=sim.goal_reached, wrong_turns=sim.wrong_turns)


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
    ``until_progress_m`` along the track (a scenario's end), or, on a simulator's route, until the car reaches its goal.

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
    on_route = sim.route is not None
    if on_route:
        laps = 1 << 30
    if max_seconds is None:
        # a car slower than 2 m/s on average is stuck
        max_seconds = (sim.route_remaining_m if on_route else laps * tr.length_m) / 2.0 + 30.0
    max_steps = int(math.ceil(max_seconds / sim.config.dt_s))
    by_time = laps >= 1 << 30 and not on_route
    loop = DriveLoop(sim, pilot, parts, intervention, start_s_m, scenario)
    bar = tqdm(
        total=round(max_seconds) if by_time else round(sim.route_remaining_m if on_route else laps * tr.length_m),
        unit="s" if by_time else "m",
        desc=f"{pilot.name} {'town' if on_route else 'track'} {sim.track_seed}",
        disable=not progress,
        leave=False,
        mininterval=0.2 if sys.stderr.isatty() else 10.0,
    )
    try:
        while loop.index < max_steps and loop.gt.lap < laps and (until_progress_m is None or loop.gt.progress_m < until_progress_m):
            if on_route and sim.goal_reached:
                break
            loop.step()
            done = loop.gt.time_s if by_time else min(loop.gt.progress_m, bar.total)
            bar.update(max(0, round(done) - bar.n))
    finally:
        bar.close()
        loop.close()
    return loop.result()
