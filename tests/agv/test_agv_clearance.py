"""The clearance beside an obstacle is the gap between the two bodies, as the collision test sees them."""

from __future__ import annotations

import math

import numpy as np
import pytest

from drivelab.driving.loop import Step
from drivelab.driving.scenario_metrics import ScenarioMetricsPart
from drivelab.sim.avoidance import body_gap_m, footprint_half
from drivelab.sim.scenario import Obstacle, Scenario
from drivelab.sim.simulator import SimConfig, Simulator, rects_gap_m
from drivelab.sim.world import WorldConfig
from drivelab.types import Controls, Observation


def test_the_gap_between_two_rectangles() -> None:
    car = ((0.0, 0.0), 0.0, 2.0, 1.0)
    assert rects_gap_m(*car, np.array([5.0, 0.0]), 0.0, 0.5, 0.5) == pytest.approx(2.5)  # face to face
    assert rects_gap_m(*car, np.array([4.0, 4.0]), 0.0, 0.5, 0.5) == pytest.approx(math.hypot(1.5, 2.5))  # corner to corner
    assert rects_gap_m(*car, np.array([0.0, 3.0]), math.pi / 4, 0.5, 0.5) == pytest.approx(2.0 - math.sqrt(0.5))  # a corner to a face
    assert rects_gap_m((0.0, 0.0), math.pi / 2, 2.0, 1.0, np.array([0.0, 2.6]), 0.0, 0.5, 0.5) == pytest.approx(0.1)  # turned
    assert rects_gap_m(*car, np.array([2.4, 0.0]), 0.3, 0.5, 0.5) == 0.0  # overlapping
    a = rects_gap_m((1.0, 2.0), 0.4, 2.0, 0.9, np.array([3.0, 4.5]), -0.7, 0.6, 0.3)
    assert a == pytest.approx(rects_gap_m((3.0, 4.5), -0.7, 0.6, 0.3, np.array([1.0, 2.0]), 0.4, 2.0, 0.9)) and a > 0


@pytest.fixture(scope="module")
def sim() -> Simulator:
    return Simulator(10007, SimConfig(world=WorldConfig(scenery=False)))


def test_the_body_gap_reaches_zero_where_the_simulator_counts_a_collision(sim: Simulator) -> None:
    cone = Obstacle("cone", 60.0, sim.track.lane_offset_m)  # in the middle of the car's lane
    sim.set_scenario(Scenario("one cone", (cone,)))
    for heading in (0.0, 0.45):  # straight, and turned back toward the lane as after a pass
        gaps = []
        for lat in np.linspace(3.5, 0.0, 36):  # from the other lane across onto the cone
            gt = sim.reset(s_m=60.0, lateral_offset_m=float(lat), heading_offset_rad=-heading)
            gap = body_gap_m(sim.track, cone, gt, sim.config.vehicle)
            assert (gap == 0.0) == gt.collision, (heading, lat, gap)
            gaps.append(gap)
        assert gaps[0] > 1.0 and gaps[-1] == 0.0 and all(b <= a + 1e-9 for a, b in zip(gaps, gaps[1:], strict=False))


def test_a_scenario_given_its_obstacles_for_a_name_is_refused() -> None:
    cone = Obstacle("cone", 60.0, -1.85)
    with pytest.raises(TypeError, match="Scenario.name must be a str, got tuple"):
        Scenario((cone,))  # type: ignore[arg-type]
    with pytest.raises(TypeError, match="Scenario.obstacles must be a tuple of Obstacle"):
        Scenario("cones", ("cone",))  # type: ignore[arg-type]
    assert Scenario("one cone", [cone]).obstacles == (cone,)  # a list is taken as the tuple it means


def test_the_metric_takes_the_body_gap_of_a_car_turned_back_past_a_cone(sim: Simulator) -> None:
    cone = Obstacle("cone", 60.0, sim.track.lane_offset_m)
    sim.set_scenario(Scenario("one cone", (cone,)))
    heading = math.radians(26)  # as the camera pilot came back past a taper of cones (held-out 10034)
    gt = sim.reset(s_m=60.0, lateral_offset_m=1.9, heading_offset_rad=-heading)
    car = sim.config.vehicle
    cone_half_w = footprint_half(cone)[1]
    lateral_estimate = 1.9 - cone_half_w - (math.sin(heading) * car.length_m / 2 + math.cos(heading) * car.width_m / 2)
    assert not gt.collision and lateral_estimate < 0.0  # what the metric read before: into the cone, with no collision
    metrics = ScenarioMetricsPart()
    metrics.start(sim)
    metrics.on_step(Step(0, sim, Observation({}, gt.speed_mps, gt.time_s, ground_truth=gt), Controls(0.0, 0.0), None))
    assert metrics.min_clearance_m == pytest.approx(body_gap_m(sim.track, cone, gt, car)) and metrics.min_clearance_m > 0.0
