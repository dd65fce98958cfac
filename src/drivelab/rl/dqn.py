"""DQN (with Double DQN), SAC and PPO from Stable-Baselines3; the replay buffers sized and checked before allocation.

SB3 supplies the replay buffer (uint8 images stay uint8), the ε schedule, Huber loss, gradient
clipping and the target network θ⁻ (a separate copy, synchronised every K env steps). It has
no Double DQN, so :class:`DoubleDQN` overrides ``train`` with the Double-DQN target.
"""

from __future__ import annotations

import os
from functools import partial
from typing import Any

import gymnasium as gym
import numpy as np
import torch
import torch.nn.functional as F
from stable_baselines3 import DQN, PPO, SAC
from stable_baselines3.common.buffers import DictReplayBuffer
from stable_baselines3.common.logger import Logger

from drivelab.errors import ConfigError
from drivelab.rl.agents import AgentSpec, DQNConfig, PPOConfig, SACConfig
from drivelab.rl.networks import EXTRACTORS, VectorExtractor


class LeanDQN(DQN):
    """SB3's DQN with its ε-greedy ``predict`` as SB3 has it, the greedy branch's forward pass called directly where the
    observation is a batch of vectors (no images): SB3's ``policy.predict`` deep-copies, checks and reshapes the batch
    first, ~0.2 ms a step, more than the network (the same random draws, the same network, the same actions)."""

    def predict(
        self,
        observation: np.ndarray | dict[str, np.ndarray],
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = False,
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...] | None]:
        batch = self._vector_batch(observation)
        if batch is None:
            return super().predict(observation, state, episode_start, deterministic)
        if not deterministic and np.random.rand() < self.exploration_rate:  # DQN.predict's draws, in its order
            return np.array([self.action_space.sample() for _ in range(len(batch[0]))]), state
        if self.policy.training:
            self.policy.set_training_mode(False)
        obs = {k: torch.from_numpy(v) for k, v in zip(self._vector_keys, batch, strict=True)}
        with torch.no_grad():
            scaled = self._scaled()
            if scaled is not None and all(v.dtype == torch.float32 for v in obs.values()):  # what the extractor would make
                q = mlp(self.q_net.q_net, torch.cat([obs[k] for k in scaled[0]], dim=1) / scaled[1])
            else:
                q = self.q_net(obs)
        return q.argmax(dim=1).numpy(), state

    def greedy_action(self, observation: dict[str, np.ndarray]) -> int:
        """The greedy action of one (unbatched) Dict observation, ``argmax q_net(observation)``: an RL pilot's decision."""
        batch = {k: np.asarray(v)[None] for k, v in observation.items()}
        if self._vector_batch(batch) is not None:
            return int(self.predict(batch, deterministic=True)[0][0])
        with torch.no_grad():
            tensor, _ = self.policy.obs_to_tensor(observation)
            return int(self.q_net(tensor).argmax(dim=1)[0])

    def _scaled(self) -> tuple[tuple[str, ...], torch.Tensor] | None:
        """:func:`_scaled_vectors` of the online network's extractor, looked up once per extractor."""
        extractor = self.q_net.features_extractor
        cached = self.__dict__.get("_scaled_of")
        if cached is None or cached[0] is not extractor:
            cached = self._scaled_of = (extractor, _scaled_vectors(extractor))
        return cached[1]

    def _vector_batch(self, observation: Any) -> list[np.ndarray] | None:
        """The arrays of a batch of Dict observations of 1-D boxes (what the vectorised env hands over), else None."""
        keys = getattr(self, "_vector_keys", None)
        if keys is None:
            space = self.observation_space
            parts = space.spaces.values() if isinstance(space, gym.spaces.Dict) else ()
            vector = bool(parts) and all(isinstance(s, gym.spaces.Box) and len(s.shape) == 1 for s in parts)
            keys = self._vector_keys = tuple(space.spaces) if vector else ()
            self._vector_sizes = tuple(space[k].shape[0] for k in keys)
        if not keys or not isinstance(observation, dict) or observation.keys() != set(keys):
            return None
        arrays = [observation[k] for k in keys]
        n = len(arrays[0]) if isinstance(arrays[0], np.ndarray) else -1
        if not all(isinstance(a, np.ndarray) and a.shape == (n, size) for a, size in zip(arrays, self._vector_sizes, strict=True)):
            return None
        return arrays


