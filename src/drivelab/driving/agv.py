"""Obstacles on the route: the two-stage warning, scenario metrics and the scenario evaluation.

**Warning.** An :class:`ObstacleEstimator` says, from one observation, whether an obstacle is on
the car's path and how far ahead (:class:`ObstacleEstimate`). This layer defines the interface
and a ground-truth implementation (:class:`GroundTruthEstimator`); the camera model lives in
``drivelab.agv`` and plugs in here. :class:`WarningLogic` turns estimates into two stages as
real systems have (ISO 15623, AGV safety scanners): ``warning`` when the time to collision
drops below ``ttc_warn_s`` (2.4 s) or the obstacle enters the speed-dependent warning field;
``stop`` when it enters the protective field, the stopping distance at the current speed
(reaction + braking) plus a margin. :class:`WarningPart` runs it in the drive loop and scores
it against the ground truth, per hazard (an obstacle, or a group of them: the cones of a taper):
the lead time (ground-truth time to collision when the warning came), missed hazards and false
warnings.

**Metrics.** :class:`ScenarioMetricsPart` watches a drive: collisions counted once per
obstacle, stops (correct when the scenario asks for one and an obstacle blocks the lane ahead,
unnecessary otherwise), the smallest lateral clearance while beside an obstacle, and the
time and distance until the car is back within 0.3 m of its lane center after each pass.
:func:`driving_score` is CARLA's: route completion × Π p_j^(n_j).

**Evaluation.** :func:`evaluate_scenarios` drives every pilot over tracks × scenario seeds of
a named scenario; :func:`agv_table` prints the figures beside the usual table.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np

from drivelab import _validate as v
from drivelab._draw import put_label
from drivelab._io import atomic_write_text
from drivelab.driving.evaluate import Evaluation, unique_names
from drivelab.driving.interventions import InterventionRule
from drivelab.driving.loop import BasePart, DriveResult, Step, drive
from drivelab.driving.pilots import PilotSpec
from drivelab.sim.avoidance import ObstacleAhead, body_gap_m, footprint_half, nearest_in_path, obstacle_groups, obstacles_ahead
from drivelab.sim.scenario import SCENARIO_INFO, ScenarioConfig, check_scenario_seeds, scenario_info
from drivelab.sim.simulator import GroundTruth, SimConfig, Simulator
from drivelab.sim.vehicle import VehicleConfig
from drivelab.types import MPH_TO_MPS, Observation, Pilot

#: CARLA leaderboard infraction coefficients (docs/agv reference): collisions by the kind of object hit
COLLISION_PENALTY: dict[str, float] = {"stopped_car": 0.60, "parked_car": 0.60, "cone": 0.65, "box": 0.65}
STATIC_COLLISION_PENALTY = 0.65  #: any other object (layout)
WARN_STATES = ("clear", "warning", "stop")
RETURN_BAND_M = 0.3  #: "back in the lane": within this of the lane center
RETURN_TARGET_S = 5.0  #: the issue's target: back within RETURN_BAND_M this soon after each pass


# --- the warning ------------------------------------------------------------------------------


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


# --- metrics ----------------------------------------------------------------------------------


@dataclass
class ReturnToLane:
    """After a pass: how long, and how far, until the car was back within 0.3 m of its lane center."""

    obstacles: tuple[int, ...]
    time_s: float  #: inf: it never came back (by itself: a safety driver's re-centring is no return)
    distance_m: float
    #: the safety driver put the car back on its lane before it came back by itself (in scenario runs: it strayed more
    #: than 4 m from its lane's center — past the other lane's — or left the road)
    intervened: bool = False


class ScenarioMetricsPart(BasePart):
    """Collisions once per obstacle, stops, clearance while passing, and the return to the lane after each pass."""

    def __init__(self, stop_speed_mps: float = 0.2, stop_min_s: float = 1.0, stop_reach_m: float = 20.0) -> None:
        self.stop_speed_mps, self.stop_min_s, self.stop_reach_m = stop_speed_mps, stop_min_s, stop_reach_m

    def start(self, sim: Simulator) -> None:
        self.sim = sim
        sc = sim.scenario
        self.hits: dict[int, str] = {}
        self.correct_stops = self.unnecessary_stops = 0
        self.min_clearance_m = math.inf
        self.returns: list[ReturnToLane] = []
        self._passed: set[int] = set()
        self._open: tuple[tuple[int, ...], float, float] | None = None  # (obstacles, time, progress) of a pass not yet returned
        self._still_since: float | None = None
        self._stop_counted = False
        info = SCENARIO_INFO.get(sc.name)
        self._action = info.action if info is not None else "any"
        self._half = [footprint_half(o) for o in sc.obstacles]

    def on_step(self, step: Step) -> None:
        gt, sim = step.gt, self.sim
        sc = sim.scenario
        if gt.collision_index >= 0 and gt.collision_index not in self.hits:
            self.hits[gt.collision_index] = sc.obstacles[gt.collision_index].kind
        if not sc.obstacles:
            self._stops(gt, None)
            return
        ahead = obstacles_ahead(sim.track, sc, gt, sim.config.vehicle)
        car = sim.config.vehicle
        for o in ahead:
            hs = self._half[o.index][0]
            center_ahead = o.distance_m + hs + car.length_m / 2  # center to center along the road
            if abs(center_ahead) < hs + car.length_m / 2:  # beside it: the gap between the two bodies is the clearance
                # (not the lateral gap less the car's yawed half width: a car turning back to its lane past a cone
                # would read a metre into it while it cleared it)
                self.min_clearance_m = min(self.min_clearance_m, body_gap_m(sim.track, sc.obstacles[o.index], gt, car))
            if o.in_lane and o.speed_mps == 0.0 and o.index not in self._passed and center_ahead < -(hs + car.length_m / 2):
                self._passed.add(o.index)  # the car's rear has passed it
                prev = self._open[0] if self._open else ()
                self._open = (prev + (o.index,), gt.time_s, gt.progress_m)
        if self._open is not None and abs(gt.lateral_offset_m) <= RETURN_BAND_M:
            obs, t0, p0 = self._open
            self.returns.append(ReturnToLane(obs, gt.time_s - t0, gt.progress_m - p0))
            self._open = None
        if step.intervention:  # the re-centring that follows is not the car's return
            # beside a standing obstacle of its lane, the safety driver puts the car down just past it: that pass failed too
            beside = tuple(
                o.index
                for o in ahead
                if o.in_lane and o.speed_mps == 0.0 and o.index not in self._passed and o.distance_m <= 0.0
                and o.distance_m + 2 * self._half[o.index][0] + car.length_m >= 0.0
            )  # fmt: skip
            self._passed.update(beside)
            if self._open is not None or beside:
                self.returns.append(ReturnToLane((self._open[0] if self._open else ()) + beside, math.inf, math.inf, intervened=True))
            self._open = None
        blocking = next((o for o in ahead if o.in_lane and 0.0 <= o.distance_m <= self.stop_reach_m), None)
        self._stops(gt, blocking)

    def _stops(self, gt: GroundTruth, blocking: ObstacleAhead | None) -> None:
        if gt.speed_mps < self.stop_speed_mps and gt.progress_m > 1.0:
            self._still_since = gt.time_s if self._still_since is None else self._still_since
            if not self._stop_counted and gt.time_s - self._still_since >= self.stop_min_s:
                self._stop_counted = True
                if blocking is not None and self._action in ("stop", "any", "follow"):
                    self.correct_stops += 1
                else:
                    self.unnecessary_stops += 1
        else:
            self._still_since, self._stop_counted = None, False

    def close(self) -> None:
        if self._open is not None:
            self.returns.append(ReturnToLane(self._open[0], math.inf, math.inf))
            self._open = None


def driving_score(route_completion_pct: float, collisions_by_kind: dict[str, int]) -> float:
    """CARLA's driving score of one route: route completion × Π p_j^(n_j) over the collisions by kind."""
    p = 1.0
    for kind, n in collisions_by_kind.items():
        p *= COLLISION_PENALTY.get(kind, STATIC_COLLISION_PENALTY) ** n
    return route_completion_pct * p


