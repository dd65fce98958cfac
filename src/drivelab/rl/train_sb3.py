"""The Stable-Baselines3 agents (DQN variants, SAC, PPO) on vectorised envs (:func:`drivelab.rl.train.train` picks it for them)."""

from __future__ import annotations

import dataclasses
import shutil
from pathlib import Path
from typing import Any

from drivelab.errors import ConfigError, IncompatibleModelError
from drivelab.rl.agents import AgentSpec, check_positive_int, hyper_with
from drivelab.rl.envs import make_vec_env
from drivelab.rl.options import TrainOptions
from drivelab.rl.runfolder import PRETRAINED_DIR, load_sb3_checkpoint, read_run, save_sb3_checkpoint, save_sb3_policy
from drivelab.rl.session import OnValidation, TrainingSession, open_run, run_card

# torch, Stable-Baselines3 and the cloned model are imported when a run starts: importing the trainer stays fast.


def _hyper(spec: AgentSpec, opts: TrainOptions) -> Any:
    h = hyper_with(spec, opts.hyper_overrides)
    if opts.buffer_size is not None and hasattr(h, "buffer_size"):
        h = dataclasses.replace(h, buffer_size=check_positive_int("--buffer", opts.buffer_size))
    return h


def _copy_pretrained(model_dir: str | None, out: Path) -> Path:
    from drivelab.cloning.card import CARD_NAME, WEIGHTS_NAME
    from drivelab.cloning.train import load_model

    if model_dir is None:
        raise ConfigError("a pretrained agent needs --pretrained MODEL_DIR (a model folder from drivelab train)")
    load_model(model_dir)  # a clear error for a folder that is not a model
    dst = out / PRETRAINED_DIR
    dst.mkdir(parents=True, exist_ok=True)
    for name in (CARD_NAME, WEIGHTS_NAME):
        shutil.copy2(Path(model_dir) / name, dst / name)
    return dst


def train_sb3(spec: AgentSpec, opts: TrainOptions, steps: int, out: Path, on_validation: OnValidation | None = None) -> dict[str, Any]:
    import torch
    from stable_baselines3.common.callbacks import BaseCallback

    from drivelab.rl.dqn import build_model, replay_bytes

    hyper = _hyper(spec, opts)
    pretrained = opts.pretrained
    if opts.resume:
        pretrained = None  # the trunk's weights come from the checkpoint
        prev = read_run(out)
        if prev.get("n_envs") != opts.n_envs:
            raise IncompatibleModelError(f"{out}: cannot resume with --envs {opts.n_envs}: the run used --envs {prev.get('n_envs')}")
    features_from = None
    if spec.vf == "pretrained" and opts.env_id is None:
        if opts.resume and bool(read_run(out).get("freeze", True)) != opts.freeze:
            raise IncompatibleModelError(f"{out}: cannot resume: the run was trained with freeze = {read_run(out).get('freeze')}")
        if opts.freeze:  # the frozen trunk's features come from a copy of the cloned model kept in the run folder
            features_from = str(_copy_pretrained(opts.pretrained, out) if not opts.resume else out / PRETRAINED_DIR)
    env = make_vec_env(spec, opts.n_envs, opts.seed, opts.env_id, features_from=features_from, **dict(opts.env_overrides))
    scaled = None  # PPO learns from rewards scaled by the return's running std; the records keep the env's own
    if getattr(hyper, "normalize_reward", False):
        from stable_baselines3.common.vec_env import VecNormalize

        env = scaled = VecNormalize(env, norm_obs=False, norm_reward=True, gamma=hyper.gamma)
    caller_threads = torch.get_num_threads()
    try:
        model = build_model(spec, env, opts.seed, hyper, pretrained=pretrained, freeze=opts.freeze)
        meta = run_card(spec, opts, hyper, steps, model.observation_space, model.action_space)
        steps, state = open_run(out, meta, opts.resume, lambda ckpt: load_sb3_checkpoint(model, ckpt))
        if scaled is not None and "reward_rms" in state:  # the scale a resumed run had reached
            scaled.ret_rms.mean, scaled.ret_rms.var, scaled.ret_rms.count = (float(x) for x in state["reward_rms"])
        title = f"{spec.name} on {opts.env_id or 'LaneFollow-v0'} (seed {opts.seed})"
        session = TrainingSession(out, opts, state, int(model.num_timesteps), steps, opts.n_envs, spec.name, title, on_validation)
        train_fn = model.train

        def timed_train(*a: Any, **kw: Any) -> None:
            with session.learning():
                train_fn(*a, **kw)

        model.train = timed_train  # type: ignore[method-assign]

        def snapshot() -> dict[str, Any]:
            buffer = getattr(hyper, "buffer_size", 0)  # PPO has none
            replay_size = replay_bytes(model.observation_space, model.action_space, buffer, opts.n_envs) if buffer else 0
            extra: dict[str, Any] = {"replay_bytes": replay_size}
            if scaled is not None:
                r = scaled.ret_rms
                extra["reward_rms"] = [float(r.mean), float(r.var), float(r.count)]
            return session.state(int(model.num_timesteps), **extra)

        def save_checkpoint(ckpt: Path) -> None:
            save_sb3_checkpoint(model, ckpt, snapshot(), opts.save_replay)

        def save_policy(folder: Path) -> None:  # a candidate: no optimizer moments, no replay
            save_sb3_policy(model, folder, snapshot())

        class Progress(BaseCallback):
            def _on_step(self) -> bool:
                step = int(model.num_timesteps)
                rewards = scaled.get_original_reward() if scaled is not None else self.locals["rewards"]
                session.record(step, rewards, self.locals["dones"], self.locals["infos"])
                session.show_progress(getattr(model, "exploration_rate", None))
                session.validate_if_due(step, save_policy)
                session.checkpoint_if_due(step, save_checkpoint)
                if session.out_of_time() or (opts.stop_after is not None and step >= opts.stop_after):
                    if hasattr(model, "_on_step"):  # off-policy: SB3 skips it for the step a callback stops at (target, ε)
                        model._on_step()
                    return False
                return True

        remaining = steps - model.num_timesteps
        with session.checkpointed_on_interrupt(save_checkpoint):
            if remaining > 0 and (opts.stop_after is None or model.num_timesteps < opts.stop_after):
                torch.set_num_threads(check_positive_int("--threads", opts.torch_threads))
                model.learn(total_timesteps=remaining, callback=Progress(), reset_num_timesteps=not opts.resume)
        session.finish(int(model.num_timesteps), steps, save_policy, save_checkpoint)
        return snapshot()
    finally:
        env.close()
        torch.set_num_threads(caller_threads)  # a caller in the same process (the demo) keeps its own setting
