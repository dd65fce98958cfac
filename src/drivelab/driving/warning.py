"""The two-stage warning: obstacle estimates, the warning logic and its drive-loop part.

An :class:`ObstacleEstimator` says, from one observation, whether an obstacle is on
the car's path and how far ahead (:class:`ObstacleEstimate`). This layer defines the interface
and a ground-truth implementation (:class:`GroundTruthEstimator`); the camera model lives in
``drivelab.agv`` and plugs in here. :class:`WarningLogic` turns estimates into two stages as
real systems have (ISO 15623, AGV safety scanners): ``warning`` when the time to collision
drops below ``ttc_warn_s`` (2.4 s) or the obstacle enters the speed-dependent warning field;
``stop`` when it enters the protective field, the stopping distance at the current speed
(reaction + braking) plus a margin. :class:`WarningPart` runs it in the drive loop and scores
it against the ground truth, per hazard (an obstacle, or a group of them: the cones of a taper):
the lead time (ground-truth time to collision when the warning came), missed hazards and false
warnings. :func:`draw_fields` draws the warning's fields on a top-down view.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from drivelab import _validate as v
from drivelab._draw import put_label
from drivelab.driving.loop import BasePart, Step
from drivelab.sim.avoidance import nearest_in_path, obstacle_groups
from drivelab.sim.simulator import Simulator
from drivelab.sim.vehicle import VehicleConfig
from drivelab.types import Observation

WARN_STATES = ("clear", "warning", "stop")


@dataclass(frozen=True)
class ObstacleEstimate:
    """What an estimator sees: an obstacle on the car's path (or not), and how far ahead of the front bumper."""

    in_path: bool
    distance_m: float = math.inf
    score: float = 1.0  #: the estimator's confidence that an obstacle is in the path, in [0, 1]


class ObstacleEstimator(Protocol):
    """Anything that estimates the nearest in-path obstacle from an observation; ``cameras``: the frames it needs."""

    cameras: tuple[str, ...]

    def reset(self) -> None: ...

    def estimate(self, observation: Observation) -> ObstacleEstimate: ...


class GroundTruthEstimator:
    """The simulator's ground truth as an estimator: the nearest obstacle on the car's lane ahead."""

    cameras: tuple[str, ...] = ()

    def __init__(self, max_distance_m: float = 60.0) -> None:
        self.max_distance_m = max_distance_m

    def reset(self) -> None:
        pass

    def estimate(self, observation: Observation) -> ObstacleEstimate:
        gt = observation.require_ground_truth("the ground-truth obstacle estimator")
        if observation.scenario is None or not observation.scenario.obstacles:
            return ObstacleEstimate(False)
        o = nearest_in_path(observation.track, observation.scenario, gt, max_distance_m=self.max_distance_m)  # type: ignore[arg-type]
        return ObstacleEstimate(False) if o is None else ObstacleEstimate(True, max(o.distance_m, 0.0))


@dataclass(frozen=True)
class WarningConfig:
    """The two stages: a warning (time to collision or the warning field) and a protective stop (the protective field)."""

    ttc_warn_s: float = 2.4  #: warn when the time to collision drops below this (NHTSA's pass line is 2.1 s)
    #: the warning field reaches this many seconds of driving beyond the protective field (1.5 s: at 9 mph the field
    #: warns at 2.6 s, a margin for a camera's range error — up to 1.5 m too far at 8-10 m, measured — over NHTSA's 2.1 s) ...
    warning_field_s: float = 1.5
    warning_field_margin_m: float = 1.0  #: ... plus this
    reaction_s: float = 0.3  #: detection + response time in the protective field (a scanner's response time)
    braking_mps2: float = 4.0  #: the deceleration the protective field assumes
    protective_margin_m: float = 0.35  #: the supplement beyond the stopping distance (SICK: 0.2-0.35 m)
    min_speed_mps: float = 0.3  #: slower than this the time to collision is not computed
    hold_s: float = 0.3  #: a state is left only after the estimate has allowed it for this long (no flicker)

    def __post_init__(self) -> None:
        o = "WarningConfig"
        for f in ("ttc_warn_s", "reaction_s", "braking_mps2", "min_speed_mps"):
            v.positive(o, f, getattr(self, f))
        for f in ("warning_field_s", "warning_field_margin_m", "protective_margin_m", "hold_s"):
            v.non_negative(o, f, getattr(self, f))

    def protective_field_m(self, speed_mps: float) -> float:
        """Stopping distance at ``speed_mps`` (reaction + braking) plus the margin."""
        return speed_mps * self.reaction_s + speed_mps**2 / (2 * self.braking_mps2) + self.protective_margin_m

    def warning_field_m(self, speed_mps: float) -> float:
        return self.protective_field_m(speed_mps) + speed_mps * self.warning_field_s + self.warning_field_margin_m


