"""The camera-only avoiding pilot: its speed policy, that it never reads ground truth, its folder, and a tiny training run."""

from __future__ import annotations

import csv
import json
import math
from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pytest

from drivelab.agv.pilot import (
    PILOT_CARD,
    Arbitration,
    ArbitrationConfig,
    CameraAvoidingPilot,
    PilotCard,
    SpeedPolicy,
    SpeedPolicyConfig,
    write_pilot_card,
)
from drivelab.driving.warning import ObstacleEstimate
from drivelab.errors import ConfigError, FileFormatError, MissingFileError
from drivelab.types import MPH_TO_MPS, Controls, Observation


def test_the_cap_stops_the_car_before_an_obstacle_that_stays_in_the_path() -> None:
    pol = SpeedPolicy(SpeedPolicyConfig(gap_m=3.0), set_mps=4.0)
    pol.track(ObstacleEstimate(True, 30.0), 4.0, 0.0)
    assert pol.controls(4.0, stop=False)[1] == 0.0  # far away: no braking
    pol.track(ObstacleEstimate(True, 5.0), 4.0, 0.1)  # a jump closer is believed at once
    throttle, brake = pol.controls(4.0, stop=False)
    assert throttle == 0.0 and brake > 0.5 and pol.cap_mps < 2.5
    pol.track(ObstacleEstimate(True, 3.0), 0.5, 0.2)
    assert pol.controls(0.5, stop=False) == (0.0, 1.0)  # at the gap: hold the brake


def test_behind_a_moving_car_the_cap_keeps_the_experts_follow_gap() -> None:
    cfg = SpeedPolicyConfig()
    pol = SpeedPolicy(cfg, set_mps=4.0)
    pol.track(ObstacleEstimate(True, 6.0), 1.8, 0.0)
    pol.controls(1.8, stop=False)
    assert pol.cap_mps == pytest.approx(3.0)  # a standing obstacle: 3 m gap, 1 s
    pol.controls(1.8, stop=False, following=True)
    assert pol.cap_mps == pytest.approx(1.0 / 1.5)  # a car: 5 m gap, 1.5 s
    lead = 1.8
    pol.reset()
    pol.track(ObstacleEstimate(True, cfg.follow_gap_m + cfg.follow_time_gap_s * lead), lead, 0.0)
    pol.controls(lead, stop=False, following=True)
    assert pol.cap_mps == pytest.approx(lead)  # the gap that holds at the lead's speed: the expert's 5 m + 1.5 s


def test_while_swerving_round_a_standing_obstacle_the_car_creeps_on_to_the_smaller_pass_gap() -> None:
    pol = SpeedPolicy(SpeedPolicyConfig(gap_m=3.0, pass_gap_m=1.0), set_mps=4.0)
    pol.track(ObstacleEstimate(True, 2.5), 0.0, 0.0)  # read nearer than the gap, as at an angle
    assert pol.controls(0.0, stop=False)[0] == 0.0 and pol.cap_mps == 0.0  # not passing: it stands
    throttle, brake = pol.controls(0.0, stop=False, passing=True)
    assert throttle > 0.0 and brake == 0.0 and 0.5 < pol.cap_mps < 2.0  # passing: it creeps on, so that it can steer
    pol.track(ObstacleEstimate(True, 1.0), 0.5, 0.1)
    assert pol.controls(0.5, stop=False, passing=True) == (0.0, 1.0)  # at the pass gap it stands too
    assert pol.controls(0.0, stop=True, passing=True) == (0.0, 1.0)  # and the protective field always brakes


def test_a_dropped_estimate_is_dead_reckoned_for_hold_s_then_released_and_distances_grow_no_faster_than_a_lead_drives() -> None:
    cfg = SpeedPolicyConfig(hold_s=0.5, max_opening_mps=3.0)
    pol = SpeedPolicy(cfg, set_mps=4.0)
    pol.track(ObstacleEstimate(True, 6.0), 2.0, 0.0)
    assert pol.track(ObstacleEstimate(False), 2.0, 0.25) == pytest.approx(6.0 - 0.5)  # kept, 2 m/s × 0.25 s closer
    assert math.isinf(pol.track(ObstacleEstimate(False), 2.0, 0.8))  # > hold_s without a sighting: released
    pol.reset()
    pol.track(ObstacleEstimate(True, 6.0), 2.0, 0.0)
    assert pol.track(ObstacleEstimate(True, 20.0), 2.0, 0.1) == pytest.approx(6.0 + 0.1 * 3.0)  # a far outlier is not believed


@pytest.mark.parametrize("stand", [True, False])
def test_at_a_cap_of_zero_the_car_stands_with_the_brakes_held_though_the_integral_would_push_it_on(stand: bool) -> None:
    pol = SpeedPolicy(SpeedPolicyConfig(stand_at_zero_cap=stand, reset_integral_standing=False), set_mps=4.0)  # as version 10
    t = 0.0
    for _ in range(200):  # driving below the set speed: the integral grows
        pol.track(ObstacleEstimate(False), 3.5, t)
        pol.controls(3.5, stop=False)
        t += 1 / 30
    assert pol.integral > 100.0
    pol.track(ObstacleEstimate(True, 2.9), 0.05, t)  # then standing at the pass gap
    throttle, brake = pol.controls(0.05, stop=False, passing=True)
    assert pol.cap_mps == 0.0
    if stand:
        assert (throttle, brake) == (0.0, 1.0)
    else:  # before card version 10: 0.45 of throttle, and the car rocked forward into what it stood before
        assert throttle > 0.4 and brake == 0.0


def test_the_speed_integral_does_not_wind_up_while_the_throttle_is_saturated() -> None:
    cfg = SpeedPolicyConfig()
    pol = SpeedPolicy(cfg, set_mps=4.0)
    throttle = [pol.controls(0.0, stop=False)[0] for _ in range(90)]  # 3 s held at a standstill, the set speed asked for
    assert throttle[-1] > 0.95
    err_mph = 4.0 / MPH_TO_MPS
    assert cfg.kp * err_mph + cfg.ki * pol.integral <= 1.0  # without the guard: 90 × 8.9 mph, +1.6 of throttle
    assert pol.controls(4.2, stop=False)[0] < 0.3  # so that, released, the car does not overshoot the set speed


class _FakeSteering:
    card = SimpleNamespace(camera=None)  # trained on an unknown camera (ModelPilot.card.camera)

    def __init__(self, steering: float = 0.25) -> None:
        self.seen: list[Observation] = []
        self.steering = steering

    def reset(self) -> None:
        pass

    def check_rig(self, rig: object) -> None:
        pass

    def act(self, observation: Observation) -> Controls:
        self.seen.append(observation)
        return Controls(throttle=0.3, steering=self.steering, brake=0.0)


class _FakePerception:
    cameras = ("center",)

    def __init__(self, distance_m: float) -> None:
        self.distance_m, self.seen = distance_m, []

    def reset(self) -> None:
        pass

    def estimate(self, observation: Observation) -> ObstacleEstimate:
        self.seen.append(observation)
        return ObstacleEstimate(math.isfinite(self.distance_m), self.distance_m)


class _Forbidden:
    def __getattr__(self, name: str) -> object:
        raise AssertionError(f"the camera pilot read ground truth ({name})")


def _obs(speed: float, t: float) -> Observation:
    return Observation(
        frames={"center": np.zeros((160, 320, 3), np.uint8), "left": np.zeros((160, 320, 3), np.uint8)},
        speed_mps=speed,
        time_s=t,
        ground_truth=_Forbidden(),  # type: ignore[arg-type]
        track=_Forbidden(),  # type: ignore[arg-type]
        scenario=_Forbidden(),  # type: ignore[arg-type]
    )


def test_the_pilot_hands_its_parts_only_the_center_frame_speed_and_time_and_brakes_for_a_near_obstacle() -> None:
    steer, near = _FakeSteering(), _FakePerception(3.2)
    pilot = CameraAvoidingPilot(steer, near, speed_mph=9.0)  # type: ignore[arg-type]
    pilot.reset()
    c = pilot.act(_obs(4.0, 0.0))
    assert c.steering == 0.25 and c.brake > 0.5 and c.throttle == 0.0
    for seen in (*steer.seen, *near.seen):
        assert set(seen.frames) == {"center"} and seen.ground_truth is None and seen.track is None and seen.scenario is None
    clear = CameraAvoidingPilot(_FakeSteering(), _FakePerception(math.inf), speed_mph=9.0)  # type: ignore[arg-type]
    clear.reset()
    c = clear.act(_obs(2.0, 0.0))
    assert c.brake == 0.0 and c.throttle > 0.0  # nothing in the path: the set speed


