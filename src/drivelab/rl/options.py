"""What one ``drivelab rl train`` call asks for (:class:`TrainOptions`), its defaults, and the checks that
refuse bad options before the run folder is touched."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from drivelab.envs.pool import VALIDATION_TRACKS
from drivelab.errors import ConfigError

#: validation tracks graded by default: 3 of the 10 reserved ones, one lap each
DEFAULT_VAL_TRACKS: tuple[int, ...] = VALIDATION_TRACKS[:3]
#: a validation drive ends after one lap or this many simulated seconds (a lap at 10 mph takes ~4 min)
DEFAULT_VAL_MAX_SECONDS = 300.0
#: default env steps between validations (0 disables)
DEFAULT_EVAL_EVERY = 5_000


@dataclass(frozen=True)
class TrainOptions:
    """One ``drivelab rl train`` call."""

    agent: str  #: a key of :data:`drivelab.rl.agents.AGENTS`
    out: Path  #: the run folder
    steps: int | None = None  #: total env steps of the run (None: the agent's default)
    n_envs: int = 2  #: parallel envs: in subprocesses for agents that render a camera (both cores work), else in this process
    seed: int = 0
    resume: bool = False
    env_id: str | None = None  #: a foreign gymnasium id (e.g. CarRacing-v3) instead of LaneFollow-v0
    pretrained: str | None = None  #: dqn-pre-cnn: the cloned model folder
    freeze: bool = True  #: dqn-pre-cnn: keep the trunk fixed
    buffer_size: int | None = None  #: replay capacity (None: the agent's default)
    #: (field, value) pairs overriding the agent's hyper-parameters (``--hyper learning_rate=3e-4``): scalar fields of its
    #: DQNConfig / SACConfig / QLearningConfig (:func:`drivelab.rl.agents.tunable_fields`), values as numbers or text, checked
    #: by :func:`drivelab.rl.agents.hyper_with`; run.json keeps the result under ``hyper``
    hyper_overrides: tuple[tuple[str, Any], ...] = ()
    checkpoint_every: int = 10_000  #: env steps between checkpoints
    save_replay: bool = True
    progress: bool = True
    stop_after: int | None = None  #: stop (checkpointed, resumable) once the run reaches this many env steps: time-boxed runs, tests
    max_minutes: float | None = (
        None  #: stop (checkpointed, resumable) after this many minutes of this call's training (validation excluded)
    )
    env_overrides: tuple[tuple[str, Any], ...] = ()  #: EnvConfig fields for LaneFollow-v0 (e.g. a fixed easy track in tests)
    torch_threads: int = 1  #: torch intra-op threads of the learner: 1 is fastest for these small networks (7x on a busy 2-core machine)
    eval_every: int = DEFAULT_EVAL_EVERY  #: env steps between validations that keep the best checkpoint (0: none)
    val_tracks: tuple[int, ...] = DEFAULT_VAL_TRACKS  #: validation tracks (reserved training-range seeds 9990–9999), one lap each
    val_max_seconds: float | None = DEFAULT_VAL_MAX_SECONDS  #: a validation drive ends after a lap or this much simulated time


def check_val_tracks(tracks: Sequence[int]) -> tuple[int, ...]:
    """Validation tracks must be reserved ones: a training track grades what was trained on, a held-out one leaks the test."""
    tracks = tuple(int(t) for t in tracks)
    bad = [t for t in tracks if t not in VALIDATION_TRACKS]
    if not tracks or bad:
        raise ConfigError(
            f"--val-tracks must be among the reserved validation tracks {VALIDATION_TRACKS[0]}-{VALIDATION_TRACKS[-1]} "
            f"(never trained on, not held out), got {list(tracks)!r}"
        )
    return tracks


def check_validation_options(opts: TrainOptions) -> None:
    """Bad validation options fail before the run folder is touched."""
    if isinstance(opts.eval_every, bool) or not isinstance(opts.eval_every, int) or opts.eval_every < 0:
        raise ConfigError(f"--eval-every must be an integer >= 0 (0: no validation), got {opts.eval_every!r}")
    m = opts.max_minutes
    if m is not None and (isinstance(m, bool) or not isinstance(m, (int, float)) or not (math.isfinite(m) and m > 0)):
        raise ConfigError(f"--max-minutes must be a positive number of minutes, got {opts.max_minutes!r}")
    if opts.eval_every and opts.env_id is None:
        check_val_tracks(opts.val_tracks)
        m = opts.val_max_seconds
        if m is not None and not (isinstance(m, (int, float)) and math.isfinite(m) and m > 0):
            raise ConfigError(f"--val-seconds must be a positive number of seconds, got {m!r}")
