"""Environment factories for the agents: LaneFollow-v0 as each agent sees it, vectorised, or a foreign gymnasium id."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from drivelab.envs import EnvConfig, LaneFollowEnv, lane_follow_config
from drivelab.rl.agents import AgentSpec
from drivelab.rl.foreign import make_foreign

# torch, Stable-Baselines3 and the cloned model are imported where they are used: the RL pilot imports this module.

#: PilotNet's input after drivelab's preprocessing (crop rows 60–135 of the 320×160 frame, 66×200, YUV)
PILOTNET_IMAGE_SHAPE = (66, 200, 3)


def pilotnet_input(image_rgb: np.ndarray) -> np.ndarray:
    """The preprocessing a cloned PilotNet was trained with, on one center frame (320×160 RGB)."""
    from drivelab.data.preprocess import preprocess

    return preprocess(image_rgb)


class PilotNetInput(gym.ObservationWrapper):
    """``pretrained`` visual features: the env's rig-size center image replaced by PilotNet's input (66×200 YUV uint8).

    The network's trunk runs in the agent (:class:`drivelab.rl.networks.PilotNetTrunk`), so it can be
    frozen or fine-tuned; the replay buffer stores the 40 KB input per transition, not the 150 KB frame.
    """

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        spaces = dict(env.observation_space.spaces)
        spaces["image"] = gym.spaces.Box(0, 255, PILOTNET_IMAGE_SHAPE, np.uint8)
        self.observation_space = gym.spaces.Dict(spaces)

    def observation(self, observation: dict[str, Any]) -> dict[str, Any]:
        return transform_observation("pretrained", observation)


#: the observation key of a frozen cloned trunk's features (:class:`PilotNetFeatures`)
FEATURES_KEY = "pilotnet"


class FrozenTrunk:
    """A cloned PilotNet's convolutional trunk, frozen (eval mode: dropout off), as a fixed feature map of a center frame.

    ``features(frame)`` = ``PilotNet.feature_vector`` of the frame after the model's preprocessing: 1152
    float32 values. A frozen trunk's features never change, so they are computed once per observation
    (in the env, and in the RL pilot) instead of at every gradient step for every sampled transition:
    the replay buffer holds 4.6 KB of features instead of a 40 KB image, and the learner is an MLP.
    """

    def __init__(self, model_dir: str | Path) -> None:
        import torch

        from drivelab.cloning.train import load_model

        self.net = load_model(model_dir)[0].eval()
        with torch.no_grad():
            self.size = int(self.net.feature_vector(torch.zeros(1, 3, *PILOTNET_IMAGE_SHAPE[:2])).shape[1])

    def features(self, image_rgb: np.ndarray) -> np.ndarray:
        import torch

        x = np.ascontiguousarray(pilotnet_input(image_rgb).transpose(2, 0, 1))[None]
        with torch.no_grad():
            return self.net.feature_vector(torch.from_numpy(x))[0].numpy().astype(np.float32)

    def space(self) -> gym.spaces.Box:
        return gym.spaces.Box(-np.inf, np.inf, (self.size,), np.float32)

    def observe(self, observation: dict[str, Any]) -> dict[str, Any]:
        out = {k: v for k, v in observation.items() if k != "image"}
        out[FEATURES_KEY] = self.features(observation["image"])
        return out


class PilotNetFeatures(gym.ObservationWrapper):
    """``pretrained`` visual features with a frozen trunk: the env's center image replaced by the trunk's 1152 features."""

    def __init__(self, env: gym.Env, model_dir: str | Path) -> None:
        super().__init__(env)
        self.trunk = FrozenTrunk(model_dir)
        spaces = {k: v for k, v in env.observation_space.spaces.items() if k != "image"}
        spaces[FEATURES_KEY] = self.trunk.space()
        self.observation_space = gym.spaces.Dict(spaces)

    def observation(self, observation: dict[str, Any]) -> dict[str, Any]:
        return self.trunk.observe(observation)


def transform_observation(vf: str, observation: dict[str, Any]) -> dict[str, Any]:
    """What the agent's wrappers do to the env's observation (the RL pilot applies the same)."""
    if vf == "pretrained":
        out = dict(observation)
        out["image"] = pilotnet_input(observation["image"])
        return out
    return observation


def lane_follow_env_config(spec: AgentSpec, **overrides: Any) -> EnvConfig:
    """The agent's LaneFollow-v0 configuration (``overrides``: EnvConfig fields)."""
    kw = spec.env_kwargs()
    vf = kw.pop("vf")
    image_size = kw.pop("image_size", (84, 84))
    kw.update(overrides)
    return lane_follow_config(vf, image_size, **kw)


