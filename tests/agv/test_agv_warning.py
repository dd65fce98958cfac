"""The two-stage warning: before the protective field for an obstacle dead ahead, not for one on the shoulder."""

from __future__ import annotations

import math

import pytest

from drivelab.driving import drive
from drivelab.driving.pilots import AvoidingExpertPilot, ExpertPilot
from drivelab.driving.scenario_metrics import driving_score, run_scenario
from drivelab.driving.warning import GroundTruthEstimator, ObstacleEstimate, WarningConfig, WarningLogic, WarningPart
from drivelab.sim.avoidance import nearest_in_path, obstacle_groups
from drivelab.sim.expert import ExpertConfig
from drivelab.sim.scenario import Obstacle, Scenario
from drivelab.sim.simulator import SimConfig, Simulator
from drivelab.sim.world import WorldConfig
from drivelab.types import MPH_TO_MPS, Controls

CFG = SimConfig(world=WorldConfig(scenery=False))


def test_fields_grow_with_speed_and_the_warning_comes_before_the_stop() -> None:
    cfg = WarningConfig()
    assert cfg.protective_field_m(0.0) == pytest.approx(cfg.protective_margin_m)
    assert cfg.protective_field_m(8.0) > cfg.protective_field_m(4.0) > cfg.protective_field_m(0.0)
    assert cfg.warning_field_m(4.0) > cfg.protective_field_m(4.0)
    logic, v, dt = WarningLogic(cfg), 4.0, 1 / 30
    states, d, t = [], 30.0, 0.0
    while d > 0.5:
        states.append((d, logic.update(ObstacleEstimate(True, d), v, t)))
        d, t = d - v * dt, t + dt
    first_warn = next(x for x, s in states if s == "warning")
    first_stop = next(x for x, s in states if s == "stop")
    # the time to collision (2.4 s) or the warning field, whichever reaches farther: at 4 m/s the field (2.6 s)
    assert first_warn == pytest.approx(max(cfg.ttc_warn_s * v, cfg.warning_field_m(v)), abs=v * dt + 1e-6)
    slow = WarningLogic(WarningConfig(warning_field_s=0.0))
    d = 30.0
    while slow.update(ObstacleEstimate(True, d), v, t) == "clear":
        d, t = d - v * dt, t + dt
    assert d / v == pytest.approx(cfg.ttc_warn_s, abs=0.05)  # a field short of 2.4 s: the time to collision triggers
    assert first_stop == pytest.approx(cfg.protective_field_m(v), abs=v * dt + 1e-6)
    assert first_warn > first_stop
    assert WarningLogic(cfg).update(ObstacleEstimate(False), v, 0.0) == "clear"


def _warned(sim: Simulator, obstacle: Obstacle) -> WarningPart:
    part = WarningPart(GroundTruthEstimator())
    pilot = AvoidingExpertPilot(ExpertConfig(speed_mph=9.0))
    drive(sim, pilot, laps=None, max_seconds=25.0, parts=[part], scenario=Scenario("one", (obstacle,), route_m=90.0), progress=False)
    return part


def test_an_obstacle_dead_ahead_is_warned_before_the_protective_field_and_one_on_the_shoulder_is_not() -> None:
    sim = Simulator(10008, CFG)
    lane, half = sim.track.lane_offset_m, sim.track.road_half_width_m
    ahead = _warned(sim, Obstacle("box", 60.0, lane))
    assert ahead.missed == [] and ahead.false_warnings == 0
    assert ahead.lead_s[0] >= 2.1
    first = ahead.events[0]
    assert first.state == "warning" and first.distance_m > WarningConfig().protective_field_m(9.0 * MPH_TO_MPS)
    side = _warned(sim, Obstacle("box", 60.0, -half - 1.0))
    assert side.events == [] and side.lead_s == {} and side.false_warnings == 0


class _BlindUpClose(GroundTruthEstimator):
    """Ground truth, but blind within 0.5 m (a camera on an obstacle it is touching sees nothing of it)."""

    def estimate(self, observation):  # noqa: ANN001, ANN201
        e = super().estimate(observation)
        return ObstacleEstimate(False) if e.in_path and e.distance_m < 0.5 else e


class _Blind(GroundTruthEstimator):
    def estimate(self, observation):  # noqa: ANN001, ANN201
        return ObstacleEstimate(False)