def _approach(arb: Arbitration, d0: float, closing_mps: float, v: float, seconds: float, t0: float = 0.0, dt: float = 0.05) -> list:
    """Sightings of an obstacle d0 ahead closing at closing_mps for ``seconds``, then none: [(t, weight, passing)]."""
    out, t = [], t0
    while t < t0 + seconds + 8.0:
        d = d0 - closing_mps * (t - t0)
        est = ObstacleEstimate(True, d) if t <= t0 + seconds + 1e-9 else ObstacleEstimate(False)
        out.append((round(t, 2), arb.update(est, v, t), arb.passing))
        t += dt
    return out


def test_a_standing_obstacle_engages_the_avoiding_network_until_it_is_dead_reckoned_behind_the_car() -> None:
    cfg = ArbitrationConfig(avoid_from_m=20.0, judge_s=1.0, pass_length_m=9.0, blend_s=0.5)
    v = 4.0
    far = Arbitration(cfg)  # farther than avoid_from_m: nothing to judge
    assert all(w == 0.0 for _, w, _ in _approach(far, 40.0, v, v, 2.0))
    arb = Arbitration(cfg)
    trace = _approach(arb, 18.0, v, v, 2.0)  # sighted from 18 m for 2 s (to 10 m), then out of the camera's path
    weight = {t: w for t, w, _ in trace}
    passing = {t: p for t, _, p in trace}
    assert weight[0.95] == 0.0 and passing[1.05]  # judged standing once the sightings span 1 s
    assert weight[1.6] == pytest.approx(1.0)  # blended in over 0.5 s
    assert arb.lead_mps is not None and abs(arb.lead_mps) < 0.1
    # last sighting 10 m ahead at t = 2 s: 10 + 9 m to drive at 4 m/s, over at t = 6.75 s
    assert passing[6.7] and not passing[6.8] and weight[7.3] == pytest.approx(0.0, abs=1e-9)
    assert all(0.0 <= w <= 1.0 for _, w, _ in trace)


def test_a_slower_car_is_followed_with_the_lane_network_and_the_next_cone_of_a_taper_only_extends_the_pass() -> None:
    cfg = ArbitrationConfig(blend_s=0.0, min_lead_mps=0.8)  # the hysteresis of cards before version 10
    v = 4.0
    lead = Arbitration(cfg)
    trace = _approach(lead, 18.0, v - 2.0, v, 4.0)  # a car at 2 m/s: the fit says it moves
    assert lead.lead_mps == pytest.approx(2.0, abs=0.05) and not any(p for _, _, p in trace) and lead.following

    # a long follow: the fit of a 1.6 m/s car dips to ~0.6 m/s for a while (the camera's distance drifting); it is not
    # passed (it was fitted moving), until it really stops
    def drifting_follow(arb: Arbitration) -> tuple[float, float]:
        t, gap, passed = 0.0, 8.0, False
        for i in range(400):  # 20 s at 1.6 m/s, the estimated gap shrinking by 1 m/s for 2 s half-way
            gap -= (1.0 if 200 <= i < 240 else 0.0) * 0.05
            arb.update(ObstacleEstimate(True, gap), 1.6, t)
            t += 0.05
            passed = passed or arb.passing
        assert passed == (arb.config.stopped_lead_mps == arb.config.min_lead_mps)  # without the hysteresis: a pass
        return t, gap

    follow = Arbitration(cfg)
    t, gap = drifting_follow(follow)
    assert follow.lead_mps == pytest.approx(1.6, abs=0.05)
    for _ in range(60):  # it stops; the car, still rolling at 1.6 m/s, closes in
        gap -= 1.6 * 0.05
        follow.update(ObstacleEstimate(True, max(gap, 0.5)), 1.6, t)
        t += 0.05
    assert follow.passing and follow.lead_mps is not None and follow.lead_mps < 0.3
    drifting_follow(Arbitration(replace(cfg, stopped_lead_mps=cfg.min_lead_mps)))
    cones = Arbitration(cfg)
    t = 0.0
    for _ in range(30):  # 1.5 s on the first cone, from 18 m to 12 m: engaged
        cones.update(ObstacleEstimate(True, 18.0 - v * t), v, t)
        t += 0.05
    end, judged = cones.pass_end_m, cones.lead_mps
    assert cones.passing
    for i in range(10):  # then, swerving, the next cones come into the path farther and farther: only the pass grows
        cones.update(ObstacleEstimate(True, 12.5 + 1.5 * i), v, t)
        t += 0.05
    assert cones.passing and end < cones.pass_end_m < end + 40.0 and cones.lead_mps == judged  # no new fit while passing
    longest = cones.pass_end_m
    cones.update(ObstacleEstimate(True, 2.0), v, t)  # a nearer sighting does not shorten the pass
    assert cones.pass_end_m == longest


def test_an_obstacle_the_first_fit_finds_slow_is_followed_not_passed_until_a_fit_finds_it_standing() -> None:
    v = 4.0

    # a 1.5 m/s car whose camera distances first fit 0.55 m/s (tuning track 10006): fitted over 1 s, standing obstacles
    # spread +-1.3 m/s; judged standing below 0.8 m/s (cards before version 10), it was passed
    def approach(arb: Arbitration) -> list[bool]:
        t, passing = 0.0, []
        for i in range(40):  # 2 s: 1 s of distances closing at v - 0.55, then at v - 1.5
            lead = 0.55 if i < 21 else 1.5
            gap = 16.0 - (v - 0.55) * min(t, 1.0) - (v - lead) * max(t - 1.0, 0.0)
            arb.update(ObstacleEstimate(True, gap), v, t)
            passing.append(arb.passing)
            t += 0.05
        return passing

    assert any(approach(Arbitration(ArbitrationConfig(min_lead_mps=0.8))))  # passed round a car that moves
    new = Arbitration(ArbitrationConfig())
    assert not any(approach(new)) and new.following and new.lead_mps is not None and new.lead_mps > 0.8
    assert any(p for _, _, p in _approach(Arbitration(ArbitrationConfig()), 16.0, v, v, 2.5))  # a standing one is passed


def test_the_lane_network_drives_when_nothing_is_being_passed_and_only_the_network_with_a_share_runs() -> None:
    avoid, lane = _FakeSteering(0.25), _FakeSteering(-0.5)
    pilot = CameraAvoidingPilot(avoid, _FakePerception(math.inf), speed_mph=9.0, lane=lane, arbitration=ArbitrationConfig(blend_s=0.0))  # type: ignore[arg-type]
    pilot.reset()
    assert pilot.act(_obs(4.0, 0.0)).steering == -0.5 and avoid.seen == []
    pilot.perception = _FakePerception(12.0)  # type: ignore[assignment]
    steer = [pilot.act(_obs(0.0, 0.1 + 0.05 * i)).steering for i in range(30)]  # a box 12 m ahead, the car standing
    assert steer[0] == -0.5 and steer[-1] == 0.25  # judged standing after 1 s: the avoiding network
    for seen in (*avoid.seen, *lane.seen):
        assert set(seen.frames) == {"center"} and seen.ground_truth is None


def test_the_pilot_creeps_on_to_the_pass_gap_only_once_the_avoiding_network_steers_a_pass() -> None:
    lane = _FakeSteering(-0.5)
    pilot = CameraAvoidingPilot(
        _FakeSteering(0.25),
        _FakePerception(2.5),  # type: ignore[arg-type]
        speed_mph=9.0,
        config=SpeedPolicyConfig(pass_gap_m=1.0),
        lane=lane,  # type: ignore[arg-type]
        arbitration=ArbitrationConfig(blend_s=0.0),
    )
    pilot.reset()
    first = pilot.act(_obs(0.0, 0.0))  # 2.5 m ahead, inside the 3 m gap, standing: not judged yet
    assert first.steering == -0.5 and first.throttle == 0.0
    later = [pilot.act(_obs(0.0, 0.05 * i)) for i in range(1, 30)]
    assert later[-1].steering == 0.25 and later[-1].throttle > 0.0  # judged standing: it swerves and creeps on