class WarningLogic:
    """Estimates -> ``clear`` / ``warning`` / ``stop``, with the closing speed from successive distances."""

    def __init__(self, config: WarningConfig | None = None) -> None:
        self.config = config or WarningConfig()
        self.reset()

    def reset(self) -> None:
        self.state = "clear"
        self.ttc_s = math.inf
        self._prev: tuple[float, float] | None = None  # (time, distance)
        self._closing = 0.0
        self._calm_since: float | None = None

    def update(self, estimate: ObstacleEstimate, speed_mps: float, time_s: float) -> str:
        cfg = self.config
        want, ttc = "clear", math.inf
        if estimate.in_path and math.isfinite(estimate.distance_m):
            d = estimate.distance_m
            closing = speed_mps  # a static obstacle unless the distances say otherwise
            if self._prev is not None and time_s > self._prev[0]:
                rate = (self._prev[1] - d) / (time_s - self._prev[0])
                self._closing = 0.8 * self._closing + 0.2 * rate if self._closing else rate
                closing = min(speed_mps, max(self._closing, 0.0)) if abs(d - self._prev[1]) < 5.0 else speed_mps
            self._prev = (time_s, d)
            if closing > cfg.min_speed_mps:
                ttc = d / closing
            if d <= cfg.protective_field_m(speed_mps):
                want = "stop"
            elif ttc <= cfg.ttc_warn_s or d <= cfg.warning_field_m(speed_mps):
                want = "warning"
        else:
            self._prev, self._closing = None, 0.0
        self.ttc_s = ttc
        rank = WARN_STATES.index
        if rank(want) >= rank(self.state):
            self.state, self._calm_since = want, None
        else:  # leave a higher state only after it has been unneeded for hold_s
            self._calm_since = time_s if self._calm_since is None else self._calm_since
            if time_s - self._calm_since >= cfg.hold_s:
                self.state, self._calm_since = want, None
        return self.state


@dataclass
class WarningEvent:
    time_s: float
    state: str  #: warning or stop
    obstacle: int  #: the in-path obstacle (ground truth) it refers to, -1: none (a false warning)
    ttc_s: float  #: ground-truth time to collision at that moment (distance / closing speed; inf: not closing)
    distance_m: float  #: ground-truth distance