@dataclass
class ScenarioRun:
    """One pilot on one (track, scenario, seed): the AGV figures beside the drive's own result."""

    pilot: str
    track: int
    scenario: str
    seed: int
    route_m: float
    progress_m: float
    collisions: dict[str, int]  #: obstacles hit, by kind (each obstacle once)
    correct_stops: int
    unnecessary_stops: int
    min_clearance_m: float  #: the smallest gap (m) between the car's body and an obstacle beside it (0: touching; inf: none)
    returns: list[ReturnToLane]
    lead_times_s: list[float]  #: one per warned hazard (an obstacle group of ``obstacle_groups``), by its lowest index
    missed: int  #: hazards (obstacle groups) approached and never warned of
    false_warnings: int
    warnings_distance_m: float
    off_road_steps: int
    interventions: int

    @property
    def route_completion_pct(self) -> float:
        return 100.0 * min(max(self.progress_m, 0.0) / self.route_m, 1.0) if self.route_m > 0 else 0.0

    @property
    def driving_score(self) -> float:
        return driving_score(self.route_completion_pct, self.collisions)

    def summary(self) -> dict[str, object]:
        out = asdict(self)
        out["route_completion_pct"] = self.route_completion_pct
        out["driving_score"] = self.driving_score
        return out


@dataclass
class ScenarioEvaluation:
    pilot: str
    runs: list[ScenarioRun]
    drives: list[DriveResult] = field(repr=False, default_factory=list)

    def overall(self) -> dict[str, float]:
        r = self.runs
        km = sum(max(x.progress_m, 0.0) for x in r) / 1000.0
        kinds: dict[str, int] = {}
        for x in r:
            for k, n in x.collisions.items():
                kinds[k] = kinds.get(k, 0) + n
        rt = [y.time_s for x in r for y in x.returns]
        rd = [y.distance_m for x in r for y in x.returns]
        lead = [t for x in r for t in x.lead_times_s]
        wkm = sum(x.warnings_distance_m for x in r) / 1000.0
        return {
            "runs": len(r),
            "km": km,
            "route_completion_pct": float(np.mean([x.route_completion_pct for x in r])) if r else 0.0,
            "driving_score": float(np.mean([x.driving_score for x in r])) if r else 0.0,
            "collisions": sum(kinds.values()),
            "collisions_per_km": {k: n / km for k, n in sorted(kinds.items())} if km > 0 else {},
            "correct_stops": sum(x.correct_stops for x in r),
            "unnecessary_stops": sum(x.unnecessary_stops for x in r),
            "min_clearance_m": min((x.min_clearance_m for x in r), default=math.inf),
            "passes": len(rt),
            "passes_back_within_5s": sum(1 for t in rt if t <= RETURN_TARGET_S),
            "passes_intervened": sum(1 for x in r for y in x.returns if y.intervened),
            "interventions": sum(x.interventions for x in r),
            "return_time_median_s": float(np.median(rt)) if rt else math.nan,
            "return_time_max_s": max(rt) if rt else math.nan,
            "return_distance_median_m": float(np.median(rd)) if rd else math.nan,
            "return_distance_max_m": max(rd) if rd else math.nan,
            "lead_time_median_s": float(np.median(lead)) if lead else math.nan,
            "lead_time_min_s": min(lead) if lead else math.nan,
            "missed": sum(x.missed for x in r),
            "false_warnings_per_km": sum(x.false_warnings for x in r) / wkm if wkm > 0 else 0.0,
        }

    def evaluation(self, rule: InterventionRule) -> Evaluation:
        """The drives as an ordinary :class:`Evaluation` (the usual table)."""
        return Evaluation(self.pilot, self.drives, rule)


