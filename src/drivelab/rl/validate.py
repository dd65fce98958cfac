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
import math
import os
import random
import shutil
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from drivelab.driving import evaluate
from drivelab.errors import FileFormatError
from drivelab.rl import foreign
from drivelab.rl.agents import agent_spec
from drivelab.rl.learning_curve import CurveWriter
from drivelab.rl.options import TrainOptions, check_val_tracks, check_validation_options
from drivelab.rl.pilot import RLPilot
from drivelab.rl.runfolder import BEST_DIR, CANDIDATE_DIR, SCORE_NAME, best_dir, write_json

# torch is imported where it is used: reading a run's best score (drivelab rl train's report, the demo) does not load it.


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
class ScenarioScore(_Score):
    """One validation of an obstacle agent: its scenario runs on the validation tracks (each of its training scenarios,
    with the validation scenario seeds), scored as the AGV evaluation scores them."""

    env_steps: int
    runs: int
    driving_score: float  #: mean over the runs of CARLA's route completion × Π penalties
    collisions: int
    route_completion_pct: float
    correct_stops: int
    unnecessary_stops: int
    interventions: int  #: the safety driver's (off the road)
    eval_s: float

    def key(self) -> tuple[float, float, float]:
        """The order of scores: a higher driving score, then fewer collisions, then fewer interventions."""
        return (round(self.driving_score, 6), -float(self.collisions), -float(self.interventions))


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


Score = ValidationScore | ScenarioScore | ReturnScore


def read_best(run: Path) -> Score | None:
    d = best_dir(run)
    if d is None:
        return None
    p = d / SCORE_NAME
    try:
        data = json.loads(p.read_text())
    except ValueError as e:
        raise FileFormatError(p, f"not valid JSON ({e})") from None
    kind = ReturnScore if "mean_return" in data else ScenarioScore if "driving_score" in data else ValidationScore
    return kind.from_json(data, p)


def promote(run: Path, candidate: Path, score: Score) -> Path:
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


#: the scenario seeds of an obstacle agent's validation runs (training seeds: the validation tracks are never trained on)
VALIDATION_SCENARIO_SEEDS = (0,)


def validate_scenarios(
    run: Path, checkpoint: str, env_steps: int, tracks: Sequence[int], scenarios: Sequence[str], max_seconds: float | None = None
) -> ScenarioScore:
    """Grade the policy in ``RUN/checkpoint`` on ``tracks`` × ``scenarios`` × :data:`VALIDATION_SCENARIO_SEEDS`, as
    ``drivelab evaluate --scenario`` does (its routes, its time limits — or ``max_seconds`` if shorter —, the safety
    driver off the road only), in this process."""
    from drivelab.driving.backends import InProcess, run_episodes
    from drivelab.driving.episodes import BuiltPilot, Episode

    t = time.perf_counter()
    with kept_rng_state():
        import torch

        threads = torch.get_num_threads()
        pilot = RLPilot(run, checkpoint=checkpoint)
        try:
            recipe = BuiltPilot(pilot)
            episodes = [
                Episode(recipe, tr, scenario=name, scenario_seed=seed, max_seconds=max_seconds)
                for tr in tracks
                for name in scenarios
                for seed in VALIDATION_SCENARIO_SEEDS
            ]
            runs = [r.scenario for r in run_episodes(episodes, InProcess(), progress=False)]
        finally:
            torch.set_num_threads(threads)
    n = max(len(runs), 1)
    return ScenarioScore(
        env_steps=int(env_steps),
        runs=len(runs),
        driving_score=round(sum(r.driving_score for r in runs) / n, 3),  # type: ignore[union-attr]
        collisions=sum(sum(r.collisions.values()) for r in runs),  # type: ignore[union-attr]
        route_completion_pct=round(sum(r.route_completion_pct for r in runs) / n, 3),  # type: ignore[union-attr]
        correct_stops=sum(r.correct_stops for r in runs),  # type: ignore[union-attr]
        unnecessary_stops=sum(r.unnecessary_stops for r in runs),  # type: ignore[union-attr]
        interventions=sum(r.interventions for r in runs),  # type: ignore[union-attr]
        eval_s=round(time.perf_counter() - t, 2),
    )


def validate_foreign(run: Path, checkpoint: str, env_steps: int, seeds: Sequence[int]) -> ReturnScore:
    """Grade the policy in ``RUN/checkpoint`` of a foreign-env run by its mean return, one episode per seed."""
    t = time.perf_counter()
    with kept_rng_state():
        returns = foreign.episode_returns(run, checkpoint, tuple(seeds))
    s = foreign.return_summary(returns)
    return ReturnScore(int(env_steps), s["episodes"], s["mean_return"], s["std_return"], round(time.perf_counter() - t, 2))


