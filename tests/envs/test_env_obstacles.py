"""LaneFollow-v0 with obstacles: scenarios per episode, what the agent sees of them, and a reward that lets it pass and come back."""

import warnings
from dataclasses import replace

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

from drivelab.envs import LaneFollowEnv
from drivelab.envs.observations import observe_from
from drivelab.errors import ConfigError, UnknownNameError
from drivelab.sim.scenario import Obstacle, Scenario
from drivelab.sim.world import WorldConfig
from drivelab.types import Observation

NO_SCENERY = WorldConfig(scenery=False)
AVOID = dict(scenarios=("lane_box", "stopped_car", "shoulder"), obstacles_ahead=3, passing_zone_m=(30.0, 20.0), action="cruise")


def _env(**kw):
    return LaneFollowEnv(**{"track": 3, "world": NO_SCENERY, **AVOID, **kw})


def test_the_obstacle_env_passes_both_checkers_without_warnings():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env = _env()
        gym_check_env(env, skip_render_check=True)
        sb3_check_env(env, warn=True)


def test_each_episode_draws_a_named_scenario_with_a_training_seed_and_starts_its_route():
    env = _env(random_start=True)
    seen = set()
    for i in range(12):
        _, info = env.reset(seed=i)
        sc = env.sim.scenario
        assert sc.name in AVOID["scenarios"] and sc.seed < 10000
        assert info["progress_m"] == 0.0 and env.sim.ground_truth.s_m == pytest.approx(0.0, abs=1e-6)  # the route starts at s = 0
        seen.add(sc.name)
    assert seen == set(AVOID["scenarios"])
    env.reset(seed=3)
    again = _env(random_start=True)
    again.reset(seed=3)
    assert again.sim.scenario == env.sim.scenario  # the same seed, the same obstacles


def test_the_obstacles_observation_is_the_nearest_obstacles_relative_to_the_car():
    env = _env()
    env.reset(seed=0)
    lane = env.sim.track.lane_offset_m
    box = Obstacle("box", 20.0, lane + 0.4)
    far = Obstacle("cone", 70.0, lane)  # beyond the 40 m range
    obs, _ = env.reset(options={"scenario": Scenario("two", (box, far))})
    o = obs["obstacles"].reshape(3, 5)
    car_half_m = env.sim.config.vehicle.length_m / 2
    assert o[0, 0] == 1.0 and o[0, 1] == pytest.approx(20.0 - 0.5 * box.size[0] - car_half_m, abs=0.3)
    assert o[0, 2] == pytest.approx(0.4, abs=0.05) and o[0, 3] > 0.2 and o[0, 4] == 0.0
    assert list(o[1]) == [0.0, 40.0, 0.0, 0.0, 0.0] and list(o[2]) == [0.0, 40.0, 0.0, 0.0, 0.0]  # empty slots
    # an RL pilot in the drive loop rebuilds the same observation from the scenario it is given
    sim = env.sim
    pilot_obs = Observation(frames={}, speed_mps=0.0, time_s=0.0, ground_truth=sim.ground_truth, track=sim.track, scenario=sim.scenario)
    assert np.array_equal(observe_from(env.observation_type, pilot_obs)["obstacles"], obs["obstacles"])


def _drive_left_of(env, lateral_m: float, steps: int, from_s_m: float = 12.0):
    """Keep the lane center up to ``from_s_m``, then hold ``lateral_m`` (a P controller on d, φ); returns the infos."""
    infos = []
    steering = np.asarray(env.config.steering_values)
    for _ in range(steps):
        gt = env.sim.ground_truth
        target = lateral_m if gt.s_m > from_s_m else 0.0
        want = float(np.clip(0.5 * (gt.lateral_offset_m - target) + 1.5 * gt.heading_error_rad, -0.6, 0.6))
        a = int(np.argmin(np.abs(steering - want)))  # one cruise speed (10 mph): the action is the steering index
        _, _, term, trunc, info = env.step(a)
        infos.append(info)
        if term or trunc:
            break
    return infos