#: the safety driver in scenario runs: passing means leaving the lane, so only leaving the road is an intervention;
#: collisions are counted once per obstacle instead of re-centring the car
SCENARIO_RULE = InterventionRule(offset_m=4.0, off_road=True, collision=False)


def route_time_limit_s(route_m: float, speed_mps: float, lead_speeds_mps: Sequence[float] = ()) -> float:
    """Simulated time for a scenario's route: at the set speed (or the slowest lead's) plus 20 % and 15 s."""
    v_ref = min([speed_mps, *[s for s in lead_speeds_mps if s > 0]])
    return route_m / max(v_ref, 0.5) * 1.2 + 15.0


def run_scenario(
    sim: Simulator,
    pilot: Pilot,
    scenario: str,
    seed: int,
    speed_mps: float,
    estimator: ObstacleEstimator | None = None,
    warning: WarningConfig | None = None,
    parts: Sequence[BasePart] = (),
    progress: bool = False,
    max_seconds: float | None = None,
) -> tuple[ScenarioRun, DriveResult]:
    """One drive of ``pilot`` over the route of ``scenario`` with ``seed`` on the simulator's track.

    A :class:`WarningPart` among ``parts`` is the run's warning (so that a :class:`~drivelab.driving.parts.VideoPart`
    placed after it can draw its fields); ``estimator`` and ``warning`` then must be left out.
    """
    cfg = ScenarioConfig(scenario, seed)
    sc = cfg.build(sim.track)
    route = sc.route_m if sc.route_m is not None else sim.track.length_m
    limit = max_seconds or route_time_limit_s(route, speed_mps, [o.speed_mps for o in sc.obstacles])
    given = [p for p in parts if isinstance(p, WarningPart)]
    if len(given) > 1 or (given and (estimator is not None or warning is not None)):
        raise ValueError("run_scenario: pass one WarningPart in parts, or estimator/warning, not both")
    metrics = ScenarioMetricsPart()
    warn = given[0] if given else WarningPart(estimator, warning)
    all_parts = [metrics, *parts] if given else [metrics, warn, *parts]
    # the run ends at the route's end, as a CARLA route does (what happens beyond it is no part of the route), except
    # where the scenario asks for a stop: its route ends before the obstacles, and the stop and the wait are the test
    info = SCENARIO_INFO.get(scenario)
    until = None if info is not None and info.action == "stop" else route
    result = drive(sim, pilot, None, limit, all_parts, SCENARIO_RULE, progress=progress, scenario=sc, until_progress_m=until)
    kinds: dict[str, int] = {}
    for k in metrics.hits.values():
        kinds[k] = kinds.get(k, 0) + 1
    run = ScenarioRun(
        pilot=pilot.name,
        track=sim.track_seed,
        scenario=scenario,
        seed=seed,
        route_m=route,
        progress_m=sim.ground_truth.progress_m,
        collisions=kinds,
        correct_stops=metrics.correct_stops,
        unnecessary_stops=metrics.unnecessary_stops,
        min_clearance_m=metrics.min_clearance_m,
        returns=metrics.returns,
        lead_times_s=[warn.lead_s[i] for i in sorted(warn.lead_s)],
        missed=len(warn.missed),
        false_warnings=warn.false_warnings,
        warnings_distance_m=warn.distance_m,
        off_road_steps=result.off_road_steps,
        interventions=result.interventions,
    )
    return run, result