#: called after each validation with its row of learning_curve.csv and the best score so far
OnValidation = Callable[[dict[str, Any], "Score"], None]


class Validator:
    """Validates the policy every ``eval_every`` env steps and keeps the best one as ``RUN/best``; ``on_validation``
    (if given) hears of each validation."""

    def __init__(
        self, out: Path, opts: TrainOptions, curve: CurveWriter, state: dict[str, Any], step: int, on_validation: OnValidation | None = None
    ) -> None:
        check_validation_options(opts)
        self.on_validation = on_validation
        self.out, self.every, self.curve = out, opts.eval_every, curve
        self.foreign = opts.env_id is not None  # validated by its mean return on foreign.FOREIGN_VALIDATION_SEEDS
        self.tracks = check_val_tracks(opts.val_tracks) if self.every and not self.foreign else ()
        # an obstacle agent is validated on its scenarios (driving score, then collisions), not on plain laps
        trained_on = dict(agent_spec(opts.agent).env_overrides).get("scenarios", ())
        self.scenarios = tuple(n for n in trained_on if n != "none") if not self.foreign else ()
        self.max_seconds = opts.val_max_seconds
        self.best: Score | None = read_best(out) if opts.resume else None  # a resumed run keeps its best score
        self.total_s = float(state.get("validation_s", 0.0))
        self.session_s = 0.0
        self.last_at = int(state.get("validated_at", -1))
        self.next_at = (step // self.every + 1) * self.every if self.every else math.inf
        shutil.rmtree(out / CANDIDATE_DIR, ignore_errors=True)  # left by an interrupted validation

    def due(self, step: int) -> bool:
        return step >= self.next_at

    def run(self, step: int, wall_s: float, save_candidate: Any, log: Any = None) -> Score:
        """Save the policy with ``save_candidate(folder)``, grade it, promote it if it is the best so far."""
        self.next_at = (step // self.every + 1) * self.every
        cand = self.out / CANDIDATE_DIR
        shutil.rmtree(cand, ignore_errors=True)
        cand.mkdir()
        save_candidate(cand)
        score: Score
        if self.foreign:
            score = validate_foreign(self.out, CANDIDATE_DIR, step, foreign.FOREIGN_VALIDATION_SEEDS)
        elif self.scenarios:
            score = validate_scenarios(self.out, CANDIDATE_DIR, step, self.tracks, self.scenarios, self.max_seconds)
        else:
            score = validate(self.out, CANDIDATE_DIR, step, self.tracks, self.max_seconds)
        is_best = score.beats(self.best)
        if is_best:
            promote(self.out, cand, score)
            self.best = score
        else:
            shutil.rmtree(cand, ignore_errors=True)
        self.total_s += score.eval_s
        self.session_s += score.eval_s
        self.last_at = step
        row: dict[str, Any] = {"env_steps": step, "wall_s": round(wall_s, 2), "val_best": int(is_best)}
        if isinstance(score, ReturnScore):
            row.update(val_laps=score.episodes, val_return=score.mean_return)
            text = f"mean return {score.mean_return:.1f} ± {score.std_return:.1f} over {score.episodes} episodes"
        elif isinstance(score, ScenarioScore):
            row.update(val_laps=score.runs, val_driving_score=score.driving_score, val_collisions=score.collisions)
            text = (
                f"driving score {score.driving_score:.1f} over {score.runs} scenario runs, {score.collisions} collisions, "
                f"{score.interventions} interventions, stops {score.correct_stops} ok / {score.unnecessary_stops} unnecessary"
            )
        else:
            row.update(
                val_clean_laps=score.clean_laps,
                val_laps=score.tracks,
                val_autonomy_pct=score.autonomy_pct,
                val_rmse_m=score.lateral_rmse_m,
                val_mph=score.mean_speed_mph,
            )
            text = (
                f"{score.clean_laps}/{score.tracks} clean laps, autonomy {score.autonomy_pct:.1f} %, "
                f"RMSE {score.lateral_rmse_m:.3f} m, {score.mean_speed_mph:.1f} mph"
            )
        self.curve.add(row)
        if self.on_validation is not None:
            self.on_validation(dict(row), self.best)
        if log is not None:
            log(f"validation at {step:,} steps: {text} ({score.eval_s:.0f} s)" + ("  -> best" if is_best else ""))
        return score

    def state(self) -> dict[str, Any]:
        return {"validation_s": self.total_s, "validated_at": self.last_at}

    def postfix(self) -> str:
        b = self.best
        if b is None:
            return ""
        if isinstance(b, ReturnScore):
            what = f"{b.mean_return:.0f}"
        elif isinstance(b, ScenarioScore):
            what = f"DS {b.driving_score:.0f}"
        else:
            what = f"{b.clean_laps}/{b.tracks}"
        return f"  best {what} @{b.env_steps // 1000}k"
