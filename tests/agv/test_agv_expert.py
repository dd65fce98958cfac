"""The avoiding expert (ground truth): passes with clearance and comes back, stops before a blocked road, follows."""

from __future__ import annotations

import pytest

from drivelab.driving import ExpertPilot, drive
from drivelab.driving.pilots import AvoidingExpertPilot, pilot_spec
from drivelab.driving.scenario_metrics import ScenarioMetricsPart, route_time_limit_s, run_scenario
from drivelab.driving.warning import WarningConfig
from drivelab.sim.avoidance import nearest_in_path
from drivelab.sim.expert import ExpertConfig
from drivelab.sim.scenario import Obstacle, Scenario
from drivelab.sim.simulator import SimConfig, Simulator
from drivelab.sim.world import WorldConfig
from drivelab.types import MPH_TO_MPS

CFG = SimConfig(world=WorldConfig(scenery=False))
V = 9.0 * MPH_TO_MPS


@pytest.fixture(scope="module")
def sim() -> Simulator:
    return Simulator(10007, CFG)


def _pilot() -> AvoidingExpertPilot:
    return AvoidingExpertPilot(ExpertConfig(speed_mph=9.0))


@pytest.mark.parametrize("name,seed", [("lane_box", 4), ("stopped_car", 5), ("lane_cones", 6)])
def test_the_expert_passes_with_the_clearance_and_comes_back_to_the_lane(sim: Simulator, name: str, seed: int) -> None:
    run, res = run_scenario(sim, _pilot(), name, seed, V)
    assert run.collisions == {} and res.off_road_steps == 0
    assert run.min_clearance_m >= 0.5
    assert res.max_abs_offset_m > 1.0  # it did leave its lane to pass
    assert len(run.returns) >= 1 and all(r.time_s <= 5.0 for r in run.returns)
    assert abs(res.offsets_m[-1]) < 0.3 and run.route_completion_pct == 100.0 and run.driving_score == 100.0
    assert run.route_m <= run.progress_m < run.route_m + 1.0  # the run ends at the route's end, as a CARLA route does


def test_a_blocked_road_ends_in_a_stop_before_contact_and_before_the_protective_field(sim: Simulator) -> None:
    lane = sim.track.lane_offset_m
    sc = Scenario("wall", (Obstacle("stopped_car", 90.0, lane), Obstacle("stopped_car", 90.0, -lane)), route_m=75.0)
    pilot = _pilot()
    metrics = ScenarioMetricsPart()
    res = drive(sim, pilot, laps=None, max_seconds=45.0, parts=[metrics], scenario=sc, progress=False)
    gt = sim.ground_truth
    ahead = nearest_in_path(sim.track, sim.scenario, gt)
    assert res.collision_steps == 0 and gt.speed_mps < 0.05
    assert ahead is not None and WarningConfig().protective_field_m(0.0) < ahead.distance_m < 6.0
    assert metrics.correct_stops == 1 and metrics.unnecessary_stops == 0


def test_the_expert_follows_a_slower_vehicle_at_a_gap(sim: Simulator) -> None:
    run, res = run_scenario(sim, _pilot(), "slow_vehicle", 3, V)
    assert run.collisions == {} and run.route_completion_pct == 100.0
    lead = sim.scenario.obstacles[0].speed_mps
    assert res.mean_speed_mph * MPH_TO_MPS < V and abs(sim.ground_truth.speed_mps - lead) < 0.3


def test_without_obstacles_the_avoiding_expert_drives_exactly_as_the_expert() -> None:
    a = drive(Simulator(10001, CFG), ExpertPilot(ExpertConfig(speed_mph=9.0)), laps=None, max_seconds=30.0, progress=False)
    b = drive(Simulator(10001, CFG), _pilot(), laps=None, max_seconds=30.0, progress=False)
    assert (a.trajectory_xy == b.trajectory_xy).all() and (a.offsets_m == b.offsets_m).all()
    assert pilot_spec("expert-avoid").build().name == "expert-avoid"


def test_a_collision_is_counted_once_per_obstacle(sim: Simulator) -> None:
    lane = sim.track.lane_offset_m
    sc = Scenario("two boxes", (Obstacle("box", 40.0, lane), Obstacle("box", 70.0, lane + 0.2)), route_m=100.0)
    metrics = ScenarioMetricsPart()
    res = drive(sim, ExpertPilot(ExpertConfig(speed_mph=9.0)), laps=None, max_seconds=30.0, parts=[metrics], scenario=sc, progress=False)
    assert res.collision_steps > 10  # the plain expert drives through both, for many steps each
    assert metrics.hits == {0: "box", 1: "box"}


def test_a_start_just_behind_s0_does_not_read_as_past_the_stop() -> None:
    # track 10024's start projects to s = L - 0.0x: the planned stop 104 m ahead must not look already passed
    sim = Simulator(10024, CFG)
    run, res = run_scenario(sim, _pilot(), "road_blocked", 7, V)
    assert run.correct_stops == 1 and run.collisions == {} and run.route_completion_pct == 100.0
    # a stop scenario's route ends before the obstacles: its run goes on past it, so the stop and the wait are seen
    assert run.progress_m > run.route_m + 3.0 and res.elapsed_s >= route_time_limit_s(run.route_m, V) - 0.1


class _OutOfTheOtherLane:
    """The avoiding expert until ``from_s_m``, then steering on out of the other lane, toward the road's edge."""

    name, cameras = "off-road", ("center",)

    def __init__(self, from_s_m: float) -> None:
        self.expert, self.from_s_m = _pilot(), from_s_m

    def reset(self) -> None:
        self.expert.reset()

    def act(self, obs):  # noqa: ANN001, ANN201
        c = self.expert.act(obs)
        if obs.ground_truth.s_m > self.from_s_m:
            return type(c)(throttle=c.throttle, steering=-0.6, brake=0.0)  # left: away from the lane
        return c


@pytest.mark.parametrize("from_s_m", [46.0, 34.0], ids=["after-the-box", "beside-it"])
def test_a_pass_the_safety_driver_ends_is_no_return(sim: Simulator, from_s_m: float) -> None:
    from drivelab.driving.scenario_metrics import SCENARIO_RULE, ScenarioEvaluation, ScenarioRun

    lane = sim.track.lane_offset_m
    sc = Scenario("one box", (Obstacle("box", 40.0, lane),), route_m=90.0)
    metrics = ScenarioMetricsPart()
    res = drive(sim, _OutOfTheOtherLane(from_s_m), laps=None, max_seconds=25.0, parts=[metrics], scenario=sc,
                intervention=SCENARIO_RULE, progress=False)  # fmt: skip
    assert res.interventions >= 1  # put back on its lane center (beside the box: just past it), but not by itself
    assert len(metrics.returns) == 1 and metrics.returns[0].intervened and metrics.returns[0].time_s == float("inf")
    run = ScenarioRun("p", 0, "x", 0, 90.0, 90.0, {}, 0, 0, 1.0, metrics.returns, [], 0, 0, 90.0, 0, res.interventions)
    o = ScenarioEvaluation("p", [run]).overall()
    assert o["passes"] == 1 and o["passes_back_within_5s"] == 0 and o["passes_intervened"] == 1
    assert o["interventions"] == res.interventions