def evaluate_scenarios(
    specs: Sequence[PilotSpec],
    tracks: Sequence[int],
    scenarios: Sequence[str],
    seeds: Sequence[int],
    sim_config: SimConfig | None = None,
    estimator: Callable[[], ObstacleEstimator] | None = None,
    warning: WarningConfig | None = None,
    progress: bool = True,
    max_seconds: float | None = None,
) -> list[ScenarioEvaluation]:
    """Every pilot on every track × scenario × seed (one simulator per track); ``estimator`` makes the warning's estimator."""
    from tqdm import tqdm

    for name in scenarios:
        scenario_info(name)  # an unknown name lists the valid ones
    seeds = check_scenario_seeds(seeds)
    names = unique_names(specs)
    pilots = [s.build() for s in specs]
    for p, n in zip(pilots, names, strict=True):
        p.name = n
    out = [ScenarioEvaluation(n, []) for n in names]
    bar = tqdm(
        total=len(tracks) * len(scenarios) * len(seeds) * len(specs), unit="run", desc="scenarios", disable=not progress, leave=False
    )
    try:
        for t in tracks:
            sim = Simulator(t, sim_config)
            for name in scenarios:
                for seed in seeds:
                    for spec, p, ev in zip(specs, pilots, out, strict=True):
                        run, res = run_scenario(
                            sim,
                            p,
                            name,
                            seed,
                            spec.options.speed_mph * MPH_TO_MPS,
                            estimator() if estimator else None,
                            warning,
                            max_seconds=max_seconds,
                        )
                        ev.runs.append(run)
                        ev.drives.append(res)
                        bar.update(1)
    finally:
        bar.close()
    return out