class WarningPart(BasePart):
    """Runs an estimator and the warning logic each step; scores the warnings against the ground truth.

    ``state`` is the current warning state (the dashboard reads it). The hazards scored are the obstacle groups of
    :func:`~drivelab.sim.avoidance.obstacle_groups` (a box, a stopped car, a group of cones, a line across the road;
    each named by its lowest obstacle index). A group counts as *due* once one of its standing obstacles is the nearest
    in the car's path within 2.4 s of driving (5 m when slow) and the bumper has not reached it; its lead time is the
    ground-truth time to collision (distance over closing speed) of its nearest obstacle in the path at its first
    warning, or the lowest it fell to before, if lower — once warned, a group of cones is not warned again cone by
    cone. A warning with no in-path obstacle within ``false_m`` ahead is a false warning.
    """

    def __init__(self, estimator: ObstacleEstimator | None = None, config: WarningConfig | None = None, false_m: float = 30.0) -> None:
        self.estimator = estimator or GroundTruthEstimator()
        self.logic = WarningLogic(config)
        self.false_m = false_m
        self.state = "clear"
        self.estimate = ObstacleEstimate(False)
        self.events: list[WarningEvent] = []
        self.lead_s: dict[int, float] = {}  #: obstacle group -> lead time (ground-truth TTC at its first warning)
        self.due: set[int] = set()  #: groups of standing in-path obstacles that were approached (they had to be warned)
        self.distance_m = 0.0

    def start(self, sim: Simulator) -> None:
        self.estimator.reset()
        self.logic.reset()
        self.estimate = ObstacleEstimate(False)
        self.state, self.events, self.lead_s, self.due, self.distance_m = "clear", [], {}, set(), 0.0
        self._last_progress = 0.0
        self._group = obstacle_groups(sim.scenario, sim.track.length_m)
        self._lowest_ttc_s: dict[int, float] = {}  # group -> its lowest TTC while in the path and not yet warned of

    def cameras(self, index: int, time_s: float) -> tuple[str, ...]:
        return tuple(self.estimator.cameras)

    def on_step(self, step: Step) -> None:
        gt, obs = step.gt, step.observation
        self.distance_m += max(0.0, gt.progress_m - self._last_progress)
        self._last_progress = gt.progress_m
        self.estimate = self.estimator.estimate(obs)
        prev = self.state
        self.state = self.logic.update(self.estimate, gt.speed_mps, gt.time_s)
        sc = step.sim.scenario
        truth = nearest_in_path(step.sim.track, sc, gt, step.sim.config.vehicle, max_distance_m=self.false_m) if sc.obstacles else None
        ttc, group = math.inf, -1
        if truth is not None:
            # range over range rate, as a forward-collision warning's TTC: a vehicle moving ahead closes at the speed difference
            closing_mps = gt.speed_mps - truth.speed_mps
            ttc = truth.distance_m / closing_mps if closing_mps > 0.1 else math.inf
            group = self._group[truth.index]
        if truth is not None and truth.speed_mps == 0.0 and 0.0 <= truth.distance_m <= max(gt.speed_mps * 2.4, 5.0):
            # due while still ahead of the bumper: a group the car cuts into from the side, first in its path when the
            # bumper is already beside it, could not have been warned of
            self.due.add(group)
        if truth is not None and group not in self.lead_s:
            if self.state != "clear" and self.estimate.in_path:
                # the group's warning: the first step it is in the path while the warning is on and the camera sees
                # something there (a warning still on from the group before counts from the moment this one comes into
                # the path); scored at the lowest TTC the approach fell to before it: a car that slowed or stopped
                # unwarned (the TTC of a standing car is inf) was warned that late, not with all the time in the world
                self.lead_s[group] = max(min(ttc, self._lowest_ttc_s.pop(group, math.inf)), 0.0)
            else:
                self._lowest_ttc_s[group] = min(ttc, self._lowest_ttc_s.get(group, math.inf))
        if WARN_STATES.index(self.state) > WARN_STATES.index(prev):
            self.events.append(
                WarningEvent(gt.time_s, self.state, -1 if truth is None else truth.index, ttc, truth.distance_m if truth else math.inf)
            )

    @property
    def missed(self) -> list[int]:
        """Groups of standing in-path obstacles approached without any warning before."""
        return sorted(self.due - set(self.lead_s))

    @property
    def false_warnings(self) -> int:
        return sum(1 for e in self.events if e.obstacle < 0 and (e.state == "warning" or e.state == "stop"))


_FIELD_COLORS = {"protective": (230, 40, 40), "warning": (250, 190, 30)}


def draw_fields(topdown: np.ndarray, span_m: float, vehicle: VehicleConfig, speed_mps: float, warning: WarningPart) -> np.ndarray:
    """The warning and protective fields ahead of the car on a heading-up top-down view (car at the center); the active one filled."""
    import cv2

    img = topdown.copy()
    h, w = img.shape[:2]
    ppm = w / span_m
    cx, cy = w / 2, h / 2
    front = cy - vehicle.length_m / 2 * ppm
    half = (vehicle.width_m / 2 + 0.5) * ppm
    cfg = warning.logic.config
    fields = (("warning", cfg.warning_field_m(speed_mps)), ("protective", cfg.protective_field_m(speed_mps)))
    active = {"warning": "warning", "stop": "protective"}.get(warning.state)
    for name, length in fields:
        p0, p1 = (int(cx - half), int(front - length * ppm)), (int(cx + half), int(front))
        if name == active:
            over = img.copy()
            cv2.rectangle(over, p0, p1, _FIELD_COLORS[name], -1)
            img = cv2.addWeighted(over, 0.45, img, 0.55, 0)
        cv2.rectangle(img, p0, p1, _FIELD_COLORS[name], 1, cv2.LINE_AA)
    label = warning.state.upper()
    put_label(img, label, (6, 18), 0.5, _FIELD_COLORS.get(active or "", (40, 200, 60)))
    return img