def test_a_box_hidden_behind_the_one_hit_is_part_of_its_hazard_and_a_later_one_never_warned_is_missed() -> None:
    sim = Simulator(10008, CFG)
    lane = sim.track.lane_offset_m
    # box 1 stands 0.3 m behind box 0 (nearest only once the bumper is on box 0): one hazard; box 2 is 40 m on
    sc = Scenario("hidden", (Obstacle("box", 60.0, lane), Obstacle("box", 60.3, lane), Obstacle("box", 100.0, lane)), route_m=120.0)
    assert obstacle_groups(sc, sim.track.length_m) == (0, 0, 2)
    part = WarningPart(_BlindUpClose())
    drive(sim, ExpertPilot(ExpertConfig(speed_mph=9.0)), laps=None, max_seconds=35.0, parts=[part], scenario=sc, progress=False)
    assert part.due == {0, 2} and part.missed == [] and set(part.lead_s) == {0, 2}
    blind = WarningPart(_Blind())  # never warns: both hazards are missed
    drive(sim, ExpertPilot(ExpertConfig(speed_mph=9.0)), laps=None, max_seconds=35.0, parts=[blind], scenario=sc, progress=False)
    assert blind.missed == [0, 2] and blind.lead_s == {}


class _LosesTheCones(GroundTruthEstimator):
    """Ground truth, but blind to the obstacles ``hidden`` (a camera that loses a taper's later cones once it is close)."""

    def __init__(self, sim: Simulator, hidden: tuple[int, ...] = (1, 2, 3)) -> None:
        super().__init__()
        self.sim, self.hidden = sim, hidden

    def estimate(self, observation):  # noqa: ANN001, ANN201
        sim = self.sim
        truth = nearest_in_path(sim.track, sim.scenario, sim.ground_truth, sim.config.vehicle)
        return ObstacleEstimate(False) if truth is not None and truth.index in self.hidden else super().estimate(observation)


def test_a_group_of_cones_is_warned_once_and_a_later_group_by_its_own_warning() -> None:
    sim = Simulator(10008, CFG)
    lane = sim.track.lane_offset_m
    taper = tuple(Obstacle("cone", 60.0 + 3.0 * i, lane + 0.2 * i) for i in range(4))
    sc = Scenario("taper", (*taper, Obstacle("box", 110.0, lane)), route_m=130.0)
    part = WarningPart(_LosesTheCones(sim))
    drive(sim, ExpertPilot(ExpertConfig(speed_mph=9.0)), laps=None, max_seconds=40.0, parts=[part], scenario=sc, progress=False)
    # the warning lapsed over cones 1-3, but the group was warned 2.1 s ahead: one hazard, one lead time
    assert set(part.lead_s) == {0, 4} and part.due == {0, 4} and part.missed == []
    assert min(part.lead_s.values()) >= 2.1
    # a warning held from the first box on (hold_s: never lapses) warns of the second only once it is the one ahead,
    # not from the moment the first one's warning came (the boxes stand 45 m apart)
    two = Scenario("two", (Obstacle("box", 40.0, lane), Obstacle("box", 85.0, lane)), route_m=110.0)
    held = WarningPart(GroundTruthEstimator(), WarningConfig(hold_s=1e9))
    pilot = AvoidingExpertPilot(ExpertConfig(speed_mph=9.0))
    drive(sim, pilot, laps=None, max_seconds=35.0, parts=[held], scenario=two, progress=False)
    v = 9.0 * MPH_TO_MPS
    assert set(held.lead_s) == {0, 1} and held.lead_s[0] >= 2.1
    assert held.lead_s[1] <= held.false_m / v + 0.5  # the ground truth names a box in the path from 30 m on
    # ... as long as the camera sees it: a warning held on while it sees nothing there warns of nothing
    blind_to_the_second = WarningPart(_LosesTheCones(sim, hidden=(1,)), WarningConfig(hold_s=1e9))
    drive(sim, pilot, laps=None, max_seconds=35.0, parts=[blind_to_the_second], scenario=two, progress=False)
    assert set(blind_to_the_second.lead_s) == {0} and blind_to_the_second.missed == [1]


def test_a_taper_that_begins_outside_the_path_is_one_hazard_named_by_its_first_cone() -> None:
    sim = Simulator(10008, CFG)
    lane = sim.track.lane_offset_m
    out = math.copysign(1.0, lane)  # toward the car's shoulder
    # from beside the road into the car's lane: cone 0 is never in the path, the hazard is still the whole taper
    taper = tuple(Obstacle("cone", 60.0 + 3.0 * i, lane + out * (2.4 - 0.8 * i)) for i in range(4))
    sc = Scenario("taper from the shoulder", taper, route_m=90.0)
    assert obstacle_groups(sc, sim.track.length_m) == (0, 0, 0, 0)
    part = WarningPart(GroundTruthEstimator())
    drive(sim, ExpertPilot(ExpertConfig(speed_mph=9.0)), laps=None, max_seconds=25.0, parts=[part], scenario=sc, progress=False)
    first_in_path = min(e.obstacle for e in part.events if e.obstacle >= 0)
    assert first_in_path > 0  # the warning came for a later cone ...
    assert part.due == {0} and set(part.lead_s) == {0} and part.missed == []  # ... and scored the taper, once
    assert part.lead_s[0] >= 2.1 and part.false_warnings == 0


