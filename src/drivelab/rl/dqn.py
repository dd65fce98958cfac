"""DQN (with Double DQN), SAC and PPO from Stable-Baselines3; the replay buffers sized and checked before allocation.

SB3 supplies the replay buffer (uint8 images stay uint8), the ε schedule, Huber loss, gradient
clipping and the target network θ⁻ (a separate copy, synchronised every K env steps). It has
no Double DQN, so :class:`DoubleDQN` overrides ``train`` with the Double-DQN target.
"""

from __future__ import annotations

import os
from typing import Any

import gymnasium as gym
import numpy as np
import torch
import torch.nn.functional as F
from stable_baselines3 import DQN, PPO, SAC
from stable_baselines3.common.logger import Logger

from drivelab.errors import ConfigError
from drivelab.rl.agents import AgentSpec, DQNConfig, PPOConfig, SACConfig
from drivelab.rl.networks import EXTRACTORS


class DoubleDQN(DQN):
    """DQN whose TD target takes the next action from the online network and its value from the target network."""

    def train(self, gradient_steps: int, batch_size: int = 100) -> None:
        self.policy.set_training_mode(True)
        self._update_learning_rate(self.policy.optimizer)
        losses = []
        for _ in range(gradient_steps):
            data = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)  # type: ignore[union-attr]
            discounts = data.discounts if data.discounts is not None else self.gamma
            with torch.no_grad():
                next_a = self.q_net(data.next_observations).argmax(dim=1, keepdim=True)
                next_q = torch.gather(self.q_net_target(data.next_observations), 1, next_a)
                # dones are terminations only: SB3 stores time-limit truncations as not done
                target = data.rewards + (1 - data.dones) * discounts * next_q
            q = torch.gather(self.q_net(data.observations), 1, data.actions.long())
            loss = F.smooth_l1_loss(q, target)
            losses.append(loss.item())
            self.policy.optimizer.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(self.policy.parameters(), self.max_grad_norm)
            self.policy.optimizer.step()
        self._n_updates += gradient_steps
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/loss", float(np.mean(losses)))


def _space_bytes(space: gym.Space) -> int:
    if isinstance(space, gym.spaces.Dict):
        return sum(_space_bytes(s) for s in space.spaces.values())
    return int(np.prod(space.shape or (1,))) * np.dtype(space.dtype).itemsize


def replay_bytes(observation_space: gym.Space, action_space: gym.Space, buffer_size: int, n_envs: int) -> int:
    """What SB3's replay buffer allocates: observations and next observations, actions, rewards, dones, timeouts."""
    per = 2 * _space_bytes(observation_space) + _space_bytes(action_space) + 4 + 4 + 4
    if isinstance(action_space, gym.spaces.Discrete):
        per += 8 - _space_bytes(action_space)  # stored as int64
    per_env = buffer_size // n_envs + 1
    return per * per_env * n_envs


def available_memory_bytes() -> int:
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return int(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_AVPHYS_PAGES"))


def check_replay_memory(
    observation_space: gym.Space, action_space: gym.Space, buffer_size: int, n_envs: int, limit_bytes: int | None = None
) -> int:
    """Fail before allocating a buffer larger than ``limit_bytes`` (default: half the available memory)."""
    need = replay_bytes(observation_space, action_space, buffer_size, n_envs)
    limit = limit_bytes if limit_bytes is not None else available_memory_bytes() // 2
    if need > limit:
        per = need / max(buffer_size, 1)
        raise ConfigError(
            f"the replay buffer of {buffer_size:,} transitions × {per / 1024:.1f} KB = {need / 2**30:.2f} GiB "
            f"exceeds the limit of {limit / 2**30:.2f} GiB (half the available memory); "
            f"lower --buffer to at most {int(limit / per):,}"
        )
    return need


def build_model(
    spec: AgentSpec,
    env: Any,
    seed: int,
    hyper: DQNConfig | SACConfig | PPOConfig,
    pretrained: str | None = None,
    freeze: bool = True,
    memory_limit_bytes: int | None = None,
) -> DQN | SAC | PPO:
    """The SB3 model of an agent on a vectorised env (replay size checked first)."""
    if hasattr(hyper, "buffer_size"):
        check_replay_memory(env.observation_space, env.action_space, hyper.buffer_size, env.num_envs, memory_limit_bytes)
    dict_obs = isinstance(env.observation_space, gym.spaces.Dict)
    policy_kwargs: dict[str, Any] = {"net_arch": list(hyper.net_arch)}
    extractor = spec.extractor
    if extractor == "pilotnet" and dict_obs and "image" not in env.observation_space.spaces:
        extractor = "vector"  # a frozen trunk's features were computed in the env (drivelab.rl.envs.PilotNetFeatures)
    if extractor is not None:
        policy_kwargs["features_extractor_class"] = EXTRACTORS[extractor]
        if extractor == "pilotnet":
            policy_kwargs["features_extractor_kwargs"] = {"pretrained": pretrained, "freeze": freeze}
    policy = "MultiInputPolicy" if dict_obs else ("CnnPolicy" if len(env.observation_space.shape) == 3 else "MlpPolicy")
    # what every algorithm takes; the off-policy ones also their replay
    base: dict[str, Any] = dict(
        policy=policy, env=env, learning_rate=hyper.learning_rate, batch_size=hyper.batch_size, gamma=hyper.gamma,
        policy_kwargs=policy_kwargs, seed=seed, verbose=0, device="cpu",
    )  # fmt: skip
    if isinstance(hyper, PPOConfig):
        model = PPO(
            **base,
            n_steps=hyper.n_steps,
            n_epochs=hyper.n_epochs,
            gae_lambda=hyper.gae_lambda,
            clip_range=hyper.clip_range,
            ent_coef=hyper.ent_coef,
            vf_coef=hyper.vf_coef,
            max_grad_norm=hyper.max_grad_norm,
        )
        model.set_logger(Logger(folder=None, output_formats=[]))
        return model
    common = dict(
        **base,
        buffer_size=hyper.buffer_size,
        learning_starts=hyper.learning_starts,
        train_freq=hyper.train_freq,
        gradient_steps=hyper.gradient_steps,
    )
    if isinstance(hyper, DQNConfig):
        cls = DoubleDQN if hyper.double_dqn else DQN
        model = cls(
            **common,
            target_update_interval=hyper.target_update_interval,
            exploration_fraction=hyper.exploration_fraction,
            exploration_initial_eps=hyper.exploration_initial_eps,
            exploration_final_eps=hyper.exploration_final_eps,
            max_grad_norm=hyper.max_grad_norm,
        )
    else:
        model = SAC(**common, tau=hyper.tau)
    # SB3's learn() otherwise configures a logger of its own, which creates an empty /tmp/SB3-<date> folder on every
    # call (stable_baselines3.common.logger.configure): the run folder has its own records, so log to nowhere
    model.set_logger(Logger(folder=None, output_formats=[]))
    return model
