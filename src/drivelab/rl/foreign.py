"""Gymnasium environments other than LaneFollow-v0: ``drivelab rl train --env CarRacing-v3``, a check of our
agents' code from outside our simulator, and ``drivelab rl score`` for the mean return of such a run.

CarRacing-v3 gets the preprocessing its DQN literature uses (Mnih et al.'s Atari recipe, as the SB3 zoo does
for CarRacing): discrete actions (5: nothing, left, right, gas, brake) for DQN, each action repeated for
:data:`CARRACING_FRAME_SKIP` frames (the rewards summed, so an episode's return is CarRacing's own), gray,
resized to :data:`CARRACING_IMAGE_PX` square and the last :data:`CARRACING_FRAME_STACK` frames stacked as
channels (one frame shows no speed or yaw rate). The agent's own network (dqn-cnn: the paper's three
convolutions) runs unchanged on the (stack, px, px) uint8 image.

Seeds: training episodes draw their tracks from ``--seed`` (+ env rank); validation during training uses
:data:`FOREIGN_VALIDATION_SEEDS` and ``drivelab rl score`` :data:`FOREIGN_TEST_SEED` onwards, so neither grades
a track the run was trained on (CarRacing draws each track from its reset seed).
"""

from __future__ import annotations

import math
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from tqdm import tqdm

from drivelab.errors import ConfigError, IncompatibleModelError
from drivelab.rl.agents import agent_spec
from drivelab.rl.runfolder import checkpoint_dir, default_checkpoint, load_policy_weights, read_run

# torch and Stable-Baselines3 are imported only when a policy is loaded: making an env (drivelab.rl.envs) does not load them.

CARRACING_FRAME_SKIP = 4  #: frames each action is held (rewards summed)
CARRACING_IMAGE_PX = 64  #: side of the gray image after resizing (CarRacing renders 96×96)
CARRACING_FRAME_STACK = 4  #: frames stacked as channels
#: reset seeds of the validation episodes during training (``--eval-every``); the mean return picks ``RUN/best``
FOREIGN_VALIDATION_SEEDS: tuple[int, ...] = (1_000_000, 1_000_001, 1_000_002)
#: ``drivelab rl score`` drives episodes with reset seeds FOREIGN_TEST_SEED, +1, ... (never trained or validated on)
FOREIGN_TEST_SEED = 2_000_000


def is_car_racing(env_id: str) -> bool:
    return env_id.split("/")[-1].startswith("CarRacing")


def make_foreign(env_id: str, algorithm: str) -> Any:
    """``gym.make(env_id)`` with the preprocessing above for CarRacing (discrete actions for DQN)."""
    try:
        env = gym.make(env_id, **({"continuous": False} if algorithm == "dqn" and is_car_racing(env_id) else {}))
    except gym.error.Error as e:  # an unknown id, or Box2D missing (pip install -e '.[bench]' installs gymnasium[box2d])
        raise ConfigError(f"--env {env_id}: {e}") from None
    if is_car_racing(env_id):
        from gymnasium.wrappers import FrameStackObservation, GrayscaleObservation, MaxAndSkipObservation, ResizeObservation

        env = MaxAndSkipObservation(env, skip=CARRACING_FRAME_SKIP)
        env = GrayscaleObservation(env, keep_dim=False)
        env = ResizeObservation(env, (CARRACING_IMAGE_PX, CARRACING_IMAGE_PX))
        env = FrameStackObservation(env, CARRACING_FRAME_STACK)  # (stack, px, px) uint8: channels first, as SB3's CNNs take it
    if algorithm == "dqn" and not isinstance(env.action_space, gym.spaces.Discrete):
        raise ConfigError(f"--env {env_id}: DQN needs discrete actions, the env has {env.action_space}")
    return env


def load_foreign_policy(run: Path, checkpoint: str | None = None) -> tuple[Any, dict[str, Any], Any]:
    """(the SB3 model with the weights of ``RUN/checkpoint`` — best if any, else the last —, run.json, the env it was
    built on) of a foreign-env run; the caller drives and closes the env."""
    from stable_baselines3.common.vec_env import DummyVecEnv

    from drivelab.rl.dqn import build_model

    meta = read_run(run)
    if not meta.get("foreign_env"):
        raise IncompatibleModelError(f"{run}: trained on drivelab's LaneFollow-v0: grade it with drivelab evaluate {run}")
    spec = agent_spec(meta["agent"])
    ckpt = checkpoint_dir(run, checkpoint or default_checkpoint(run))
    hyper = replace(spec.hyper, **{k: (tuple(v) if isinstance(v, list) else v) for k, v in meta["hyper"].items()})
    hyper = replace(hyper, buffer_size=1)
    env = make_foreign(meta["env_id"], spec.algorithm)
    try:
        model = build_model(spec, DummyVecEnv([lambda: env]), 0, hyper)
        load_policy_weights(model, ckpt)
    except BaseException:
        env.close()
        raise
    model.policy.set_training_mode(False)
    return model, meta, env


def episode_returns(
    run: Path, checkpoint: str | None = None, seeds: tuple[int, ...] | list[int] = (FOREIGN_TEST_SEED,), progress: bool = False
) -> list[float]:
    """The greedy policy's return (the env's own reward, summed) in one episode per reset seed."""
    import torch

    model, meta, env = load_foreign_policy(Path(run), checkpoint)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    returns = []
    try:
        for seed in tqdm(seeds, desc=f"{Path(run).name} on {meta['env_id']}", unit="episode", disable=not progress):
            obs, _ = env.reset(seed=int(seed))
            total, done = 0.0, False
            while not done:
                action, _ = model.predict(obs, deterministic=True)
                obs, reward, term, trunc, _ = env.step(int(action) if np.ndim(action) == 0 else action)
                total += float(reward)
                done = term or trunc
            returns.append(total)
    finally:
        env.close()
        torch.set_num_threads(threads)
    return returns


def return_summary(returns: list[float], wall_s: float | None = None) -> dict[str, Any]:
    r = np.asarray(returns, float)
    out = {
        "episodes": len(r),
        "mean_return": round(float(r.mean()), 2) if len(r) else math.nan,
        "std_return": round(float(r.std()), 2) if len(r) else math.nan,
        "min_return": round(float(r.min()), 2) if len(r) else math.nan,
        "max_return": round(float(r.max()), 2) if len(r) else math.nan,
    }
    if wall_s is not None:
        out["wall_s"] = round(wall_s, 1)
    return out


def score(
    run: Path, checkpoint: str | None = None, episodes: int = 20, first_seed: int = FOREIGN_TEST_SEED, progress: bool = False
) -> dict[str, Any]:
    """``drivelab rl score``: mean ± std of the return over ``episodes`` test episodes, and each return."""
    t = time.perf_counter()
    returns = episode_returns(run, checkpoint, list(range(first_seed, first_seed + episodes)), progress)
    return {**return_summary(returns, time.perf_counter() - t), "first_seed": first_seed, "returns": [round(x, 2) for x in returns]}
