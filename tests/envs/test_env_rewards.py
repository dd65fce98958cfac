"""The reward pays for driving the lane at the speed limit: standing still, reversing, weaving, leaving the road
and driving too fast all earn less."""

import math

import numpy as np
import pytest

from drivelab.envs import LaneFollowEnv
from drivelab.envs.lane_follow import SPEED_LIMIT_MPS
from drivelab.sim.world import WorldConfig
from drivelab.types import MPH_TO_MPS

STEPS = 240  # 32 s of simulated time at frame_skip 4


def _lane_steering(d_m: float, phi_rad: float) -> float:
    """A P controller: steer right (+) when the car is left of the lane (d > 0) or points left (φ > 0)."""
    return float(np.clip(0.6 * d_m + 1.8 * phi_rad, -1.0, 1.0))


def _episode_return(policy: str, speed_mps: float = SPEED_LIMIT_MPS) -> float:
    env = LaneFollowEnv(
        track=3, world=WorldConfig(scenery=False), action="continuous", frame_skip=4, random_start=False, time_limit_s=STEPS * 4 / 30
    )
    env.reset(seed=0)
    if policy == "reverse":  # turned around on the lane: driving it the wrong way
        env.sim.reset(s_m=200.0, heading_offset_rad=math.pi)
    total = 0.0
    for i in range(STEPS):
        gt = env.sim.ground_truth
        throttle = 0.5 if gt.speed_mps < speed_mps else 0.0  # holds the speed within ~0.1 m/s
        if policy == "lane":
            a = [throttle, _lane_steering(gt.lateral_offset_m, gt.heading_error_rad), 0.0]
        elif policy == "still":
            a = [0.0, 0.0, 1.0]
        elif policy == "reverse":  # the same controller, seen from a car pointing backwards
            a = [throttle, _lane_steering(-gt.lateral_offset_m, (gt.heading_error_rad % (2 * math.pi)) - math.pi), 0.0]
        elif policy == "weave":  # swings across the lane (|d| up to ~0.8 m) without leaving it
            target = 0.7 * math.sin(2 * math.pi * i / 20)
            a = [throttle, _lane_steering(gt.lateral_offset_m - target, gt.heading_error_rad), 0.0]
        else:  # "off_road": full right lock
            a = [throttle, 1.0, 0.0]
        _, r, term, trunc, info = env.step(np.array(a, np.float32))
        total += r
        if term or trunc:
            break
    if policy == "lane":
        assert info["end_reason"] == "time_limit" and info["progress_m"] > 0.8 * speed_mps * STEPS * 4 / 30
    if policy == "weave":
        assert info["end_reason"] == "time_limit"  # it stayed in the lane the whole time
    return total


def test_driving_the_lane_earns_more_than_standing_still_reversing_weaving_or_leaving_the_road():
    returns = {p: _episode_return(p) for p in ("lane", "still", "reverse", "weave", "off_road")}
    assert returns["still"] == pytest.approx(-20.0, abs=1e-3)  # nothing earned, then stalled after 10 s: the crash penalty
    assert returns["reverse"] < 0 and returns["off_road"] < 0
    for other in ("still", "reverse", "weave", "off_road"):
        assert returns["lane"] > returns[other] + 5.0, returns


def test_driving_faster_than_the_speed_limit_earns_less():
    at_limit, fast = _episode_return("lane"), _episode_return("lane", speed_mps=20 * MPH_TO_MPS)
    assert at_limit > fast + 20.0, (at_limit, fast)
    env = LaneFollowEnv(track=3, world=WorldConfig(scenery=False), random_start=False, frame_skip=1)
    env.reset(seed=0)
    terms = {}
    for _ in range(150):  # straight ahead at half throttle: ~15 mph after 5 s
        _, r, _, _, info = env.step(13)
        terms = info["reward_terms"]
        assert r == pytest.approx(sum(terms.values()))
    v = info["speed_mps"]
    assert v > SPEED_LIMIT_MPS + 1 and terms["overspeed"] == pytest.approx(-2.0 * (v - SPEED_LIMIT_MPS) / (30 * MPH_TO_MPS))


def test_standing_still_ends_the_episode_as_a_stall_unless_an_obstacle_blocks_the_path():
    from drivelab.sim.scenario import Obstacle, Scenario

    def still_episode(box_ahead=False):
        env = LaneFollowEnv(track=3, world=WorldConfig(scenery=False), action="continuous", random_start=False, frame_skip=2)
        env.reset(seed=0)
        if box_ahead:
            box = Scenario("box ahead", (Obstacle("box", s_m=12.0, lateral_m=env.sim.track.lane_offset_m),))
            env.reset(seed=0, options={"scenario": box})
        for _ in range(200):  # 13.3 s
            _, r, term, trunc, info = env.step(np.array([0.0, 0.0, 1.0], np.float32))
            if term or trunc:
                return info, r
        return info, r

    info, r = still_episode()
    assert info["end_reason"] == "stalled" and r == pytest.approx(-20.0)
    assert info["time_s"] == pytest.approx(10.0, abs=0.1)
    info, _ = still_episode(box_ahead=True)
    assert info["end_reason"] is None  # waiting before a box in the lane is no stall
