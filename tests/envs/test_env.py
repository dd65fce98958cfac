import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import drivelab
from drivelab.envs import DriveEnv, EnvConfig, LaneFollowEnv, RewardConfig
from drivelab.envs.actions import DiscreteAction
from drivelab.envs.observations import observe_from
from drivelab.errors import ConfigError, UnknownNameError
from drivelab.sim.scenario import Obstacle, Scenario, ScenarioConfig
from drivelab.sim.world import WorldConfig
from drivelab.types import Observation

NO_SCENERY = WorldConfig(scenery=False)


@pytest.mark.parametrize(
    "env_id,kwargs",
    [
        ("drivelab/Drive-v0", dict(track=3, camera_size=(84, 84))),
        (
            "drivelab/Drive-v0",
            dict(track=3, cameras=("center", "left"), camera_size=(64, 48), state=True, waypoints=5, render_mode="rgb_array"),
        ),
        ("drivelab/Drive-v0", dict(track=3, cameras=(), state=True, waypoints=3, action="discrete", frame_skip=3)),
        ("drivelab/LaneFollow-v0", dict(track=3, vf="waypoints")),
        ("drivelab/LaneFollow-v0", dict(track=3, vf="flatten")),
        ("drivelab/LaneFollow-v0", dict(track=3, vf="waypoints", waypoints=0, curvature_ahead_m=(3.0,), action="cruise")),
        ("drivelab/LaneFollow-v0", dict(track=3, vf="image", image_size=(64, 48), action="continuous")),
    ],
)
def test_every_registered_env_passes_both_checkers_without_warnings(env_id, kwargs):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env = gym.make(env_id, **kwargs)
        gym_check_env(env.unwrapped)
        sb3_check_env(env.unwrapped)


def test_every_registered_id_is_checked_above():
    assert {i for i in gym.registry if i.startswith("drivelab/")} == {"drivelab/Drive-v0", "drivelab/LaneFollow-v0"}


def test_reset_seed_picks_the_track_and_info_has_ground_truth():
    env = drivelab.make(camera_size=(84, 84), world=NO_SCENERY)
    obs, info = env.reset(seed=12)
    assert info["track"] == 12
    assert obs.shape == (84, 84, 3) and obs.dtype == np.uint8
    for key in ("lateral_offset_m", "heading_error_rad", "speed_mps", "progress_m", "lap", "off_road", "collision", "reward_terms"):
        assert key in info
    _, info = env.reset(seed=10005)
    assert info["track"] == 10005
    _, info = env.reset(options={"track": 4})
    assert info["track"] == 4
    obs, _, _, _, info = env.step([0.5, 0.0, 0.0])  # the README's example: a plain list
    assert info["lateral_offset_m"] == pytest.approx(0.0, abs=0.05) and info["speed_mps"] > 0


def test_driving_straight_off_the_road_terminates_with_reason():
    env = drivelab.make(track=3, camera_size=(32, 32), world=NO_SCENERY)
    env.reset(seed=0)
    for _ in range(2000):
        _, reward, term, trunc, info = env.step(np.array([1.0, 1.0, -1.0], np.float32))  # full right lock
        if term:
            break
    assert term and info["end_reason"] == "off_road" and reward == -10.0 and info["reward_terms"] == {"crash": -10.0}


def test_reward_is_the_sum_of_its_named_terms():
    env = LaneFollowEnv(track=3, world=NO_SCENERY)
    env.reset(seed=0)
    seen = set()
    for i in range(40):
        _, reward, term, trunc, info = env.step(14 if i < 20 else 16)  # straight full throttle, then a little right
        assert reward == pytest.approx(sum(info["reward_terms"].values()))
        seen |= set(info["reward_terms"])
    assert {"progress", "center", "heading"} <= seen
    custom = LaneFollowEnv(track=3, world=NO_SCENERY, reward=RewardConfig(progress=2.0, center=0.0, heading=0.0, crash=-1.0, lap=0.0))
    custom.reset(seed=0)
    _, reward, _, _, info = custom.step(14)
    assert set(info["reward_terms"]) == {"progress"} and reward > 0


def test_dict_observation_state_matches_info():
    env = drivelab.make(track=2, cameras=("center",), camera_size=(40, 30), state=True, waypoints=4)
    obs, info = env.reset(seed=0)
    for _ in range(10):
        obs, r, term, trunc, info = env.step(np.array([0.5, 0.1, 0.0], np.float32))
    v, d, phi = obs["state"]
    assert v == pytest.approx(info["speed_mps"], abs=1e-5)
    assert d == pytest.approx(info["lateral_offset_m"], abs=1e-5)
    assert phi == pytest.approx(info["heading_error_rad"], abs=1e-5)
    assert obs["waypoints"].shape == (8,) and obs["center"].shape == (30, 40, 3)