class DoubleDQN(LeanDQN):
    """DQN whose TD target takes the next action from the online network and its value from the target network.

    On vector observations (:class:`~drivelab.rl.networks.VectorExtractor`, which has no weights) a gradient step
    samples the replay as SB3 does — the same two random draws — but builds the scaled feature rows once per batch
    and feeds the networks' layers directly, instead of SB3's tensor copies and three passes through the extractor:
    ~25 % of the step, the same numbers to the bit (tests/rl/test_rl_speedups.py)."""

    def train(self, gradient_steps: int, batch_size: int = 100) -> None:
        self.policy.set_training_mode(True)
        self._update_learning_rate(self.policy.optimizer)
        vectors = self._vector_replay()
        losses = []
        for _ in range(gradient_steps):
            if vectors is not None:
                features, next_features, actions, rewards, dones = self._sample_features(batch_size, *vectors)
                online, target_net = partial(mlp, self.q_net.q_net), partial(mlp, self.q_net_target.q_net)
                discounts = self.gamma
            else:
                data = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)  # type: ignore[union-attr]
                features, next_features, actions = data.observations, data.next_observations, data.actions
                rewards, dones = data.rewards, data.dones
                online, target_net = self.q_net, self.q_net_target
                discounts = data.discounts if data.discounts is not None else self.gamma
            with torch.no_grad():
                next_a = online(next_features).argmax(dim=1, keepdim=True)
                next_q = torch.gather(target_net(next_features), 1, next_a)
                # dones are terminations only: SB3 stores time-limit truncations as not done
                target = rewards + (1 - dones) * discounts * next_q
            q = torch.gather(online(features), 1, actions.long())
            loss = F.smooth_l1_loss(q, target)
            losses.append(loss.item())
            self.policy.optimizer.zero_grad()
            loss.backward()
            clip_grad_norm(self.policy.parameters(), self.max_grad_norm)
            self.policy.optimizer.step()
        self._n_updates += gradient_steps
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/loss", float(np.mean(losses)))

    def _vector_replay(self) -> tuple[tuple[str, ...], torch.Tensor] | None:
        """(keys, scale) of the vector extractor where the fast sampling applies (SB3's own Dict replay of float32
        vectors, no VecNormalize), else None."""
        buf, scaled = self.replay_buffer, self._scaled()
        if type(buf) is not DictReplayBuffer or self._vec_normalize_env is not None or scaled is None:
            return None
        if set(scaled[0]) != set(buf.observations) or any(buf.observations[k].dtype != np.float32 for k in scaled[0]):
            return None
        return scaled

    def _sample_features(self, batch_size: int, keys: tuple[str, ...], scale: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """A batch as ``DictReplayBuffer.sample`` draws it, as (features, next features, actions, rewards, dones)."""
        buf = self.replay_buffer
        assert isinstance(buf, DictReplayBuffer)
        rows = np.random.randint(0, buf.buffer_size if buf.full else buf.pos, size=batch_size)
        envs = np.random.randint(0, high=buf.n_envs, size=(len(rows),))

        def features(store: dict[str, np.ndarray]) -> torch.Tensor:  # what _Scaled.forward makes of the sampled dict
            return torch.cat([torch.from_numpy(store[k][rows, envs, :]) for k in keys], dim=1) / scale

        dones = buf.dones[rows, envs] * (1 - buf.timeouts[rows, envs])
        return (
            features(buf.observations),
            features(buf.next_observations),
            torch.from_numpy(buf.actions[rows, envs]),
            torch.from_numpy(buf.rewards[rows, envs].reshape(-1, 1)),
            torch.from_numpy(dones).reshape(-1, 1),
        )


def _scaled_vectors(extractor: Any) -> tuple[tuple[str, ...], torch.Tensor] | None:
    """(keys, scale) of a :class:`VectorExtractor`, whose features are its float32 vectors concatenated and divided by
    the scale (no weights: the online and the target network make the same of a batch), else None."""
    if not isinstance(extractor, VectorExtractor) or not extractor.vectors.keys:
        return None
    return tuple(extractor.vectors.keys), extractor.vectors.scale


def mlp(layers: torch.nn.Sequential, x: torch.Tensor) -> torch.Tensor:
    """``layers(x)`` for SB3's MLPs (Linear and ReLU modules) as the functions their forward passes call, without the
    module calls' overhead (~15 us a pass of batch 1, a third of it); other modules are called."""
    for m in layers:
        if type(m) is torch.nn.Linear:
            x = F.linear(x, m.weight, m.bias)
        elif type(m) is torch.nn.ReLU and not m.inplace:
            x = F.relu(x)
        else:
            x = m(x)
    return x


def clip_grad_norm(parameters: Any, max_norm: float) -> None:
    """``torch.nn.utils.clip_grad_norm_`` without its multiplication by 1.0 when the norm is within ``max_norm`` (most
    steps; the product by 1.0 changes no bit): the same gradients."""
    params = [p for p in parameters if p.grad is not None]
    total = torch.nn.utils.get_total_norm([p.grad for p in params])
    if float(torch.clamp(max_norm / (total + 1e-6), max=1.0)) != 1.0:
        torch.nn.utils.clip_grads_with_norm_(params, max_norm, total)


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
        cls = DoubleDQN if hyper.double_dqn else LeanDQN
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