def format_or_dash(x: float | None, spec: str = ".2f") -> str:
    """``x`` formatted, or "-" for a figure that does not exist (None, NaN, inf)."""
    return "-" if x is None or (isinstance(x, float) and (math.isnan(x) or math.isinf(x))) else format(x, spec)


def agv_table(evals: Sequence[ScenarioEvaluation]) -> str:
    """Per pilot and scenario: route completion, driving score, collisions per km by kind, stops, return (and the passes
    back within :data:`RETURN_TARGET_S`), the safety driver's interventions (``interv.``: the car strayed more than 4 m
    from its lane's center or left the road; a pass it ended is not back), warnings."""
    width = max([14] + [len(e.pilot) for e in evals])
    head = (
        f"{'scenario':>13s} {'pilot':>{width}s} {'runs':>4s} {'RC %':>6s} {'DS':>6s} {'coll.':>5s} {'coll/km by kind':>22s} "
        f"{'stops ok/unn.':>13s} {'clear m':>7s} {'back s med/max':>14s} {'back m med/max':>14s} {'back<=5s':>8s} "
        f"{'interv.':>8s} {'lead s med/min':>14s} {'missed':>6s} {'FW/km':>5s}"
    )
    lines = [head, "-" * len(head)]
    scen = sorted({r.scenario for e in evals for r in e.runs}) + ["all"]
    for name in scen:
        for e in evals:
            runs = [r for r in e.runs if name in ("all", r.scenario)]
            if not runs:
                continue
            o = ScenarioEvaluation(e.pilot, runs).overall()
            per_km = ", ".join(f"{k} {x:.2f}" for k, x in o["collisions_per_km"].items()) or "0"  # type: ignore[union-attr]
            f = format_or_dash
            lines.append(
                f"{name:>13s} {e.pilot:>{width}s} {o['runs']:4d} {o['route_completion_pct']:6.1f} {o['driving_score']:6.1f} "
                f"{o['collisions']:5d} {per_km:>22s} {o['correct_stops']:6d}/{o['unnecessary_stops']:<6d} {f(o['min_clearance_m']):>7s} "
                f"{f(o['return_time_median_s'], '.1f') + '/' + f(o['return_time_max_s'], '.1f'):>14s} "
                f"{f(o['return_distance_median_m'], '.1f') + '/' + f(o['return_distance_max_m'], '.1f'):>14s} "
                f"{str(o['passes_back_within_5s']) + '/' + str(o['passes']):>8s} {o['interventions']:8d} "
                f"{f(o['lead_time_median_s']) + '/' + f(o['lead_time_min_s']):>14s} {o['missed']:6d} {o['false_warnings_per_km']:5.2f}"
            )
        if name != scen[-1]:
            lines.append("")
    return "\n".join(lines)


def json_clean(x: object) -> object:
    """Figures as strict JSON: a missing figure (NaN, inf) becomes null, in dicts and lists too."""
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {k: json_clean(y) for k, y in x.items()}
    if isinstance(x, list):
        return [json_clean(y) for y in x]
    return x


def write_agv_json(evals: Sequence[ScenarioEvaluation], path: str | os.PathLike[str]) -> None:
    doc = {
        "pilots": [{"pilot": e.pilot, "overall": json_clean(e.overall()), "runs": [json_clean(r.summary()) for r in e.runs]} for e in evals]
    }
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, json.dumps(doc, indent=2))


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
