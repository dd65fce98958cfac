"""Tabular Q-learning on one LaneFollow-v0 env (:func:`drivelab.rl.train.train` picks it for ``--agent qlearning``).

Its RNG restarts on resume from the seed and the step count (:mod:`drivelab.rl.train`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from drivelab.rl.agents import AgentSpec, QLearningConfig, hyper_with
from drivelab.rl.envs import make_lane_follow
from drivelab.rl.options import TrainOptions
from drivelab.rl.qlearning import QTable, StateGrid, bellman_update, epsilon
from drivelab.rl.runfolder import load_qtable, read_state, save_qtable, write_json
from drivelab.rl.session import OnValidation, TrainingSession, open_run, run_card


def train_qlearning(
    spec: AgentSpec, opts: TrainOptions, steps: int, out: Path, on_validation: OnValidation | None = None
) -> dict[str, Any]:
    cfg: QLearningConfig = hyper_with(spec, opts.hyper_overrides)
    env = make_lane_follow(spec, **dict(opts.env_overrides))
    grid = StateGrid.of(cfg)
    table = QTable(grid.n_states, int(env.action_space.n))

    def load_checkpoint(ckpt: Path) -> dict[str, Any]:
        state = read_state(ckpt)
        load_qtable(table.q, ckpt, spec.name)
        return state

    meta = run_card(spec, opts, cfg, steps, env.observation_space, env.action_space)
    steps, state = open_run(out, meta, opts.resume, load_checkpoint)
    step = int(state["num_timesteps"])
    rng = np.random.default_rng([opts.seed, step])
    session = TrainingSession(
        out, opts, state, step, steps, n_envs=1, name=spec.name, title=f"{spec.name} (seed {opts.seed})", on_validation=on_validation
    )

    def snapshot() -> dict[str, Any]:
        return session.state(step, exploration_rate=epsilon(cfg, step, steps), replay_bytes=0)

    def save_table(folder: Path) -> None:  # a checkpoint and a candidate alike: the table is all there is
        save_qtable(table.q, folder)
        write_json(folder / "state.json", snapshot())

    obs, _ = env.reset(seed=opts.seed + session.episodes)
    s = grid.index_obs(obs)
    with session.checkpointed_on_interrupt(save_table):
        while step < (steps if opts.stop_after is None else min(steps, opts.stop_after)):
            a = table.act(s, epsilon(cfg, step, steps), rng)
            obs, r, term, trunc, info = env.step(a)
            s2 = grid.index_obs(obs)
            with session.learning():
                bellman_update(table.q, s, a, r, s2, term, cfg.alpha, cfg.gamma)
            s, step = s2, step + 1
            if session.record(step, [r], [term or trunc], [info]):
                session.show_progress(epsilon(cfg, step, steps))
                obs, _ = env.reset()
                s = grid.index_obs(obs)
            session.validate_if_due(step, save_table)
            session.checkpoint_if_due(step, save_table)
            if session.out_of_time():
                break
    session.finish(step, steps, save_table, save_table)
    return snapshot()