class _SideSteering(_FakeSteering):
    """0.5 + 0.25 toward the frame's brighter half: on the mirrored frame, negated, it reads -0.25 (not 0.75)."""

    def act(self, observation: Observation) -> Controls:
        self.seen.append(observation)
        f = observation.frame("center").astype(float)
        side = (f[:, f.shape[1] // 2 :].mean() - f[:, : f.shape[1] // 2].mean()) / 255.0
        return Controls(throttle=0.3, steering=0.5 + 0.25 * side, brake=0.0)


def _bright_right(speed: float, t: float) -> Observation:
    o = _obs(speed, t)
    o.frames["center"][:, 160:] = 255
    return o


def _mirrored(o: Observation) -> bool:
    return bool(o.frames["center"][:, :160].min() == 255)


@pytest.mark.parametrize("mode", ["hold", "avoid-hold"])
def test_a_pass_can_be_held_in_the_other_lane_by_the_lane_network_on_the_mirrored_frame(mode: str) -> None:
    avoid, lane, seen = _FakeSteering(0.1), _SideSteering(), _FakePerception(12.0)
    arb = ArbitrationConfig(blend_s=0.0, pass_steering=mode, hold_within_m=9.0)
    pilot = CameraAvoidingPilot(avoid, seen, speed_mph=9.0, lane=lane, arbitration=arb)  # type: ignore[arg-type]
    pilot.reset()
    steer = [pilot.act(_bright_right(0.0, 0.05 * i)).steering for i in range(25)]  # a box 12 m ahead, the car standing
    held, swerve = -0.25, 0.1
    assert steer[0] == pytest.approx(0.75) and not _mirrored(seen.seen[0])  # the lane network on the frame as it is
    # judged standing after 1 s: "hold" holds at once, "avoid-hold" swerves with the avoiding network
    assert steer[-1] == pytest.approx(held if mode == "hold" else swerve)
    assert _mirrored(lane.seen[-1]) == (mode == "hold")
    pilot.perception = gone = _FakePerception(math.inf)  # type: ignore[assignment]
    # 0.4 s without a sighting, but it was last seen 12 m ahead: a dropout, not a swerve past it; avoid-hold keeps swerving
    assert pilot.act(_bright_right(0.0, 1.6)).steering == pytest.approx(held if mode == "hold" else swerve)
    t = 1.6
    while pilot.arbitration.last_sighting_ahead_m > 8.5:  # driving on: now it is near and out of the path
        t += 0.05
        c = pilot.act(_bright_right(4.0, t))
    assert c.steering == pytest.approx(held) and _mirrored(lane.seen[-1]) and _mirrored(gone.seen[-1])
    pilot.perception = cone = _FakePerception(10.0)  # type: ignore[assignment]
    assert pilot.act(_bright_right(4.0, t + 0.05)).steering == pytest.approx(held)  # latched: the next cone does not swerve again
    assert _mirrored(cone.seen[-1])  # held: the perception sees the mirrored frame too
    pilot.perception = gone  # type: ignore[assignment]
    t += 0.1
    while pilot.arbitration.passing:
        t += 0.05
        pilot.act(_bright_right(4.0, t))
    c = pilot.act(_bright_right(4.0, t + 0.05))  # the pass is over (blend 0): the lane network, unmirrored, steers back
    assert c.steering == pytest.approx(0.75) and not _mirrored(gone.seen[-1]) and not pilot._holding
    with pytest.raises(ValueError, match="pass_steering"):
        ArbitrationConfig(pass_steering="swerve")


@pytest.mark.parametrize("start", ["hold", "pass"])
def test_the_pass_perception_looks_from_the_hold_or_the_pass_until_return_m_beyond_the_pass(start: str) -> None:
    lane_view, pass_view = _FakePerception(12.0), _FakePerception(math.inf)
    arb = ArbitrationConfig(blend_s=0.0, return_m=10.0, pass_perception_from=start)
    pilot = CameraAvoidingPilot(_FakeSteering(0.1), lane_view, lane=_SideSteering(), arbitration=arb, pass_perception=pass_view)  # type: ignore[arg-type]
    pilot.reset()
    log = []  # (which perception looked, passing before the step, holding after it, odometer m)

    def step(speed: float, t: float) -> None:
        n, passing = len(pass_view.seen), pilot.arbitration.passing
        pilot.act(_bright_right(speed, t))
        log.append(("pass" if len(pass_view.seen) > n else "lane", passing, pilot._holding, pilot.arbitration.odometer_m))

    for i in range(25):  # a box 12 m ahead, the car standing: judged after 1 s, the avoiding network swerves
        step(0.0, 0.05 * i)
    assert log[0][0] == "lane" and log[-1][1] and not log[-1][2]
    first_pass = next(i for i, r in enumerate(log) if r[1])
    lane_view.distance_m = math.inf  # then out of the camera's path; driving on, it is held once it is near
    t = 1.25
    while not log[-1][2]:
        step(4.0, t)
        t += 0.05
    held_from = len(log) - 1
    for _ in range(3):
        step(4.0, t)
        t += 0.05
    # "pass": the pass perception from the pass's first step; "hold": from the step after the hold began
    took_over = first_pass if start == "pass" else held_from + 1
    assert first_pass < held_from and [r[0] for r in log] == ["lane"] * took_over + ["pass"] * (len(log) - took_over)
    while pilot.arbitration.passing:
        step(4.0, t)
        t += 0.05
    end_m = pilot.arbitration.pass_end_m
    for _ in range(80):  # 16 m beyond the pass's end
        step(4.0, t)
        t += 0.05
    after = [(who, odo - end_m) for who, passing, _, odo in log if not passing and odo > end_m - 0.3]
    assert all(who == "pass" for who, beyond in after if beyond < 9.75) and all(who == "lane" for who, beyond in after if beyond > 10.25)
    assert after[-1][0] == "lane" and not pilot._holding
    pilot.reset()
    assert pilot.looking_through() is lane_view  # a new episode starts in the lane
    with pytest.raises(ValueError, match="pass_perception_from"):
        ArbitrationConfig(pass_perception_from="swerve")


def _pass_on(arb: Arbitration, v: float = 4.0) -> float:
    """A box sighted from 12 m ahead for 1.5 s, then out of the path (swerved): a pass is on; returns the time."""
    t = 0.0
    for _ in range(30):
        arb.update(ObstacleEstimate(True, 12.0 - v * t), v, t)
        t += 0.05
    assert arb.passing
    return t


def test_a_pass_lasts_while_the_lane_to_return_to_reads_taken_and_lane_wait_m_beyond() -> None:
    cfg = ArbitrationConfig(blend_s=0.0)
    v, dt = 4.0, 0.05
    plain, waiting = Arbitration(cfg), Arbitration(cfg)
    t = _pass_on(plain)
    assert _pass_on(waiting) == t
    taken, clear = ObstacleEstimate(True, 4.0), ObstacleEstimate(False)
    while plain.passing:  # without a lane reading the pass ends where the in-path sightings put its end
        t += dt
        plain.update(clear, v, t)
        waiting.update(clear, v, t, taken)  # the next group of a blocked lane, in the car's lane ahead
    assert waiting.passing  # the lane is taken: the pass goes on
    for i in range(100):  # 20 m on, whatever the (poorly read) distance, as long as the lane reads taken
        t += dt
        waiting.update(clear, v, t, ObstacleEstimate(True, 30.0 if i % 2 else 2.0))
    assert waiting.passing
    last = waiting.odometer_m
    while waiting.passing:  # read clear: the pass ends lane_wait_m farther
        t += dt
        waiting.update(clear, v, t, clear)
    assert waiting.odometer_m - last == pytest.approx(cfg.lane_wait_m, abs=v * dt)
    plain.update(clear, v, t + dt, taken)  # once a pass is over a lane reading starts none: the in-path sightings do that
    assert not plain.passing
    off = Arbitration(replace(cfg, lane_wait_m=0.0))  # 0: off
    t = _pass_on(off)
    end = off.pass_end_m
    off.update(clear, v, t, taken)
    assert off.pass_end_m == end


class _LanePerception(_FakePerception):
    """A v2 model's interface: an in-path estimate and the car's own lane, from the same frame or another."""

    reads_lane = True

    def __init__(self, distance_m: float, lane_m: float) -> None:
        super().__init__(distance_m)
        self.lane_m, self.lane_seen = lane_m, []
        self.lane_estimate: ObstacleEstimate | None = None

    def estimate(self, observation: Observation) -> ObstacleEstimate:
        self.lane_estimate = ObstacleEstimate(math.isfinite(self.lane_m), self.lane_m)
        self.lane_seen.append(observation)
        return super().estimate(observation)

    def lane(self, observation: Observation) -> ObstacleEstimate:
        self.lane_seen.append(observation)
        return ObstacleEstimate(math.isfinite(self.lane_m), self.lane_m)


def test_held_in_the_other_lane_the_pilot_reads_its_own_lane_on_the_unmirrored_frame_and_waits_for_it() -> None:
    arb = ArbitrationConfig(blend_s=0.0, pass_steering="hold")
    view = _LanePerception(12.0, math.inf)
    pilot = CameraAvoidingPilot(_FakeSteering(0.1), view, lane=_SideSteering(), arbitration=arb)  # type: ignore[arg-type]
    pilot.reset()
    t = 0.0
    for _ in range(25):  # judged standing: held on the mirrored frame
        pilot.act(_bright_right(0.0, t))
        t += 0.05
    assert pilot.arbitration.passing and pilot._holding
    view.distance_m = math.inf
    for _ in range(10):  # out of the path, the mirrored view: the lane is read on the frame as it is
        pilot.act(_bright_right(4.0, t))
        t += 0.05
    assert _mirrored(view.seen[-1]) and not _mirrored(view.lane_seen[-1]) and pilot.lane_reading == ObstacleEstimate(False)
    view.lane_m = 20.0  # the next obstacle in the car's lane, 20 m on
    for _ in range(120):  # 24 m on: the in-path sightings alone ended the pass 21 m from where the box was judged
        pilot.act(_bright_right(4.0, t))
        t += 0.05
    assert pilot.arbitration.passing and pilot._holding and pilot.lane_reading == ObstacleEstimate(True, 20.0)
    assert not _mirrored(view.lane_seen[-1])
    old = CameraAvoidingPilot(_FakeSteering(0.1), _FakePerception(12.0), lane=_SideSteering(), arbitration=arb)  # type: ignore[arg-type]
    old.reset()
    for i in range(25):
        old.act(_bright_right(0.0, 0.05 * i))
    assert old.arbitration.passing and old.lane_reading is None  # a perception without a lane head: nothing read


@pytest.mark.parametrize("confirm", [3, 1])
def test_a_pass_held_on_only_by_the_lane_wait_is_held_from_a_viewpoint_moved_away_from_the_cars_lane(confirm: int) -> None:
    from drivelab.data.augment import shift_viewpoint
    from drivelab.sim.camera import Camera, CameraConfig

    arb = ArbitrationConfig(blend_s=0.0, pass_steering="hold", hold_inward_m=1.0, hold_inward_confirm=confirm)
    view, lane = _LanePerception(12.0, math.inf), _SideSteering()
    pilot = CameraAvoidingPilot(_FakeSteering(0.1), view, lane=lane, arbitration=arb)  # type: ignore[arg-type]
    pilot.check_rig({"center": CameraConfig()})
    pilot.reset()
    frame = np.random.default_rng(0).integers(0, 256, (160, 320, 3), dtype=np.uint8)
    t = 0.0

    def drive(n: int, speed: float) -> None:
        nonlocal t
        for _ in range(n):
            pilot.act(Observation(frames={"center": frame.copy()}, speed_mps=speed, time_s=t))
            t += 0.05

    drive(25, 0.0)  # a box 12 m ahead, judged standing: held on the mirrored frame
    view.distance_m = math.inf
    drive(10, 4.0)  # beside it: the sightings keep the pass on, the hold keeps the other lane's center
    assert pilot.holding and not pilot.arbitration.lane_waiting and not pilot.holding_inward
    np.testing.assert_array_equal(lane.seen[-1].frame("center"), frame[:, ::-1])
    view.lane_m = 20.0  # the next obstacle in the car's lane, 20 m on
    drive(120, 4.0)  # 24 m on: beyond where the sightings alone ended the pass, the lane wait holds it on
    assert pilot.arbitration.passing and pilot.arbitration.lane_waiting and pilot.holding_inward
    held = lane.seen[-1].frame("center").astype(float)
    # the mirrored frame as seen from 1 m to the right (mirrored), i.e. 1 m farther from the car's lane (left +): the lane
    # network centers that viewpoint, and the car keeps 1 m nearer its lane
    away = shift_viewpoint(frame, Camera(CameraConfig()), 1.0, 0.0)[:, ::-1].astype(float)
    toward = shift_viewpoint(frame, Camera(CameraConfig()), -1.0, 0.0)[:, ::-1].astype(float)
    assert np.abs(held - away).mean() < 1.0 < np.abs(held - toward).mean()
    assert np.abs(held - frame[:, ::-1]).mean() > 10.0
    # ... and it reads its own lane from where the hold had kept it: the frame as it is, seen from 1 m farther out
    # (nearer, the lane head read that lane taken 0 m ahead on every frame)
    np.testing.assert_array_equal(view.lane_seen[-1].frame("center"), shift_viewpoint(frame, Camera(CameraConfig()), 1.0, 0.0))
    read = []
    for i in range(45):  # 9 m of readings taken 2 frames in a row, then free: they count only with hold_inward_confirm 1
        view.lane_m = 20.0 if i % 3 < 2 else math.inf
        drive(1, 4.0)
        read.append(pilot.lane_reading)
    assert pilot.arbitration.passing == (confirm == 1)
    assert read[1] == ObstacleEstimate(True, 20.0)  # what it read, counted or not
    view.lane_m = math.inf
    drive(40, 4.0)  # the lane read free: 4.5 m on, the pass is over and the lane network steers on the frame as it is
    assert not pilot.arbitration.passing and not pilot.holding_inward
    np.testing.assert_array_equal(lane.seen[-1].frame("center"), frame)
    with pytest.raises(ValueError, match="hold_inward_m"):
        ArbitrationConfig(hold_inward_m=-1.0)
    for bad in (0, True, 2.5):
        with pytest.raises(ValueError, match="hold_inward_confirm"):
            ArbitrationConfig(hold_inward_confirm=bad)  # type: ignore[arg-type]


def test_a_pass_that_stands_with_the_other_lane_read_free_creeps_on_until_that_lane_reads_taken() -> None:
    cfg = ArbitrationConfig(blend_s=0.0)
    dt, near, free, taken = 0.05, ObstacleEstimate(True, 3.0), ObstacleEstimate(False), ObstacleEstimate(True, 5.0)
    arb = Arbitration(cfg)
    t = _pass_on(arb)
    for _ in range(round(cfg.unstick_s / dt) - 2):  # standing, yawed half-way out: not yet
        t += dt
        arb.update(near, 0.0, t, None, free)
    assert arb.passing and not arb.creeping
    for _ in range(3):
        t += dt
        arb.update(near, 0.0, t, None, free)
    assert arb.creeping
    arb.update(near, 0.5, t + dt, None, None)  # moving on, the lane not read this step: still creeping
    assert arb.creeping
    t += 2 * dt
    arb.update(near, 0.5, t, None, taken)  # the other lane reads taken: the pass gap holds again ...
    assert not arb.creeping
    for _ in range(40):  # ... and standing with it taken (a blocked road) never creeps
        t += dt
        arb.update(near, 0.0, t, None, taken)
    assert not arb.creeping
    for _ in range(25):
        t += dt
        arb.update(near, 0.0, t, None, free)
    assert arb.creeping
    for _ in range(65):  # round it: the obstacle has left the path and the car has reached where it was, the creep is over
        t += dt
        arb.update(ObstacleEstimate(False), 1.0, t, None, free)
    assert arb.passing and not arb.creeping
    interrupted = Arbitration(cfg)  # the car must stand throughout the wait
    t = _pass_on(interrupted)
    for i in range(40):
        t += dt
        interrupted.update(near, 0.0 if i % 15 else 0.3, t, None, free if i % 15 else None)
    assert not interrupted.creeping
    off = Arbitration(replace(cfg, unstick_s=0.0))  # 0: off
    t = _pass_on(off)
    for _ in range(60):
        t += dt
        off.update(near, 0.0, t, None, free)
    assert not off.creeping


@pytest.mark.parametrize("until_passed", [True, False])
def test_a_creep_goes_on_until_the_car_reaches_where_the_camera_lost_the_obstacle(until_passed: bool) -> None:
    cfg = ArbitrationConfig(blend_s=0.0, creep_until_passed=until_passed)
    dt, near, free, lost = 0.05, ObstacleEstimate(True, 2.5), ObstacleEstimate(False), ObstacleEstimate(False)

    def creep_off() -> tuple[Arbitration, float]:
        arb = Arbitration(cfg)
        t = _pass_on(arb)
        for _ in range(round(cfg.unstick_s / dt) + 1):  # stood 2.5 m before it, the other lane read free
            t += dt
            arb.update(near, 0.0, t, None, free)
        assert arb.creeping
        return arb, t

    arb, t = creep_off()
    crept = []
    for _ in range(60):  # 3 m at 1 m/s, the obstacle unseen from the first step (found in review: after a wait)
        t += dt
        arb.update(lost, 1.0, t, None, free)
        crept.append(arb.creeping)
    if until_passed:
        assert all(crept[:48]) and not crept[-1]  # on until the 2.5 m are driven (after 50 steps), then over
    else:  # before card version 11: over 0.3 s after the last sighting, and the cap lifted to the set speed 2.5 m before it
        assert not any(crept[6:])
    arb, t = creep_off()
    arb.update(lost, 1.0, t + dt, None, ObstacleEstimate(True, 4.0))  # the other lane reads taken: over at once, it waits
    assert not arb.creeping and arb.blocked


@pytest.mark.parametrize("reset", [True, False])
def test_a_car_that_stood_with_the_brakes_held_creeps_off_gently(reset: bool) -> None:
    pol = SpeedPolicy(SpeedPolicyConfig(reset_integral_standing=reset), set_mps=4.0)
    t = 0.0
    for _ in range(210):  # 7 s below the set speed (following, or held by a cap): the integral grows
        pol.track(ObstacleEstimate(False), 3.5, t)
        pol.controls(3.5, stop=False)
        t += 1 / 30
    assert pol.integral > 100.0
    pol.track(ObstacleEstimate(True, 3.0), 0.0, t)
    assert pol.controls(0.0, stop=False, passing=True, blocked=True) == (0.0, 1.0)  # the wait: brakes held
    throttle, _ = pol.controls(0.0, stop=False, passing=True, creeping=True)  # the creep raises the cap to 1 m/s
    if reset:
        assert pol.integral < 5.0 and throttle < 0.3  # the P term's 0.22, then the integral builds again
    else:  # before card version 11: the held integral's 0.68 at once, 3 m before the obstacle
        assert throttle > 0.6
    moving = SpeedPolicy(SpeedPolicyConfig(reset_integral_standing=reset), set_mps=4.0)
    moving.integral = 200.0
    moving.controls(2.0, stop=True)  # a full brake at speed (the protective field; one frame of a follow): kept
    assert moving.integral == 200.0
    moving.controls(0.05, stop=True)  # standing: cleared
    assert moving.integral == (0.0 if reset else 200.0)


def test_creeping_the_cap_keeps_the_creep_gap_and_speed() -> None:
    cfg = SpeedPolicyConfig()
    pol = SpeedPolicy(cfg, set_mps=4.0)
    pol.track(ObstacleEstimate(True, 3.0), 0.0, 0.0)
    pol.controls(0.0, stop=False, passing=True)
    assert pol.cap_mps == 0.0  # at the pass gap: it stands
    throttle, brake = pol.controls(0.0, stop=False, passing=True, creeping=True)
    assert throttle > 0.0 and brake == 0.0 and pol.cap_mps == cfg.creep_mps  # 2 m of room, but no faster than creep_mps
    pol.controls(0.0, stop=False, creeping=True)
    assert pol.cap_mps == 0.0  # no pass, no creep
    pol.track(ObstacleEstimate(True, cfg.creep_gap_m), 0.5, 0.1)
    assert pol.controls(0.5, stop=False, passing=True, creeping=True) == (0.0, 1.0)  # at the creep gap it stands


class _OtherLaneFree(_LanePerception):
    """The box ahead in the car's lane (the frame as it is) and the other lane (the mirrored frame) read free or taken."""

    def __init__(self, other_taken: bool) -> None:
        super().__init__(12.0, 12.0)
        self.other_taken = other_taken

    def lane(self, observation: Observation) -> ObstacleEstimate:
        self.lane_seen.append(observation)
        if _mirrored(observation):
            return ObstacleEstimate(True, 4.0) if self.other_taken else ObstacleEstimate(False)
        return ObstacleEstimate(True, self.lane_m)


@pytest.mark.parametrize("other_taken", [False, True])
def test_a_pilot_stood_half_way_round_creeps_on_only_while_the_other_lane_reads_free(other_taken: bool) -> None:
    view = _OtherLaneFree(other_taken)
    pilot = CameraAvoidingPilot(_FakeSteering(0.1), view, lane=_SideSteering(), arbitration=ArbitrationConfig(blend_s=0.0))  # type: ignore[arg-type]
    pilot.reset()
    t = 0.0
    for _ in range(25):  # judged standing: the pass is on
        pilot.act(_bright_right(0.0, t))
        t += 0.05
    assert pilot.arbitration.passing
    view.distance_m = view.lane_m = 2.5  # stood at an angle, read nearer than the pass gap
    caps = []
    for i in range(40):
        pilot.act(_bright_right(0.0, t + 0.05 * i))
        caps.append(pilot.policy.cap_mps)
    assert caps[0] == 0.0  # held at the pass gap
    assert any(_mirrored(o) for o in view.lane_seen[-40:])  # the other lane is read on the mirrored frame
    if other_taken:  # a blocked road: it stays
        assert max(caps) == 0.0 and not pilot.arbitration.creeping
    else:
        assert pilot.arbitration.creeping and caps[-1] == SpeedPolicyConfig().creep_mps
        assert pilot.act(_bright_right(0.0, t + 2.0)).throttle > 0.1  # it moves on
        assert pilot.other_lane_reading == ObstacleEstimate(False)


def test_a_pass_that_stood_and_read_the_other_lane_taken_waits_until_it_creeps_on_or_the_pass_ends() -> None:
    cfg = ArbitrationConfig(blend_s=0.0)
    dt, near, free, taken = 0.05, ObstacleEstimate(True, 3.0), ObstacleEstimate(False), ObstacleEstimate(True, 4.0)
    arb = Arbitration(cfg)
    t = _pass_on(arb)
    assert not arb.blocked
    t += dt
    arb.update(near, 0.0, t, None, taken)  # standing, the other lane taken too: a blocked road
    assert arb.blocked
    for _ in range(round(cfg.unstick_s / dt) - 2):  # read free for less than unstick_s (a noisy reading): still blocked
        t += dt
        arb.update(ObstacleEstimate(False), 0.0, t, None, free)  # the camera lost the obstacle this close, too
    assert arb.blocked and not arb.creeping
    for _ in range(3):  # read free for unstick_s: the way is open after all, it creeps on
        t += dt
        arb.update(near, 0.0, t, None, free)
    assert arb.creeping and not arb.blocked
    t += dt
    arb.update(near, 0.0, t, None, taken)
    assert arb.blocked and not arb.creeping
    while arb.passing:  # the pass ends (driven on): nothing waits any more
        t += dt
        arb.update(ObstacleEstimate(False), 4.0, t, None, None)
    assert not arb.blocked
    for off in (replace(cfg, wait_when_blocked=False), replace(cfg, unstick_s=0.0)):  # before card version 10; no creep:
        arb = Arbitration(off)  # nothing would end the wait
        t = _pass_on(arb)
        arb.update(near, 0.0, t + dt, None, taken)
        assert not arb.blocked


@pytest.mark.parametrize("wait", [True, False])
def test_a_pilot_before_a_blocked_road_waits_with_the_brakes_held_though_the_camera_loses_it(wait: bool) -> None:
    view = _OtherLaneFree(other_taken=True)
    arb = ArbitrationConfig(blend_s=0.0, wait_when_blocked=wait)
    pilot = CameraAvoidingPilot(_FakeSteering(0.1), view, lane=_SideSteering(), arbitration=arb)  # type: ignore[arg-type]
    pilot.reset()
    t = 0.0
    for _ in range(25):  # judged standing: the pass is on
        pilot.act(_bright_right(0.0, t))
        t += 0.05
    view.distance_m = view.lane_m = 2.5  # stood before it, the avoiding network not swerving (nowhere to go) ...
    for _ in range(5):
        pilot.act(_bright_right(0.0, t))
        t += 0.05
    view.distance_m = math.inf  # ... and the camera, which sees little this close, loses it (tuning track 10013)
    controls = []
    for _ in range(60):  # 3 s
        controls.append(pilot.act(_bright_right(0.0, t)))
        t += 0.05
    if wait:
        assert pilot.arbitration.blocked and not pilot._holding  # lost close ahead is not swerved round
        assert all(c.throttle == 0.0 and c.brake == 1.0 for c in controls) and pilot.policy.cap_mps == 0.0
        view.other_taken = False  # the other lane reads free after all: it creeps on
        for _ in range(25):
            c = pilot.act(_bright_right(0.0, t))
            t += 0.05
            if pilot.arbitration.creeping:
                break
        assert pilot.arbitration.creeping and not pilot.arbitration.blocked and c.throttle > 0.0
    else:  # before card version 10: 0.6 s unseen, the cap lifted, and the car drove into the obstacles
        assert pilot._holding and max(c.throttle for c in controls) > 0.5


def test_the_pilot_follows_a_car_the_arbitration_fitted_moving_at_the_follow_gap() -> None:
    view = _FakePerception(7.0)  # 7 m ahead, the gap holding while the car drives at 2 m/s: the car ahead moves at 2 m/s
    pilot = CameraAvoidingPilot(_FakeSteering(0.1), view, lane=_SideSteering(), arbitration=ArbitrationConfig(blend_s=0.0))  # type: ignore[arg-type]
    pilot.reset()
    for i in range(30):
        pilot.act(_bright_right(2.0, 0.05 * i))
    assert pilot.arbitration.following and not pilot.arbitration.passing
    assert pilot.policy.cap_mps == pytest.approx((7.0 - 5.0) / 1.5)  # the follow gap, not the 3 m + 1 s before a standing one


def test_pilot_folders_are_refused_with_the_file_and_the_field(tmp_path) -> None:  # noqa: ANN001
    with pytest.raises(MissingFileError, match=PILOT_CARD):
        PilotCard.read(tmp_path / PILOT_CARD)
    write_pilot_card(tmp_path)
    card = PilotCard.read(tmp_path / PILOT_CARD)
    assert card.steering == "steering" and card.speed == SpeedPolicyConfig() and card.lane is None
    write_pilot_card(tmp_path, lane=True)
    assert PilotCard.read(tmp_path / PILOT_CARD).lane == "lane"
    assert PilotCard.read(tmp_path / PILOT_CARD).arbitration.pass_steering == "avoid-hold"  # a new card holds the other lane
    older = json.loads((tmp_path / PILOT_CARD).read_text())
    del older["arbitration"]["pass_steering"]
    (tmp_path / PILOT_CARD).write_text(json.dumps(older))
    assert PilotCard.read(tmp_path / PILOT_CARD).arbitration.pass_steering == "avoid-hold"  # the current version: the default
    (tmp_path / PILOT_CARD).write_text(json.dumps({**older, "format_version": 2}))
    assert PilotCard.read(tmp_path / PILOT_CARD).arbitration.pass_steering == "avoid"  # a version-2 card steers as it was measured
    del older["speed"]["pass_gap_m"]
    older["speed"]["gap_m"] = 2.5
    (tmp_path / PILOT_CARD).write_text(json.dumps({**older, "format_version": 3}))
    card = PilotCard.read(tmp_path / PILOT_CARD)
    assert card.arbitration.pass_steering == "avoid-hold" and card.speed.pass_gap_m == 2.5  # version 3: one gap throughout
    (tmp_path / PILOT_CARD).write_text(json.dumps(older))
    assert PilotCard.read(tmp_path / PILOT_CARD).speed.pass_gap_m == SpeedPolicyConfig().pass_gap_m == 3.0  # version 4: the default
    del older["arbitration"]["stopped_lead_mps"]
    older["arbitration"]["min_lead_mps"] = 0.9
    (tmp_path / PILOT_CARD).write_text(json.dumps({**older, "format_version": 4}))
    assert PilotCard.read(tmp_path / PILOT_CARD).arbitration.stopped_lead_mps == 0.9  # version 4: no hysteresis
    (tmp_path / PILOT_CARD).write_text(json.dumps(older))
    assert PilotCard.read(tmp_path / PILOT_CARD).arbitration.stopped_lead_mps == ArbitrationConfig().stopped_lead_mps == 0.3
    assert PilotCard.read(tmp_path / PILOT_CARD).pass_perception is None  # a version-5 card: one perception
    write_pilot_card(tmp_path, lane=True, pass_perception=True)
    card = PilotCard.read(tmp_path / PILOT_CARD)
    assert card.pass_perception == "pass_perception" and card.arbitration.pass_perception_from == "pass"
    assert card.arbitration.lane_wait_m == ArbitrationConfig().lane_wait_m == 4.5  # the current version waits for the lane
    assert (card.speed.follow_gap_m, card.speed.follow_time_gap_s) == (5.0, 1.5)  # ... and follows at the expert's gap
    v7 = json.loads((tmp_path / PILOT_CARD).read_text())
    for k in ("follow_gap_m", "follow_time_gap_s"):
        del v7["speed"][k]
    (tmp_path / PILOT_CARD).write_text(json.dumps({**v7, "format_version": 7}))
    old_speed = PilotCard.read(tmp_path / PILOT_CARD).speed
    assert (old_speed.follow_gap_m, old_speed.follow_time_gap_s) == (old_speed.gap_m, old_speed.time_gap_s) == (3.0, 1.0)
    v6 = json.loads((tmp_path / PILOT_CARD).read_text())
    del v6["arbitration"]["lane_wait_m"]
    (tmp_path / PILOT_CARD).write_text(json.dumps({**v6, "format_version": 6}))
    assert PilotCard.read(tmp_path / PILOT_CARD).arbitration.lane_wait_m == 0.0  # a version-6 card: no such wait
    write_pilot_card(tmp_path, lane=True, pass_perception=True)
    assert PilotCard.read(tmp_path / PILOT_CARD).arbitration.unstick_s == ArbitrationConfig().unstick_s == 1.0  # it creeps on
    v8 = json.loads((tmp_path / PILOT_CARD).read_text())
    del v8["arbitration"]["unstick_s"]
    (tmp_path / PILOT_CARD).write_text(json.dumps({**v8, "format_version": 8}))
    assert PilotCard.read(tmp_path / PILOT_CARD).arbitration.unstick_s == 0.0  # a version-8 card: a pass that stood, stood
    del v8["arbitration"]["avoid_from_m"]
    (tmp_path / PILOT_CARD).write_text(json.dumps({**v8, "format_version": 8}))
    assert PilotCard.read(tmp_path / PILOT_CARD).arbitration.avoid_from_m == 20.0 != ArbitrationConfig().avoid_from_m
    write_pilot_card(tmp_path, lane=True, pass_perception=True)
    assert PilotCard.read(tmp_path / PILOT_CARD).arbitration.wait_when_blocked  # it waits before a blocked road
    v9 = json.loads((tmp_path / PILOT_CARD).read_text())
    del v9["arbitration"]["wait_when_blocked"], v9["speed"]["stand_at_zero_cap"]
    (tmp_path / PILOT_CARD).write_text(json.dumps({**v9, "format_version": 9}))
    old = PilotCard.read(tmp_path / PILOT_CARD)  # a version-9 card: the cap alone, the PI's target at a cap of 0
    assert not old.arbitration.wait_when_blocked and not old.speed.stand_at_zero_cap
    assert SpeedPolicyConfig().stand_at_zero_cap
    del v9["arbitration"]["min_lead_mps"]
    (tmp_path / PILOT_CARD).write_text(json.dumps({**v9, "format_version": 9}))
    assert PilotCard.read(tmp_path / PILOT_CARD).arbitration.min_lead_mps == 0.8 != ArbitrationConfig().min_lead_mps  # 0.3
    write_pilot_card(tmp_path, lane=True, pass_perception=True)
    new = PilotCard.read(tmp_path / PILOT_CARD)
    assert new.arbitration.creep_until_passed and new.speed.reset_integral_standing
    v10 = json.loads((tmp_path / PILOT_CARD).read_text())
    del v10["arbitration"]["creep_until_passed"], v10["speed"]["reset_integral_standing"]
    (tmp_path / PILOT_CARD).write_text(json.dumps({**v10, "format_version": 10}))
    old = PilotCard.read(tmp_path / PILOT_CARD)  # a version-10 card: a creep ended unsighted, the integral held standing
    assert not old.arbitration.creep_until_passed and not old.speed.reset_integral_standing
    assert old.arbitration.wait_when_blocked and old.arbitration.min_lead_mps == 0.3  # what version 10 brought stays
    write_pilot_card(tmp_path, lane=True, pass_perception=True)
    assert PilotCard.read(tmp_path / PILOT_CARD).arbitration.hold_inward_m == 1.0
    v11 = json.loads((tmp_path / PILOT_CARD).read_text())
    del v11["arbitration"]["hold_inward_m"], v11["arbitration"]["hold_inward_confirm"]
    (tmp_path / PILOT_CARD).write_text(json.dumps({**v11, "format_version": 11}))
    old = PilotCard.read(tmp_path / PILOT_CARD)  # a version-11 card: the hold kept the other lane's center
    assert old.arbitration.hold_inward_m == 0.0 and old.arbitration.hold_inward_confirm == 1 and old.arbitration.creep_until_passed
    write_pilot_card(tmp_path, lane=True)
    with pytest.raises(MissingFileError, match="steering"):
        CameraAvoidingPilot.load(tmp_path)  # the card is there, the sub-folders are not
    v1 = {k: x for k, x in json.loads((tmp_path / PILOT_CARD).read_text()).items() if k not in ("lane", "arbitration")}
    (tmp_path / PILOT_CARD).write_text(json.dumps({**v1, "format_version": 1}))
    assert PilotCard.read(tmp_path / PILOT_CARD).lane is None  # a version-1 folder: one network
    raw = json.loads((tmp_path / PILOT_CARD).read_text())
    for bad, match in (
        ({**raw, "format": "x"}, "'format'"),
        ({**raw, "steering": "../elsewhere"}, "'steering'"),
        ({**raw, "speed": {"gap_mm": 3}}, "gap_mm"),
        ({**raw, "speed": {"gap_m": -1}}, "gap_m"),
        ({**raw, "lane": "/abs"}, "'lane'"),
        ({**raw, "arbitration": {"blend": 1}}, "blend"),
        ({**raw, "arbitration": []}, "'arbitration' must be an object"),
        ({**raw, "arbitration": {"pass_steering": "swerve"}}, "pass_steering"),
        ({**raw, "arbitration": {"stopped_lead_mps": 1.0}}, "stopped_lead_mps"),
        ({**raw, "arbitration": {"return_m": -1.0}}, "return_m"),
        ({**raw, "arbitration": {"lane_wait_m": -5.0}}, "lane_wait_m"),
        ({**raw, "speed": {"follow_time_gap_s": 0.0}}, "follow_time_gap_s"),
        ({**raw, "speed": {"creep_mps": 0.0}}, "creep_mps"),
        ({**raw, "speed": {"creep_gap_m": 4.0}}, "creep_gap_m"),
        ({**raw, "arbitration": {"unstick_s": -1.0}}, "unstick_s"),
        ({**raw, "arbitration": {"pass_perception_from": "now"}}, "pass_perception_from"),
        ({**raw, "pass_perception": "../perc"}, "'pass_perception'"),
    ):
        (tmp_path / PILOT_CARD).write_text(json.dumps(bad))
        with pytest.raises(FileFormatError, match=match):
            PilotCard.read(tmp_path / PILOT_CARD)


def test_held_out_tracks_and_seeds_are_refused_for_training_data(tmp_path) -> None:  # noqa: ANN001
    from drivelab.agv.record import record_scenarios

    with pytest.raises(ConfigError, match="held out"):
        record_scenarios(tmp_path / "r", [10020], ["lane_box"], [0], progress=False)
    with pytest.raises(ConfigError, match="held out"):
        record_scenarios(tmp_path / "r", [0], ["lane_box"], [20000], progress=False)
    assert not (tmp_path / "r").exists()


def test_a_tiny_recording_trains_a_pilot_that_evaluate_recognises_and_drives(tmp_path) -> None:  # noqa: ANN001
    from drivelab.agv import perception as P
    from drivelab.agv.record import record_scenarios
    from drivelab.cli import main
    from drivelab.driving.loop import drive
    from drivelab.driving.pilots import pilot_spec
    from drivelab.sim.scenario import ScenarioConfig
    from drivelab.sim.simulator import SimConfig, Simulator
    from drivelab.sim.world import WorldConfig

    cfg = SimConfig(world=WorldConfig(scenery=False))
    res = record_scenarios(tmp_path / "rec", [2], ["lane_box"], [0], fps=5.0, sim_config=cfg, progress=False, max_seconds=8.0)
    assert res["rows"] >= 35 and (tmp_path / "rec" / "obstacles.csv").exists()
    x = np.zeros((8, 3, 80, 160), np.uint8)
    y = np.array([[i % 2, 0.5] for i in range(8)], np.float32)
    net, _ = P.train(x, y, epochs=1, progress=False)  # path labels only: an obstacle-net-v1
    with pytest.raises(ValueError, match="obstacle-net-v1"):
        P.save(net, P.PerceptionCard(threshold=0.9), tmp_path / "perc")
    P.save(net, P.PerceptionCard(architecture=P.architecture_of(net), threshold=0.9), tmp_path / "perc")
    out = tmp_path / "pilot"
    rc = main(["agv", "train-pilot", str(tmp_path / "rec"), "--perception", str(tmp_path / "perc"), "--out", str(out),
               "--epochs", "1", "--workers", "0", "--lane-every", "2"])  # fmt: skip
    assert rc == 0 and (out / PILOT_CARD).exists() and (out / "steering" / "model.safetensors").exists()
    assert PilotCard.read(out / PILOT_CARD).raw["lane_returns"] and (out / "data" / "0" / "returning").is_dir()
    assert (out / "lane" / "model.safetensors").exists() and PilotCard.read(out / PILOT_CARD).lane == "lane"
    assert json.loads((out / "perception" / "model.json").read_text())["threshold"] == 0.9
    spec = pilot_spec(out)
    assert spec.kind == "agv-camera"
    pilot = spec.build()
    assert pilot.lane is not None  # type: ignore[attr-defined]
    sim = Simulator(2, cfg)
    r = drive(sim, pilot, laps=None, max_seconds=1.0, scenario=ScenarioConfig("lane_box", 0), progress=False)
    assert r.steps > 0

    # the recording's frames, labelled by its obstacles.csv, train a perception too (a pilot's own drives: DAgger's)
    from drivelab.data.preprocess import read_rgb
    from drivelab.data.reader import read_obstacle_labels

    lines = (tmp_path / "rec" / "obstacles.csv").read_text().splitlines()  # two rows made in-path: 12 m, and 50 m (out of range)
    for row, d in ((2, 12.0), (4, 50.0)):
        f = lines[1 + row].split(",")  # after the header
        f[5:9] = ["1", "box", str(d), "0.1"]
        lines[1 + row] = ",".join(f)
    (tmp_path / "rec" / "obstacles.csv").write_text("\n".join(lines) + "\n")
    labels = read_obstacle_labels(tmp_path / "rec")
    xr, yr, skipped = P.from_recordings([tmp_path / "rec"], every=1)
    assert len(xr) == len(labels) == res["rows"] and skipped == 0 and xr.shape[1:] == (3, 80, 160)
    assert np.array_equal(xr[0], P.preprocess(read_rgb(tmp_path / "rec" / next(iter(labels)))))
    assert yr.shape[1] == len(P.LABEL_COLUMNS) and np.isnan(yr[:, 2:]).all()  # obstacles.csv labels the path only
    assert yr[1, :2].tolist() == [0.0, 1.0] and yr[2, :2].tolist() == pytest.approx([1.0, 12.0 / P.RANGE_M])
    assert yr[4, :2].tolist() == [0.0, 1.0] and yr[:, 0].sum() == 1  # beyond RANGE_M counts as none, as collect's
    assert len(P.from_recordings([tmp_path / "rec"], every=4)[0]) == (len(labels) + 3) // 4
    gt = (tmp_path / "rec" / "ground_truth.csv").read_text().splitlines()  # row 2 made 1.5 m off the lane (the expert kept to it)
    col = gt[0].split(",").index("lateral_offset_m")
    f = gt[1 + 2].split(",")
    f[col] = "-1.5"
    gt[1 + 2] = ",".join(f)
    (tmp_path / "rec" / "ground_truth.csv").write_text("\n".join(gt) + "\n")
    off_lane, y_off, _ = P.from_recordings([tmp_path / "rec"], every=1, min_offset_m=1.0)
    assert len(off_lane) == 1 and np.array_equal(off_lane[0], xr[2]) and np.array_equal(y_off[0], yr[2], equal_nan=True)
    none, _, skipped = P.from_recordings([tmp_path / "rec"], skip_tracks=[2])  # the validation tracks' rows are left out
    assert len(none) == 0 and skipped == len(labels)
    with pytest.raises(MissingFileError, match="obstacles.csv"):
        P.from_recordings([tmp_path / "perc"])

    # ... and set-perception gives the pilot that model; its steering networks stay as they were
    P.save(net, P.PerceptionCard(architecture=P.architecture_of(net), threshold=0.8), tmp_path / "perc2")
    steering = (out / "steering" / "model.safetensors").read_bytes()
    assert main(["agv", "set-perception", str(out), str(tmp_path / "perc2")]) == 0
    assert json.loads((out / "perception" / "model.json").read_text())["threshold"] == 0.8
    assert json.loads((out / PILOT_CARD).read_text())["perception_source"] == str(tmp_path / "perc2")
    assert (out / "steering" / "model.safetensors").read_bytes() == steering and not list(out.glob(".perception*"))
    assert pilot_spec(out).build().perception.threshold == 0.8  # type: ignore[attr-defined]
    assert pilot_spec(out).build().pass_perception is None  # type: ignore[attr-defined]
    P.save(net, P.PerceptionCard(architecture=P.architecture_of(net), threshold=0.7), tmp_path / "perc3")
    assert main(["agv", "set-perception", str(out), str(tmp_path / "perc3"), "--passing"]) == 0  # ... and a pass perception
    card = PilotCard.read(out / PILOT_CARD)
    assert card.pass_perception == "pass_perception" and card.raw["pass_perception_source"] == str(tmp_path / "perc3")
    built = pilot_spec(out).build()
    assert built.perception.threshold == 0.8 and built.pass_perception.threshold == 0.7  # type: ignore[attr-defined]
    assert not list(out.glob(".pass_perception*"))

    # ... and drivelab agv trace writes what it read and decided, step by step, beside the ground truth
    from drivelab.agv.trace import TRACE_COLUMNS
    from drivelab.sim.scenario import build_scenario

    def traced(*window: str, scenario: str = "lane_box") -> list[dict[str, str]]:
        assert main(["agv", "trace", str(out), "--track", "2", "--scenario", scenario, "--no-scenery", "--out",
                     str(tmp_path / "trace.csv"), *window]) == 0  # fmt: skip
        with open(tmp_path / "trace.csv", newline="") as f:
            return list(csv.DictReader(f))

    # a window of the run (the whole run is driven: on road_blocked's 60 m route, the shortest, ~900 steps, not ~1900)
    rows = traced("--from-s", "0.5", "--until-s", "2", scenario="road_blocked")
    assert tuple(rows[0]) == TRACE_COLUMNS and len(rows) == 46  # 0.5-2.0 s at 30 steps/s, both ends in
    assert float(rows[0]["time_s"]) == pytest.approx(0.5, abs=1e-3) and float(rows[-1]["time_s"]) == pytest.approx(2.0, abs=1e-3)
    assert {r["perception"] for r in rows} == {"lane"} and {r["warning"] for r in rows} <= {"clear", "warning", "stop"}
    rows = traced()  # the whole run: the box comes into the lane's 60 m ahead, nearer step by step
    box = build_scenario(sim.track, "lane_box", 0).obstacles[0]
    ahead = [(float(r["progress_m"]), float(r["gt_in_lane_distance_m"])) for r in rows if r["gt_in_lane_index"] == "0"]
    assert len(ahead) > 30 and ahead[0][1] > 50.0 and ahead[-1][1] < 10.0
    assert all(b[1] < a[1] for a, b in zip(ahead, ahead[1:], strict=False) if b[0] > a[0])
    assert box.s_m == pytest.approx(ahead[0][0] + ahead[0][1], abs=5.0)  # bumper + distance: where the box stands


def test_cli_errors_name_what_is_wrong(tmp_path, capsys) -> None:  # noqa: ANN001
    from drivelab.cli import main

    rc = main(["agv", "train-perception", "--out", str(tmp_path / "m"), "--tracks", "0-3", "--val-tracks", "3-4"])
    assert rc == 2 and "also training tracks" in capsys.readouterr().err
    rc = main(["agv", "train-perception", "--out", str(tmp_path / "m"), "--tracks", "10020"])
    assert rc == 2 and "held out" in capsys.readouterr().err
    import drivelab.agv.perception

    with pytest.MonkeyPatch.context() as mp:  # refused before any collecting
        mp.setattr(drivelab.agv.perception, "collect", lambda *a, **k: pytest.fail("collected first"))
        for bad, what in (("-1", "--max-seconds must be >= 0"), ("nan", "--max-seconds must be >= 0")):
            rc = main(["agv", "train-perception", "--out", str(tmp_path / "m"), "--max-seconds", bad])
            assert rc == 2 and what in capsys.readouterr().err
        rc = main(["agv", "train-perception", "--out", str(tmp_path / "m"), "--epochs", "0"])
        assert rc == 2 and "--epochs must be >= 1" in capsys.readouterr().err
    rc = main(["agv", "train-pilot", str(tmp_path), "--perception", str(tmp_path / "nope"), "--out", str(tmp_path / "p")])
    assert rc == 2 and "nope" in capsys.readouterr().err
    rc = main(["agv", "record", "--out", str(tmp_path / "r"), "--scenarios", "lane_bx"])
    assert rc == 2 and "lane_box" in capsys.readouterr().err
    rc = main(["agv", "record", "--out", str(tmp_path / "r"), "--pilot", str(tmp_path / "no_pilot")])
    assert rc == 2 and "no_pilot" in capsys.readouterr().err and not (tmp_path / "r").exists()
    from drivelab.agv import perception as P

    P.save(P.ObstacleNet(), P.PerceptionCard(threshold=0.9), tmp_path / "perc")
    rc = main(["agv", "set-perception", str(tmp_path), str(tmp_path / "perc")])  # not a pilot folder
    assert rc == 2 and PILOT_CARD in capsys.readouterr().err and not (tmp_path / "perception").exists()
    rc = main(["agv", "train-perception", "--out", str(tmp_path / "m"), "--recordings", str(tmp_path / "perc")])
    assert rc == 2 and "obstacles.csv" in capsys.readouterr().err and not (tmp_path / "m").exists()
    base = ["agv", "train-pilot", str(tmp_path), "--perception", str(tmp_path / "perc"), "--out", str(tmp_path / "p")]
    rc = main([*base, "--oversample-passing", "0", "--exclude-scenarios", "slow_vehicle"])
    assert rc == 2 and "--exclude-scenarios" in capsys.readouterr().err
    (tmp_path / "p" / "lane").mkdir(parents=True)
    rc = main(base)  # a lane network is there already: --resume or another folder, before any training
    assert rc == 2 and "--resume" in capsys.readouterr().err and not (tmp_path / "p" / "steering").exists()
    trace = ["agv", "trace", str(tmp_path / "no_pilot"), "--track", "2", "--out", str(tmp_path / "t.csv")]
    for args, what in (
        (["--scenario", "lane_bx"], "lane_box"),
        (["--scenario", "all"], "one scenario name"),
        (["--scenario", "lane_box", "--scenario-seed", "-1"], "scenario seeds"),
        (["--scenario", "lane_box", "--from-s", "5", "--until-s", "1"], "--until-s"),
        (["--scenario", "lane_box"], "no_pilot"),
    ):
        rc = main([*trace, *args])
        assert rc == 2 and what in capsys.readouterr().err and not (tmp_path / "t.csv").exists()


def test_the_threshold_is_chosen_on_validation_drives_and_refuses_held_out_ones() -> None:
    import torch

    from drivelab.agv import perception as P
    from drivelab.sim.simulator import SimConfig
    from drivelab.sim.world import WorldConfig

    torch.manual_seed(0)
    net = P.ObstacleNet().eval()  # untrained: about 0.5 everywhere, so a low threshold warns all the time
    cfg = SimConfig(world=WorldConfig(scenery=False))
    th, info = P.calibrate(net, [3], ["shoulder"], [0], cfg, thresholds=(0.01, 0.999), progress=False, max_seconds=6.0)
    rows = {r["threshold"]: r for r in info["table"]}
    assert rows[0.01]["false_warnings"] >= 1 and rows[0.999]["false_warnings"] == 0
    assert th == 0.999 and info["tracks"] == [3] and info["chosen"] == 0.999
    with pytest.raises(ConfigError, match="held out"):
        P.calibrate(net, [10020], ["shoulder"], [0], cfg, progress=False)
