"""Scenario metrics and one scenario drive.

:class:`ScenarioMetricsPart` watches a drive: collisions counted once per
obstacle, stops (correct when the scenario asks for one and an obstacle blocks the lane ahead,
unnecessary otherwise), the smallest lateral clearance while beside an obstacle, and the
time and distance until the car is back within 0.3 m of its lane center after each pass.
:func:`driving_score` is CARLA's: route completion × Π p_j^(n_j). :func:`run_scenario` drives
one pilot over one scenario's route with the metrics and the warning (:mod:`drivelab.driving.warning`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field

import numpy as np

from drivelab.driving.interventions import InterventionRule
from drivelab.driving.loop import BasePart, DriveResult, Step, drive
from drivelab.driving.results import Evaluation
from drivelab.driving.warning import ObstacleEstimator, WarningConfig, WarningPart
from drivelab.sim.avoidance import ObstacleAhead, body_gap_m, footprint_half, obstacles_ahead
from drivelab.sim.scenario import SCENARIO_INFO, ScenarioConfig
from drivelab.sim.simulator import GroundTruth, Simulator
from drivelab.types import Pilot

#: CARLA leaderboard infraction coefficients (docs/agv reference): collisions by the kind of object hit
COLLISION_PENALTY: dict[str, float] = {"stopped_car": 0.60, "parked_car": 0.60, "cone": 0.65, "box": 0.65}
STATIC_COLLISION_PENALTY = 0.65  #: any other object (layout)
RETURN_BAND_M = 0.3  #: "back in the lane": within this of the lane center
RETURN_TARGET_S = 5.0  #: the issue's target: back within RETURN_BAND_M this soon after each pass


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
    limit = route_time_limit_s(route, speed_mps, [o.speed_mps for o in sc.obstacles])
    limit = min(limit, max_seconds) if max_seconds else limit  # a cap (a quick look), never more than the route's own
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
