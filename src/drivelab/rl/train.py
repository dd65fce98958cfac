"""``drivelab rl train``: train an agent into a run folder, with checkpoints, resume and a learning curve.

One folder per run (see :mod:`drivelab.rl.runfolder` for its files). A run resumed with
``--resume`` continues from its last checkpoint with the same step count, ε schedule, target
network, optimizer moments and (unless ``--no-replay``) replay buffer; the episode in progress
at the interruption is lost. RNG streams restart: Q-learning's from the seed and the step count;
SB3's and the envs' from the seed alone, so a resumed SB3 session draws the first session's
training tracks again.

Every ``eval_every`` env steps (and at the end of the run) the policy is validated on reserved
training-range tracks (a foreign env, ``--env``: by its mean return on reserved reset seeds,
:mod:`drivelab.rl.foreign`) and the best-scoring one is kept as ``RUN/best/`` (:mod:`drivelab.rl.validate`);
the RL pilot drives that one by default. Validation rows go to ``learning_curve.csv`` beside the
episodes (``val_*`` columns) and the validation time is kept out of ``wall_s`` (``validation_s``).

The pieces: the options (:mod:`~drivelab.rl.options`), the two loops (:mod:`~drivelab.rl.train_qlearning`,
:mod:`~drivelab.rl.train_sb3`) and what they share (:mod:`~drivelab.rl.session`, :mod:`~drivelab.rl.learning_curve`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from drivelab.errors import ConfigError
from drivelab.rl.agents import AgentSpec, agent_spec, check_positive_int, hyper_with
from drivelab.rl.options import TrainOptions, check_validation_options
from drivelab.rl.runfolder import LAST_DIR, read_run
from drivelab.rl.session import OnValidation
from drivelab.rl.train_qlearning import train_qlearning
from drivelab.rl.train_sb3 import train_sb3


def check_options(opts: TrainOptions) -> tuple[AgentSpec, int]:
    """(the agent, the run's total env steps) of a call whose options pass every check that needs no run folder
    (a sweep checks each trial's options with it before any trial starts)."""
    spec = agent_spec(opts.agent)
    steps = check_positive_int("--steps", opts.steps if opts.steps is not None else spec.default_steps)
    check_positive_int("--envs", opts.n_envs)
    check_validation_options(opts)
    hyper_with(spec, opts.hyper_overrides)
    if opts.buffer_size is not None and any(k == "buffer_size" for k, _ in opts.hyper_overrides):
        raise ConfigError("the replay capacity is given twice: --buffer and --hyper buffer_size (give one)")
    if spec.vf == "pretrained" and not opts.pretrained and not opts.resume:
        raise ConfigError(f"agent {spec.name} needs --pretrained MODEL_DIR (a model folder from drivelab train)")
    if opts.env_id is not None and spec.algorithm == "qlearning":
        raise ConfigError("qlearning runs on drivelab/LaneFollow-v0 only (it needs the driving features d, φ, v)")
    if opts.env_id is not None and spec.extractor != "paper_cnn":
        raise ConfigError(
            f"--env {opts.env_id}: agent {spec.name} needs drivelab's LaneFollow-v0 observation; on a foreign env with "
            "an image observation use --agent dqn-cnn"
        )
    return spec, steps


def train(opts: TrainOptions, on_validation: OnValidation | None = None) -> dict[str, Any]:
    """Train (or resume) a run; returns the final state (steps, episodes, wall time, ...).

    ``on_validation(row, best)``, if given, is called in the training loop after each validation with its row of
    ``learning_curve.csv`` (a dict) and the best score so far (how :mod:`drivelab.rl.sweep` reports to Ray Tune)."""
    spec, steps = check_options(opts)  # bad options fail before the run folder is touched
    out = Path(opts.out)
    if not opts.resume and (out / "run.json").exists():
        raise ConfigError(f"{out} already holds a run; use --resume to continue it or another --out")
    if opts.resume and not out.exists():
        read_run(out)  # the clear "no such run folder" error
    out.mkdir(parents=True, exist_ok=True)
    (out / LAST_DIR).mkdir(exist_ok=True)
    if spec.algorithm == "qlearning":
        return train_qlearning(spec, opts, steps, out, on_validation)
    return train_sb3(spec, opts, steps, out, on_validation)
