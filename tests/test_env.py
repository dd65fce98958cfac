import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import drivelab
from drivelab.envs import DriveEnv
from drivelab.sim.world import WorldConfig


@pytest.mark.parametrize("kwargs", [
    dict(track=3, camera_size=(84, 84)),
    dict(track=3, cameras=("center", "left"), camera_size=(64, 48), state=True, waypoints=5, render_mode="rgb_array"),
    dict(track=3, cameras=(), state=True, waypoints=3),
])
def test_env_passes_both_checkers_without_warnings(kwargs):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env = gym.make("drivelab/Drive-v0", **kwargs)
        gym_check_env(env.unwrapped)
        sb3_check_env(env.unwrapped)


def test_reset_seed_picks_the_track_and_info_has_ground_truth():
    env = drivelab.make(camera_size=(84, 84), world=WorldConfig(scenery=False))
    obs, info = env.reset(seed=12)
    assert info["track"] == 12
    assert obs.shape == (84, 84, 3) and obs.dtype == np.uint8
    for key in ("lateral_offset_m", "heading_error_rad", "speed_mps", "progress_m", "lap", "off_road", "collision"):
        assert key in info
    _, info = env.reset(seed=10005)
    assert info["track"] == 10005
    _, info = env.reset(options={"track": 4})
    assert info["track"] == 4


def test_driving_straight_off_the_road_terminates_with_reason():
    env = drivelab.make(track=3, camera_size=(32, 32), world=WorldConfig(scenery=False))
    env.reset(seed=0)
    for _ in range(2000):
        _, reward, term, trunc, info = env.step(np.array([1.0, 1.0, -1.0], np.float32))  # full right lock
        if term:
            break
    assert term and info["end_reason"] == "off_road" and reward == -10.0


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


def test_invalid_env_arguments():
    with pytest.raises(ValueError, match="unknown camera name 'roof'"):
        DriveEnv(cameras=("roof",))
    with pytest.raises(ValueError, match="observation is empty"):
        DriveEnv(cameras=())
