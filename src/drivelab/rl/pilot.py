"""A trained RL run as a :class:`drivelab.types.Pilot`, so ``drivelab evaluate RUN_DIR`` grades it like any pilot.

The pilot builds exactly the observation its env built in training (the same observation type,
from the drive loop's center frame at the rig's size and the ground truth), repeats each
action for the env's ``frame_skip`` steps and maps it to controls with the env's action type.

Which checkpoint drives: ``RUN/best`` (the best validation score, see :mod:`drivelab.rl.validate`)
when the run has one, else the last (``RUN/checkpoint``). ``drivelab evaluate RUN/checkpoint``
drives the last one explicitly, ``RUN/best`` the best.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from drivelab.driving.pilots import PilotKind, PilotOptions
from drivelab.envs import lane_follow_config
from drivelab.envs.observations import observe_from
from drivelab.errors import IncompatibleModelError
from drivelab.rl.agents import agent_spec
from drivelab.rl.envs import PILOTNET_IMAGE_SHAPE, FrozenTrunk, transform_observation
from drivelab.rl.qlearning import QTable, StateGrid
from drivelab.rl.runfolder import (
    PRETRAINED_DIR,
    checkpoint_dir,
    default_checkpoint,
    describe_space,
    is_run_dir,
    json_norm,
    load_policy_weights,
    load_qtable,
    read_run,
    run_and_checkpoint,
)
from drivelab.types import Controls, Observation

# torch and Stable-Baselines3 are imported only when a policy network is built: finding the pilot kinds stays fast.


class RLPilot:
    """``checkpoint``: a sub-folder of the run (``best``, ``checkpoint`` = the last); None: best if any, else the last."""

    def __init__(self, run_dir: str | Path, checkpoint: str | None = None) -> None:
        run = Path(run_dir)
        meta = read_run(run)
        self.checkpoint = checkpoint or default_checkpoint(run)
        ckpt = checkpoint_dir(run, self.checkpoint)
        if meta.get("foreign_env"):
            raise IncompatibleModelError(
                f"{run}: trained on {meta['env_id']}, not on drivelab's LaneFollow-v0: it cannot drive here "
                f"(drivelab rl score {run} grades it)"
            )
        self.name, self.meta = run.name, meta
        self.spec = agent_spec(meta["agent"])
        kw = dict(meta["env_kwargs"])
        kw.pop("reward", None)  # a pilot needs no reward (and run.json holds it as plain JSON)
        vf, image_size = kw.pop("vf"), tuple(kw.pop("image_size", (84, 84)))
        kw = {k: (tuple(v) if isinstance(v, list) else v) for k, v in kw.items()}  # JSON lists back to the config's tuples
        cfg = lane_follow_config(vf, image_size, **kw)  # type: ignore[arg-type]
        cfg = replace(
            cfg,
            **{
                k: (tuple(v) if isinstance(v, list) else v)
                for k, v in meta.get("env_overrides", {}).items()
                if k in ("frame_skip", "action", "steering_values", "throttle_values", "speed_values_mps", "waypoints", "curvature_ahead_m")
            },
        )
        self.env_config = cfg
        self.observation_type = cfg.observation_type()
        self.action_type = cfg.action_type()
        self._cameras: tuple[str, ...] = tuple(self.observation_type.cameras)
        self._trunk = None
        if self.spec.vf == "pretrained" and "pilotnet" in (meta.get("observation_space") or {}):
            self._trunk = FrozenTrunk(run / PRETRAINED_DIR)  # the frozen trunk the agent's features came from in training
        self._policy = _load_policy(ckpt, run, meta, self.spec, self.observation_type, self.action_type)
        self.reset()

    def reset(self) -> None:
        self._held: Any = None
        self._left = 0

    @property
    def cameras(self) -> tuple[str, ...]:
        """The frames the next :meth:`act` needs: none while it holds an action (the drive loop renders only these),
        which halves the rendering at ``frame_skip`` = 2 and changes nothing the agent sees."""
        return () if self._held is not None and self._left > 0 else self._cameras

    def act(self, observation: Observation) -> Controls:
        """The agent's action, held for ``frame_skip`` steps as in the env (a cruise action's pedals follow the speed)."""
        if self._held is not None and self._left > 0:
            self._left -= 1
            return self.action_type.to_controls(self._held, observation.speed_mps)
        obs = observe_from(self.observation_type, observation, f"the RL pilot {self.name}")
        obs = self._trunk.observe(obs) if self._trunk is not None else transform_observation(self.spec.vf, obs)
        self._held = self._policy(obs)
        self._left = self.env_config.frame_skip - 1
        return self.action_type.to_controls(self._held, observation.speed_mps)


def _load_policy(ckpt: Path, run: Path, meta: dict[str, Any], spec: Any, obs_type: Any, action_type: Any) -> Any:
    """obs -> action of the checkpoint folder ``ckpt`` of ``run`` (greedy)."""
    if spec.algorithm == "qlearning":
        grid = StateGrid.of(spec.hyper)
        table = QTable(grid.n_states, action_type.space().n)
        load_qtable(table.q, ckpt, spec.name)
        rng = np.random.default_rng(0)  # ties (unvisited states) broken at random, reproducibly
        return lambda obs: table.greedy(grid.index_obs(obs), rng)
    from stable_baselines3.common.vec_env import DummyVecEnv

    from drivelab.rl.dqn import build_model

    space = obs_type.space()
    if spec.vf == "pretrained":
        parts = dict(space.spaces)
        features = (meta.get("observation_space") or {}).get("pilotnet")
        if features:  # a frozen trunk: its features, computed by the pilot (RLPilot._trunk)
            del parts["image"]
            parts["pilotnet"] = gym.spaces.Box(-np.inf, np.inf, tuple(features["shape"]), np.float32)
        else:
            parts["image"] = gym.spaces.Box(0, 255, PILOTNET_IMAGE_SHAPE, np.uint8)
        space = gym.spaces.Dict(parts)

    class _Stub(gym.Env):  # spaces only: the policy is built as in training, without a simulator
        observation_space, action_space = space, action_type.space()

        def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[Any, dict]:
            return self.observation_space.sample(), {}

        def step(self, action: Any) -> tuple[Any, float, bool, bool, dict]:
            return self.observation_space.sample(), 0.0, True, False, {}

    tiny = {"buffer_size": 1} if hasattr(spec.hyper, "buffer_size") else {}  # no replay to drive
    hyper = replace(
        spec.hyper,
        **tiny,
        **{k: (tuple(v) if isinstance(v, list) else v) for k, v in meta["hyper"].items() if k not in ("buffer_size",)},
    )
    model = build_model(spec, DummyVecEnv([_Stub]), 0, hyper)
    if json_norm(describe_space(model.observation_space)) != json_norm(meta["observation_space"]):
        raise IncompatibleModelError(
            f"{run}: the checkpoint's observation space {meta['observation_space']} does not match "
            f"the agent's {describe_space(model.observation_space)}"
        )
    load_policy_weights(model, ckpt)
    model.policy.set_training_mode(False)
    import torch

    torch.set_num_threads(1)  # one decision at a time on a small network: extra threads only slow it down (7x on a busy machine)
    if hasattr(model, "greedy_action"):  # DQN: argmax of the online network, without predict()'s per-call bookkeeping
        return model.greedy_action

    def act_sb3(obs: dict[str, Any]) -> Any:
        action, _ = model.predict(obs, deterministic=True)
        return action

    return act_sb3


def load(path: Path, options: PilotOptions) -> RLPilot:
    """The :class:`PilotKind` loader (``options.speed_mph`` does not apply: the agent chooses its throttle)."""
    run, checkpoint = run_and_checkpoint(path)
    return RLPilot(run, checkpoint)


def recognizes(path: Path) -> bool:
    """An RL run folder, or its ``best`` / ``checkpoint`` sub-folder."""
    return is_run_dir(run_and_checkpoint(path)[0])


def bundle(path: Path) -> tuple[Path, tuple[str, ...]]:
    """What a worker elsewhere needs to drive ``path``: the whole run (its run.json with the checkpoint), without the
    replay buffer and the optimizer moments, which only training reads."""
    return run_and_checkpoint(path)[0], ("replay.npz", "optimizers.safetensors")


PILOT_KIND = PilotKind(
    name="rl",
    description="an RL run folder from drivelab rl train (its best checkpoint; RUN/checkpoint: the last)",
    recognizes=recognizes,
    load=load,
    bundle=bundle,
)
