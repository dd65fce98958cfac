import numpy as np
import pytest

from drivelab.driving import BasePart, ExpertLabelPart, ExpertPilot, InterventionRule, drive
from drivelab.sim.simulator import SimConfig, Simulator
from drivelab.sim.world import WorldConfig
from drivelab.types import Controls, Observation

FAST = SimConfig(world=WorldConfig(scenery=False))


class CenterPilot:
    """Drives straight, slowly, and keeps what it was shown."""

    name, cameras = "straight", ("center",)

    def __init__(self):
        self.seen: list[Observation] = []

    def reset(self):
        self.seen = []

    def act(self, obs):
        self.seen.append(obs)
        return Controls(throttle=0.3 if obs.speed_mps < 3 else 0.0, steering=0.0)


class Watcher(BasePart):
    def __init__(self):
        self.steps = []

    def cameras(self, index, time_s):
        return ("center", "left") if index % 2 == 0 else ()

    def on_step(self, step):
        self.steps.append(step)


def test_each_needed_camera_is_rendered_once_per_step_and_shared(monkeypatch):
    sim = Simulator(2, FAST)
    calls = []
    render = sim.render
    monkeypatch.setattr(sim, "render", lambda names=None: calls.append(tuple(names)) or render(names))
    pilot, watcher = CenterPilot(), Watcher()
    res = drive(sim, pilot, laps=None, max_seconds=0.5, parts=[watcher], progress=False)
    assert len(calls) == res.steps == 15
    assert calls[0] == ("center", "left") and calls[1] == ("center",)  # the union, once
    for obs, step in zip(pilot.seen, watcher.steps, strict=True):
        assert step.observation is obs  # the part sees the very frames the pilot saw
    assert set(watcher.steps[0].observation.frames) == {"center", "left"}
    assert watcher.steps[0].observation.frame("center").shape == (160, 320, 3)
    with pytest.raises(KeyError, match="has no 'right' camera frame; it has"):
        watcher.steps[1].observation.frame("right")


def test_the_expert_label_is_a_part_and_the_expert_keeps_its_own():
    sim = Simulator(2, FAST)
    labels = Watcher()
    drive(sim, CenterPilot(), laps=None, max_seconds=0.5, parts=[ExpertLabelPart(), labels], progress=False)
    assert all(s.label is not None for s in labels.steps)
    # the straight pilot drifts in a bend; the expert's label corrects while the command stays 0
    assert any(abs(s.label.steering) > 1e-3 for s in labels.steps) and all(s.controls.steering == 0 for s in labels.steps)
    own = Watcher()
    drive(sim, ExpertPilot(), laps=None, max_seconds=0.5, parts=[ExpertLabelPart(), own], progress=False)
    assert all(s.label is not None for s in own.steps)
    assert own.steps[5].label == own.steps[5].controls  # without noise the expert's label is its command


def test_a_pilot_that_needs_ground_truth_says_so_over_a_socket():
    obs = Observation(frames={"center": np.zeros((160, 320, 3), np.uint8)}, speed_mps=3.0, time_s=0.0)
    with pytest.raises(ValueError, match="the expert drives from the simulator's ground truth"):
        ExpertPilot().act(obs)


def test_interventions_recenter_and_count_once_per_excursion():
    class Drifter(CenterPilot):
        def act(self, obs):
            return Controls(throttle=0.3 if obs.speed_mps < 4 else 0.0, steering=0.04)

    sim = Simulator(10003, FAST)
    res = drive(sim, Drifter(), laps=None, max_seconds=30.0, intervention=InterventionRule(), progress=False)
    assert res.interventions >= 2
    assert res.max_abs_offset_m < 1.0 + 0.2  # put back on the lane center each time it passes 1 m
    assert res.autonomy_pct == pytest.approx(max(0.0, 100 * (1 - res.interventions * 6.0 / res.elapsed_s)))


def test_controls_are_checked():
    with pytest.raises(ValueError, match="Controls.steering must be a finite number"):
        Controls(throttle=0.0, steering=float("nan"))


def test_a_collision_is_one_intervention_and_the_car_is_put_down_past_the_obstacle():
    from drivelab.sim.scenario import Obstacle, Scenario

    sim = Simulator(10000, FAST)
    box = Scenario("one box", (Obstacle("box", s_m=40.0, lateral_m=sim.track.lane_offset_m),))
    res = drive(sim, ExpertPilot(), laps=None, max_seconds=25.0, intervention=InterventionRule(), scenario=box, progress=False)
    assert res.interventions == 1  # not one per step while the car is inside the box
    assert res.collision_steps <= 1 and res.autonomy_pct > 70
    assert sim.ground_truth.s_m > 45.0  # it drove on beyond the box


class _Still(CenterPilot):
    def act(self, obs):
        return Controls(throttle=0.0, steering=0.0, brake=1.0)


def test_a_car_that_never_moves_is_stalled_once_per_window():
    sim = Simulator(10003, FAST)
    res = drive(sim, _Still(), laps=None, max_seconds=35.0, intervention=InterventionRule(), progress=False)
    assert res.stalls == res.interventions == 3  # at 10, 20 and 30 s
    assert res.autonomy_pct == pytest.approx(100 * (1 - 3 * 6.0 / 35.0), abs=0.1)
    assert res.clean_laps == 0
    off = drive(sim, _Still(), laps=None, max_seconds=35.0, intervention=InterventionRule(stall_s=None), progress=False)
    assert off.interventions == 0 and off.autonomy_pct == 100.0


def test_driving_the_lane_slowly_is_not_a_stall():
    class Crawler(CenterPilot):  # about 0.3 m/s: slow, but it gets somewhere
        def act(self, obs):
            return Controls(throttle=0.1 if obs.speed_mps < 0.3 else 0.0, steering=0.0, brake=0.0 if obs.speed_mps < 0.4 else 0.3)

    sim = Simulator(10003, FAST)
    res = drive(sim, Crawler(), laps=None, max_seconds=25.0, intervention=InterventionRule(), progress=False)
    assert res.stalls == 0 and sim.ground_truth.progress_m > 5.0


def test_waiting_before_an_obstacle_in_the_path_is_not_a_stall():
    from drivelab.sim.scenario import Obstacle, Scenario

    sim = Simulator(10000, FAST)
    box = Scenario("one box", (Obstacle("box", s_m=15.0, lateral_m=sim.track.lane_offset_m),))
    res = drive(sim, _Still(), laps=None, max_seconds=25.0, intervention=InterventionRule(), scenario=box, progress=False)
    assert res.interventions == 0
    far = Scenario("far box", (Obstacle("box", s_m=80.0, lateral_m=sim.track.lane_offset_m),))
    res = drive(sim, _Still(), laps=None, max_seconds=25.0, intervention=InterventionRule(), scenario=far, progress=False)
    assert res.stalls == 2  # 80 m ahead is no reason to stand still