def test_passing_an_obstacle_in_the_lane_is_not_an_off_lane_end_and_pays_no_center_term_until_it_is_behind():
    env = _env()
    env.reset(seed=0)
    lane = env.sim.track.lane_offset_m
    env.reset(options={"scenario": Scenario("box", (Obstacle("box", 40.0, lane),))})
    infos = _drive_left_of(env, -1.6 * lane, 500)  # into the other lane (left of the car's lane center), past the box
    passing = [i for i in infos if abs(i["lateral_offset_m"]) > 1.0 and i["s_m"] < 55.0]
    assert passing and all("center" not in i["reward_terms"] for i in passing)
    assert infos[-1]["end_reason"] == "off_lane" and infos[-1]["s_m"] > 40.0 + 15.0  # ended only once the box was 20 m behind
    plain = _env(scenarios=(), random_start=False)
    plain.reset(seed=0)
    infos = _drive_left_of(plain, -1.6 * lane, 200)
    assert infos[-1]["end_reason"] == "off_lane" and infos[-1]["progress_m"] < 25.0  # without an obstacle the lane is the lane


def test_bad_obstacle_settings_are_clear_errors():
    with pytest.raises(UnknownNameError, match="lane_bx.*valid: .*lane_box"):
        _env(scenarios=("lane_bx",))
    with pytest.raises(ConfigError, match="obstacles_ahead must be an integer in"):
        _env(obstacles_ahead=-1)
    with pytest.raises(ConfigError, match="passing_zone_m must be None or"):
        _env(passing_zone_m=(30.0,))


def test_the_clearance_term_pays_for_passing_closer_than_half_a_metre_and_only_then():
    from drivelab.envs.lane_follow import lane_follow_reward
    from drivelab.sim.avoidance import footprint_half

    def pass_at(lateral_m):
        env = _env(reward=replace(lane_follow_reward(), clearance=-0.5))
        env.reset(seed=0)
        box = Obstacle("box", 40.0, env.sim.track.lane_offset_m)
        env.reset(options={"scenario": Scenario("box", (box,))})
        infos = _drive_left_of(env, lateral_m, 300)
        half_gap_m = footprint_half(box)[1] + env.sim.config.vehicle.width_m / 2
        return infos, half_gap_m

    infos, half_gap_m = pass_at(-1.6 * -1.85)  # 2.96 m left of the lane center: well clear of the box
    assert not any("clearance" in i["reward_terms"] for i in infos)

    def clearance_paid(gap_m):
        infos, _ = pass_at(half_gap_m + gap_m)
        assert infos[-1]["end_reason"] != "collision"
        return sum(i["reward_terms"].get("clearance", 0.0) for i in infos)

    closer, close = clearance_paid(-0.1), clearance_paid(0.1)  # the P controller settles ~0.2 m wider than asked
    assert closer < close < 0.0  # inside the 0.5 m clearance it costs, the more the closer


def test_a_scenario_that_asks_for_a_stop_ends_once_the_car_has_stood_before_the_obstacle():
    """road_blocked's route ends before the obstacles: the env does not end it there (the stop is the test), and ends
    it, truncated, once the car has stood ``stop_wait_s`` before them; a car that drives on into them collides."""
    from drivelab.sim.expert import ExpertConfig, ExpertDriver

    results = {}
    for stops in (True, False):
        env = _env(scenarios=("road_blocked",), action="continuous", time_limit_s=90.0)
        env.reset(seed=0)
        sim = env.sim
        expert = ExpertDriver(sim.track, ExpertConfig(speed_mph=9.0), 0, vehicle=sim.config.vehicle, dt_s=sim.config.dt_s)
        first_m = min(o.s_m for o in sim.scenario.obstacles)
        term = trunc = False
        while not (term or trunc):
            c, _ = expert.act(sim.ground_truth)
            near = first_m - sim.ground_truth.s_m < 12.0
            action = np.array([0.0, c.steering, 1.0] if stops and near else [c.throttle, c.steering, c.brake], np.float32)
            _, _, term, trunc, info = env.step(action)
        results[stops] = (info["end_reason"], term, trunc, info["progress_m"], sim.scenario.route_m)
    reason, term, trunc, progress, route = results[True]
    assert (reason, term, trunc) == ("stood_before_obstacle", False, True)
    assert progress > route - 10.0  # it drove (nearly) the whole route first, and was not ended at its end
    assert results[False][0] == "collision"
