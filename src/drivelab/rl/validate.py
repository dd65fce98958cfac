"""Validation during training and the best checkpoint (``RUN/best/``).

DQN is not monotonic (dqn-waypoints drove 20/20 held-out laps at 75k steps and 13/20 at 100k), so
``drivelab rl train`` grades the policy every ``--eval-every`` env steps with the project's own
evaluator (:func:`drivelab.driving.evaluate`, the same intervention rule) on a few *validation*
tracks and keeps the best-scoring policy. Validation tracks come from the training seed range but
are never trained on (:data:`drivelab.envs.pool.VALIDATION_TRACKS`, excluded from the training
pool); held-out tracks >= 10000 stay for the final evaluation only.

Score order: clean laps (laps without an intervention), then autonomy, then the lower lateral RMSE.

The candidate policy is written to ``RUN/candidate/`` (weights + state.json, no optimizer or
replay), evaluated from there through :class:`drivelab.rl.pilot.RLPilot` — the same loading path
as ``drivelab evaluate`` — and, when it beats the best, swapped in as ``RUN/best/`` by renames
(``best`` → ``best.old``, ``candidate`` → ``best``, then ``best.old`` removed), so ``RUN/best``
is always one whole checkpoint; a crash between the renames leaves ``best.old``, which
:func:`drivelab.rl.runfolder.best_dir` still finds.
"""

from __future__ import annotations

import json
import os
import random
import shutil
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from drivelab.driving import evaluate
from drivelab.envs.pool import VALIDATION_TRACKS
from drivelab.errors import ConfigError, FileFormatError
from drivelab.rl import foreign
from drivelab.rl.pilot import RLPilot
from drivelab.rl.runfolder import BEST_DIR, SCORE_NAME, best_dir, write_json

# torch is imported where it is used: the CLI imports this module to build its parser.

#: validation tracks graded by default: 3 of the 10 reserved ones, one lap each
DEFAULT_VAL_TRACKS: tuple[int, ...] = VALIDATION_TRACKS[:3]
#: a validation drive ends after one lap or this many simulated seconds (a lap at 10 mph takes ~4 min)
DEFAULT_VAL_MAX_SECONDS = 300.0
#: default env steps between validations (0 disables)
DEFAULT_EVAL_EVERY = 5_000


class _Score:
    """What both scores share: an order (``key``), JSON in and out."""

    def key(self) -> tuple[float, ...]:
        raise NotImplementedError

    def beats(self, other: _Score | None) -> bool:
        """Strictly better than ``other`` (a tie keeps the earlier checkpoint)."""
        return other is None or self.key() > other.key()

    def to_json(self) -> dict[str, Any]:
        return asdict(self)  # type: ignore[call-overload]

    @classmethod
    def from_json(cls, data: dict[str, Any], where: Path) -> Any:
        try:
            return cls(**{k: data[k] for k in cls.__dataclass_fields__})  # type: ignore[attr-defined]
        except KeyError as e:
            raise FileFormatError(where, f"validation score without the field {e.args[0]!r}") from None


@dataclass(frozen=True)
class ValidationScore(_Score):
    """One validation of a policy: the evaluator's overall figures on the validation tracks."""

    env_steps: int
    tracks: int
    clean_laps: int
    laps_completed: int
    autonomy_pct: float
    interventions: int
    lateral_rmse_m: float
    mean_speed_mph: float
    eval_s: float  #: wall time of the validation

    def key(self) -> tuple[float, float, float]:
        """The order of scores: more clean laps, then more autonomy, then a lower lateral RMSE."""
        return (float(self.clean_laps), round(self.autonomy_pct, 6), -round(self.lateral_rmse_m, 6))


@dataclass(frozen=True)
class ReturnScore(_Score):
    """One validation of a policy on a foreign env (``--env``): its mean return over the validation episodes."""

    env_steps: int
    episodes: int
    mean_return: float
    std_return: float
    eval_s: float

    def key(self) -> tuple[float]:
        """The higher mean return."""
        return (round(self.mean_return, 6),)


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


def read_best(run: Path) -> ValidationScore | ReturnScore | None:
    d = best_dir(run)
    if d is None:
        return None
    p = d / SCORE_NAME
    try:
        data = json.loads(p.read_text())
    except ValueError as e:
        raise FileFormatError(p, f"not valid JSON ({e})") from None
    return (ReturnScore if "mean_return" in data else ValidationScore).from_json(data, p)


def promote(run: Path, candidate: Path, score: ValidationScore | ReturnScore) -> Path:
    """Make ``candidate`` the run's best checkpoint (with its score.json), by renames."""
    write_json(candidate / SCORE_NAME, score.to_json())
    best, old = Path(run) / BEST_DIR, Path(run) / (BEST_DIR + ".old")
    shutil.rmtree(old, ignore_errors=True)
    if best.exists():
        os.replace(best, old)
    os.replace(candidate, best)
    shutil.rmtree(old, ignore_errors=True)
    return best


@contextmanager
def kept_rng_state() -> Iterator[None]:
    """Leave Python's, NumPy's and torch's global RNGs as they were: building the policy (SB3 seeds them)
    must not change the training run's exploration or replay sampling."""
    import torch

    py, np_state, torch_state = random.getstate(), np.random.get_state(), torch.get_rng_state()
    try:
        yield
    finally:
        random.setstate(py)
        np.random.set_state(np_state)
        torch.set_rng_state(torch_state)


def validate(run: Path, checkpoint: str, env_steps: int, tracks: Sequence[int], max_seconds: float | None) -> ValidationScore:
    """Grade the policy in ``RUN/checkpoint`` on ``tracks`` (one lap each) with the evaluator, in this process."""
    t = time.perf_counter()
    with kept_rng_state():
        import torch

        threads = torch.get_num_threads()
        pilot = RLPilot(run, checkpoint=checkpoint)
        try:
            (ev,) = evaluate([pilot], list(tracks), laps=1, max_seconds=max_seconds, jobs=1, progress=False)
        finally:
            torch.set_num_threads(threads)  # the pilot sets 1 thread; the learner keeps its own setting
    o = ev.overall()
    return ValidationScore(
        env_steps=int(env_steps),
        tracks=int(o["tracks"]),
        clean_laps=int(o["clean_laps"]),
        laps_completed=int(o["laps_completed"]),
        autonomy_pct=round(float(o["autonomy_pct"]), 3),
        interventions=int(o["interventions"]),
        lateral_rmse_m=round(float(o["lateral_rmse_m"]), 4),
        mean_speed_mph=round(float(o["mean_speed_mph"]), 2),
        eval_s=round(time.perf_counter() - t, 2),
    )


def validate_foreign(run: Path, checkpoint: str, env_steps: int, seeds: Sequence[int]) -> ReturnScore:
    """Grade the policy in ``RUN/checkpoint`` of a foreign-env run by its mean return, one episode per seed."""
    t = time.perf_counter()
    with kept_rng_state():
        returns = foreign.episode_returns(run, checkpoint, tuple(seeds))
    s = foreign.return_summary(returns)
    return ReturnScore(int(env_steps), s["episodes"], s["mean_return"], s["std_return"], round(time.perf_counter() - t, 2))