def test_the_time_to_collision_with_a_slower_vehicle_is_its_distance_over_the_closing_speed() -> None:
    sim = Simulator(10008, CFG)
    slower = Obstacle("stopped_car", 50.0, sim.track.lane_offset_m, speed_mps=2.0)
    part = WarningPart(GroundTruthEstimator())
    drive(sim, ExpertPilot(ExpertConfig(speed_mph=9.0)), laps=None, max_seconds=20.0, parts=[part], progress=False,
          scenario=Scenario("slower", (slower,), route_m=200.0))  # fmt: skip
    first = part.events[0]
    v = 9.0 * MPH_TO_MPS  # the expert's cruise: it closes at v - 2 m/s, not at v
    assert first.ttc_s == pytest.approx(first.distance_m / (v - 2.0), rel=0.1)
    assert first.ttc_s > 1.5 * first.distance_m / v
    assert part.lead_s[0] == pytest.approx(first.ttc_s) and part.due == set()  # a moving vehicle is no standing hazard


class _BlindWhileMoving(GroundTruthEstimator):
    """Ground truth, but only once the car stands (a camera that sees the box too late)."""

    def __init__(self, sim: Simulator) -> None:
        super().__init__()
        self.sim = sim

    def estimate(self, observation):  # noqa: ANN001, ANN201
        return super().estimate(observation) if self.sim.ground_truth.speed_mps < 0.05 else ObstacleEstimate(False)


class _BrakesLate(ExpertPilot):
    """The plain expert, braking hard once its bumper is 2 m from anything in its path."""

    def act(self, observation):  # noqa: ANN001, ANN201
        controls = super().act(observation)
        truth = nearest_in_path(observation.track, observation.scenario, observation.ground_truth)
        return Controls(0.0, controls.steering, 1.0) if truth is not None and truth.distance_m < 2.0 else controls


def test_a_warning_that_comes_only_once_the_car_stands_is_scored_at_the_ttc_the_approach_fell_to() -> None:
    sim = Simulator(10008, CFG)
    box = Scenario("box", (Obstacle("box", 60.0, sim.track.lane_offset_m),), route_m=90.0)
    late = WarningPart(_BlindWhileMoving(sim))
    drive(sim, _BrakesLate(ExpertConfig(speed_mph=9.0)), laps=None, max_seconds=25.0, parts=[late], scenario=box, progress=False)
    # standing within the warning field of a standing car, it warns: the TTC then is inf, but the approach fell below 1 s
    assert sim.ground_truth.speed_mps < 0.05 and late.due == {0} and late.events
    assert set(late.lead_s) == {0} and 0.0 <= late.lead_s[0] < 1.0
    on_time = WarningPart(GroundTruthEstimator())
    drive(sim, _BrakesLate(ExpertConfig(speed_mph=9.0)), laps=None, max_seconds=25.0, parts=[on_time], scenario=box, progress=False)
    assert on_time.lead_s[0] >= 2.1


def test_warning_metrics_over_a_scenario_run() -> None:
    sim = Simulator(10009, CFG)
    run, _ = run_scenario(sim, AvoidingExpertPilot(ExpertConfig(speed_mph=9.0)), "lane_blocked", 8, 9.0 * MPH_TO_MPS)
    assert run.missed == 0 and run.lead_times_s and min(run.lead_times_s) >= 2.1
    quiet, _ = run_scenario(sim, AvoidingExpertPilot(ExpertConfig(speed_mph=9.0)), "shoulder", 8, 9.0 * MPH_TO_MPS)
    assert quiet.false_warnings == 0 and quiet.lead_times_s == [] and quiet.unnecessary_stops == 0


def test_the_driving_score_multiplies_completion_by_the_carla_penalties() -> None:
    assert driving_score(100.0, {}) == 100.0
    assert driving_score(80.0, {"stopped_car": 1, "cone": 2}) == pytest.approx(80.0 * 0.60 * 0.65**2)
