import gymnasium as gym
import numpy as np
import pytest
import torch
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import DummyVecEnv

from drivelab.errors import ConfigError
from drivelab.rl.agents import DQNConfig, agent_spec
from drivelab.rl.dqn import DoubleDQN, build_model, check_replay_memory, replay_bytes
from drivelab.rl.envs import make_lane_follow
from drivelab.rl.networks import PaperCNN, paper_cnn_strides
from drivelab.sim.world import WorldConfig


def _params(module):
    return torch.cat([p.detach().flatten() for p in module.parameters()])


def test_target_network_differs_between_syncs_and_equals_the_online_network_right_after():
    spec = agent_spec("dqn-waypoints")
    env = DummyVecEnv([lambda: make_lane_follow(spec, track=3, world=WorldConfig(scenery=False))])
    k = 40
    model = build_model(
        spec,
        env,
        0,
        DQNConfig(buffer_size=500, learning_starts=5, train_freq=1, target_update_interval=k, net_arch=(32,), learning_rate=1e-3),
    )
    assert isinstance(model, DoubleDQN)
    assert model.q_net_target is not model.q_net  # a real copy (the source paper's code used the same object)
    seen = []

    class Watch(BaseCallback):
        def _on_step(self):
            return True

        def _on_rollout_end(self):  # after the step's target sync, before its gradient step
            seen.append((model._n_calls, torch.equal(_params(model.q_net), _params(model.q_net_target))))

    model.learn(total_timesteps=3 * k, callback=Watch())
    synced = [n for n, equal in seen if equal and n > 6]  # before learning_starts nothing trains
    assert synced == [k, 2 * k, 3 * k]  # equal right after each sync, different at every other step once training started
    assert all(not equal for n, equal in seen if 6 < n and n % k)


def test_replay_buffer_is_sized_and_checked_before_allocation():
    obs = gym.spaces.Dict({"image": gym.spaces.Box(0, 255, (84, 84, 3), np.uint8), "state": gym.spaces.Box(-1, 1, (3,), np.float32)})
    act = gym.spaces.Discrete(27)
    per = replay_bytes(obs, act, 1000, 1) / 1000
    assert 2 * 84 * 84 * 3 < per < 2 * 84 * 84 * 3 + 100  # uint8 images, stored twice (obs, next obs)
    with pytest.raises(ConfigError, match=r"replay buffer of 1,000,000 transitions .* lower --buffer to at most"):
        check_replay_memory(obs, act, 1_000_000, 1, limit_bytes=8 * 2**30)  # SB3's default of 10⁶ images: ~40 GiB
    assert check_replay_memory(obs, act, 10_000, 2, limit_bytes=8 * 2**30) < 2**30


def test_paper_cnn_strides_fit_the_input_size():
    assert paper_cnn_strides(84, 84) == (4, 2, 1) and paper_cnn_strides(480, 640) == (4, 4, 2)
    space = gym.spaces.Dict({"image": gym.spaces.Box(0, 255, (3, 84, 84), np.uint8), "state": gym.spaces.Box(-1, 1, (3,), np.float32)})
    net = PaperCNN(space)
    assert net.features_dim == 64 * 3 * 3 + 3
    out = net({"image": torch.zeros(2, 3, 84, 84), "state": torch.zeros(2, 3)})
    assert out.shape == (2, 579)
    big = PaperCNN(gym.spaces.Box(0, 255, (3, 480, 640), np.uint8))
    assert big.features_dim == 64 * 7 * 9