def test_discrete_table_maps_to_the_documented_controls():
    table = DiscreteAction().table()
    assert len(table) == 27
    steer = [-1.0, -0.75, -0.5, -0.25, 0.0, 0.25, 0.5, 0.75, 1.0]
    for i, c in enumerate(table):
        assert (c.steering, c.throttle, c.brake) == (steer[i // 3], [0.0, 0.5, 1.0][i % 3], 0.0)
    assert (table[0].steering, table[0].throttle) == (-1.0, 0.0) and (table[14].steering, table[14].throttle) == (0.0, 1.0)
    small = DiscreteAction(steering=(-0.5, 0.5), throttle=(0.3,))
    assert small.space().n == 2 and small.to_controls(1).steering == 0.5
    with pytest.raises(ValueError, match=r"outside \[0, 2\)"):
        small.to_controls(2)
    env = LaneFollowEnv(track=3, world=NO_SCENERY)
    env.reset(seed=0)
    env.step(26)  # full right, full throttle
    assert env.sim.ground_truth.steering == 1.0 and env.sim.ground_truth.throttle == 1.0


def test_frame_skip_repeats_the_action_and_sums_the_reward():
    one = LaneFollowEnv(track=3, world=NO_SCENERY, frame_skip=1, random_start=False)
    three = LaneFollowEnv(track=3, world=NO_SCENERY, frame_skip=3, random_start=False)
    one.reset(seed=0)
    three.reset(seed=0)
    total = sum(one.step(14)[1] for _ in range(3))
    _, r3, _, _, info = three.step(14)
    assert r3 == pytest.approx(total) and info["time_s"] == pytest.approx(3 / 30)


def test_lane_follow_time_limit_truncates_and_off_lane_terminates():
    env = LaneFollowEnv(track=3, world=NO_SCENERY, time_limit_s=1.0)
    env.reset(seed=0)
    for _ in range(100):
        _, _, term, trunc, info = env.step(13)
        if term or trunc:
            break
    assert trunc and not term and info["end_reason"] == "time_limit"
    env = LaneFollowEnv(track=3, world=NO_SCENERY)
    env.reset(seed=0)
    for _ in range(300):
        _, r, term, trunc, info = env.step(2)  # full left lock
        if term or trunc:
            break
    assert term and info["end_reason"] == "off_lane" and abs(info["lateral_offset_m"]) > 1.0
    assert info["reward_terms"]["crash"] == -20.0 and r < -19.0  # the crash step pays only the crash term


def test_lane_follow_draws_training_tracks_deterministically_from_its_pool():
    def tracks(seed):  # which tracks only: their ground drawn at 1 m/px (8 worlds built: seconds each at 0.08 m/px)
        env = LaneFollowEnv(world=WorldConfig(scenery=False, texture_m_per_px=1.0), track_pool=2, pool_refresh_episodes=3)
        out = [env.reset(seed=seed)[1]["track"]]
        out += [env.reset()[1]["track"] for _ in range(5)]
        return out

    a = tracks(1)
    assert a == tracks(1) and all(0 <= t < 10_000 for t in a) and len(set(a)) >= 2


def test_scenario_option_places_obstacles_and_the_next_reset_clears_them():
    env = LaneFollowEnv(track=3, world=NO_SCENERY, random_start=False)
    env.reset(seed=0)
    lane = env.sim.track.lane_offset_m
    env.reset(options={"scenario": Scenario("wall", (Obstacle("box", 12.0, lane),))})
    for _ in range(200):
        _, r, term, trunc, info = env.step(14)
        if term or trunc:
            break
    assert info["end_reason"] == "collision" and info["reward_terms"]["crash"] == -20.0
    env.reset(options={"scenario": ScenarioConfig(name="random", seed=1, obstacles=3)})
    assert len(env.sim.scenario) == 3
    env.reset()
    assert len(env.sim.scenario) == 0


def test_observation_types_rebuild_the_env_observation_from_a_pilot_observation():
    env = LaneFollowEnv(track=3, vf="image", image_size=(48, 32), world=NO_SCENERY)
    obs, _ = env.reset(seed=0)
    for _ in range(5):
        obs, *_ = env.step(13)
    sim = env.sim
    frame = sim.render_camera("center")
    assert frame.shape == (160, 320, 3)  # rendered at the rig's size, shrunk by the observation
    pilot_obs = Observation(
        frames={"center": frame}, speed_mps=sim.ground_truth.speed_mps, time_s=sim.time_s, ground_truth=sim.ground_truth, track=sim.track
    )
    rebuilt = observe_from(env.observation_type, pilot_obs)
    assert np.array_equal(rebuilt["image"], obs["image"]) and np.array_equal(rebuilt["state"], obs["state"])


def test_invalid_env_arguments_name_the_field_and_valid_values():
    with pytest.raises(ValueError, match="unknown camera name 'roof'"):
        DriveEnv(cameras=("roof",))
    with pytest.raises(ValueError, match="observation is empty"):
        DriveEnv(cameras=())
    with pytest.raises(UnknownNameError, match="unknown action type 'joystick'; valid: continuous, cruise, discrete"):
        EnvConfig(action="joystick")
    with pytest.raises(ConfigError, match="EnvConfig.frame_skip must be an integer >= 1"):
        EnvConfig(frame_skip=0)
    with pytest.raises(ConfigError, match=r"EnvConfig.camera_size must be \(width, height\)"):
        EnvConfig(camera_size=(84,))
    with pytest.raises(UnknownNameError, match="unknown DriveEnv argument 'camera_sizes'"):
        DriveEnv(camera_sizes=(84, 84))
    with pytest.raises(UnknownNameError, match="unknown visual features"):
        LaneFollowEnv(vf="lidar")
    with pytest.raises(ConfigError, match="DiscreteAction.steering"):
        EnvConfig(action="discrete", steering_values=(2.0,))
    with pytest.raises(UnknownNameError, match="unknown reset option 'trak'"):
        LaneFollowEnv(track=3, world=NO_SCENERY).reset(options={"trak": 1})


def test_heading_term_uses_the_documented_feature():
    terms = LaneFollowEnv(track=3, world=NO_SCENERY, random_start=False, frame_skip=1)
    terms.reset(seed=0)
    terms.sim.reset(s_m=0.0, heading_offset_rad=0.3)
    _, _, _, _, info = terms.step(12)
    assert info["reward_terms"]["heading"] == pytest.approx(-0.5 * (1 - math.cos(info["heading_error_rad"])))


def test_cruise_action_steers_and_holds_the_chosen_target_speed():
    env = LaneFollowEnv(
        track=3,
        world=NO_SCENERY,
        action="cruise",
        steering_values=(-0.2, 0.0, 0.2),
        speed_values_mps=(2.0, 4.5),
        random_start=False,
        max_lateral_offset_m=None,
        terminate_off_road=False,
    )
    assert env.action_space.n == 6 and env.action_type.target(3) == (0.0, 4.5) and env.action_type.target(4) == (0.2, 2.0)
    env.reset(seed=0)
    for _ in range(150):  # 10 s at the 4.5 m/s target
        _, _, _, _, info = env.step(3)
    assert info["speed_mps"] == pytest.approx(4.5, abs=0.15) and info["steering"] == 0.0
    braked = False
    for _ in range(150):  # then 10 s at 2 m/s: the cruise control brakes
        _, _, _, _, info = env.step(2)
        braked |= info["brake"] > 0
    assert braked and info["speed_mps"] == pytest.approx(2.0, abs=0.15)
    c = env.action_type.to_controls(5, speed_mps=1.0)
    assert (c.steering, c.throttle, c.brake) == (0.2, 1.0, 0.0)
    with pytest.raises(ValueError, match=r"outside \[0, 6\)"):
        env.action_type.to_controls(6)


def test_curvature_observation_is_the_lane_curvature_ahead_left_positive():
    env = LaneFollowEnv(track=3, world=NO_SCENERY, curvature_ahead_m=(0.0, 10.0))
    obs, info = env.reset(seed=0)
    assert env.observation_space["curvature"].shape == (2,) and set(obs) == {"waypoints", "state", "curvature"}
    track = env.sim.track
    for _ in range(30):
        obs, _, _, _, info = env.step(13)
        want = track.lane_curvature_inv_m(info["s_m"] + np.array([0.0, 10.0]))
        assert np.allclose(obs["curvature"], want, atol=1e-6)
    assert info["lane_curvature_inv_m"] == pytest.approx(float(obs["curvature"][0]), abs=2e-3)  # the same sign as the ground truth
    with pytest.raises(ConfigError, match="distances_m"):
        LaneFollowEnv(track=3, curvature_ahead_m=(-1.0,))