def make_lane_follow(spec: AgentSpec, track: int | None = None, features_from: str | None = None, **overrides: Any) -> gym.Env:
    """LaneFollow-v0 with this agent's observation and actions (a fixed ``track`` or the training pool).

    ``features_from``: for a ``pretrained`` agent with a frozen trunk, the model folder whose trunk
    turns the image into features (:class:`PilotNetFeatures`); None: PilotNet's input image (:class:`PilotNetInput`).
    """
    if track is not None:
        overrides["track"] = track
    env: gym.Env = LaneFollowEnv(config=lane_follow_env_config(spec, **overrides))
    if spec.vf == "pretrained":
        env = PilotNetFeatures(env, features_from) if features_from else PilotNetInput(env)
    return env


def env_factory(
    spec: AgentSpec, env_id: str | None, seed: int, rank: int, features_from: str | None = None, **overrides: Any
) -> Callable[[], gym.Env]:
    def make() -> gym.Env:
        from stable_baselines3.common.monitor import Monitor

        if env_id is None:
            if features_from:
                import torch

                torch.set_num_threads(1)  # the frozen trunk runs in every env process
            env = make_lane_follow(spec, features_from=features_from, **overrides)
        else:
            env = make_foreign(env_id, spec.algorithm)
        env.reset(seed=seed + rank)
        return Monitor(env)

    return make


def make_vec_env(
    spec: AgentSpec, n_envs: int, seed: int, env_id: str | None = None, features_from: str | None = None, **overrides: Any
) -> Any:
    """``n_envs`` envs: in subprocesses when more than one and they render (so both cores step them), else in this
    process — a ground-truth observation's step (~0.2 ms) costs less than a subprocess's round trip, and 2 envs of
    dqn-avoid trained ~2x faster in this process than in 2 subprocesses (the same transitions either way)."""
    from stable_baselines3.common.vec_env import SubprocVecEnv

    fns = [env_factory(spec, env_id, seed, i, features_from, **overrides) for i in range(n_envs)]
    if n_envs == 1:
        return in_process_vec_env(fns)
    if env_id is None and not lane_follow_env_config(spec, **overrides).observation_type().cameras:
        return in_process_vec_env(fns, np.float64)  # the rewards as SubprocVecEnv hands them over (PPO's scaling reads them)
    return SubprocVecEnv(fns, start_method="forkserver")


def in_process_vec_env(fns: list[Callable[[], gym.Env]], reward_dtype: type = np.float32) -> Any:
    """SB3's DummyVecEnv without its defensive deep copies of each step's info dicts and observations (~0.1 ms a step
    on LaneFollow-v0, a third of its own step): the envs hand over new dicts and arrays every step, and everything
    downstream reads them before the next step. The same transitions, the same infos. ``reward_dtype``: DummyVecEnv's
    float32, or float64 as SubprocVecEnv's (the episode returns and PPO's reward scaling differ in the last bits)."""
    from collections import OrderedDict

    from stable_baselines3.common.vec_env import DummyVecEnv
    from stable_baselines3.common.vec_env.util import dict_to_obs

    class InProcessVecEnv(DummyVecEnv):
        def step_wait(self) -> Any:
            for i, env in enumerate(self.envs):
                obs, self.buf_rews[i], terminated, truncated, info = env.step(self.actions[i])
                self.buf_dones[i] = terminated or truncated
                info["TimeLimit.truncated"] = truncated and not terminated  # as DummyVecEnv (gymnasium's API in SB3's)
                if self.buf_dones[i]:
                    info["terminal_observation"] = obs
                    obs, self.reset_infos[i] = env.reset()
                self.buf_infos[i] = info
                self._save_obs(i, obs)
            return self._obs_from_buf(), np.copy(self.buf_rews), np.copy(self.buf_dones), list(self.buf_infos)

        def _obs_from_buf(self) -> Any:  # a copy of each buffer array (the next step writes into them)
            return dict_to_obs(self.observation_space, OrderedDict((k, v.copy()) for k, v in self.buf_obs.items()))

    vec = InProcessVecEnv(fns)
    vec.buf_rews = np.zeros(vec.num_envs, reward_dtype)
    return vec
