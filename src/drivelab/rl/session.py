"""What both training loops share: the run card and its resume checks (:func:`open_run`), and one call's
bookkeeping (:class:`TrainingSession`): episode rows, validation, checkpoints, the training clock, the progress bar."""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from drivelab.errors import IncompatibleModelError
from drivelab.rl.agents import AgentSpec
from drivelab.rl.learning_curve import CurveWriter, episode_row, plot_curve
from drivelab.rl.options import TrainOptions
from drivelab.rl.runfolder import LAST_DIR, RUN_FORMAT, RUN_VERSION, describe_space, json_norm, read_run, write_json
from drivelab.rl.validate import OnValidation, Validator

#: writes a policy into a folder: a checkpoint (``RUN/checkpoint``) or a candidate for validation
SaveFn = Callable[[Path], None]
#: seconds between updates of the progress bar's postfix (recent return, lap, ε, best validation)
POSTFIX_EVERY_S = 0.5


def run_card(spec: AgentSpec, opts: TrainOptions, hyper: Any, steps: int, obs_space: Any, act_space: Any) -> dict[str, Any]:
    """run.json: what this call trains."""
    return {
        "format": RUN_FORMAT,
        "version": RUN_VERSION,
        "agent": spec.name,
        "algorithm": spec.algorithm,
        "env_id": opts.env_id or "drivelab/LaneFollow-v0",
        "foreign_env": opts.env_id is not None,
        "env_kwargs": spec.env_kwargs() if opts.env_id is None else {},  # LaneFollow-v0's settings do not apply to --env
        "env_overrides": dict(opts.env_overrides),
        "seed": opts.seed,
        "n_envs": opts.n_envs,
        "total_steps": steps,
        "pretrained": opts.pretrained,
        "freeze": opts.freeze,
        "hyper": dataclasses.asdict(hyper),
        "observation_space": describe_space(obs_space),
        "action_space": describe_space(act_space),
    }


def _check_resume(out: Path, meta: dict[str, Any]) -> dict[str, Any]:
    old = read_run(out)
    for key in ("agent", "env_id", "env_kwargs", "observation_space", "action_space"):
        if json_norm(old.get(key)) != json_norm(meta.get(key)):
            raise IncompatibleModelError(
                f"{out}: cannot resume: the run was trained with {key} = {old.get(key)!r}, this call gives {meta.get(key)!r}"
            )
    if not (out / LAST_DIR / "state.json").is_file():
        raise IncompatibleModelError(f"{out}: cannot resume: no checkpoint yet (checkpoint/state.json is missing)")
    return old


def open_run(
    out: Path, meta: dict[str, Any], resume: bool, load_checkpoint: Callable[[Path], dict[str, Any]]
) -> tuple[int, dict[str, Any]]:
    """(total steps, state) of a new run (its run.json written) or of a resumed one: checked against this call's
    card ``meta``, its total the larger of both, its state from ``load_checkpoint(RUN/checkpoint)``."""
    if not resume:
        write_json(out / "run.json", meta)
        return meta["total_steps"], {"num_timesteps": 0, "episodes": 0, "wall_s": 0.0, "learner_s": 0.0}
    old = _check_resume(out, meta)
    meta["total_steps"] = max(meta["total_steps"], int(old.get("total_steps", meta["total_steps"])))
    return meta["total_steps"], load_checkpoint(out / LAST_DIR)


class TrainingSession:
    """One call's bookkeeping, from the run's ``state`` at env step ``step`` of ``steps``, for ``n_envs`` envs.

    The training clock excludes validations; ``--max-minutes`` counts this call's training time only.
    ``on_validation``: called after each validation (:func:`drivelab.rl.train.train`).
    """

    def __init__(
        self,
        out: Path,
        opts: TrainOptions,
        state: dict[str, Any],
        step: int,
        steps: int,
        n_envs: int,
        name: str,
        title: str,
        on_validation: OnValidation | None = None,
    ) -> None:
        self.out, self.opts, self.title = out, opts, title
        self.curve = CurveWriter(out, opts.resume)
        self.validator = Validator(out, opts, self.curve, state, step, on_validation)
        self.episodes = int(state.get("episodes", 0))
        self.learner_s = float(state.get("learner_s", 0.0))
        self.wall0, self.started = float(state.get("wall_s", 0.0)), time.perf_counter()
        self.next_checkpoint_at = (step // opts.checkpoint_every + 1) * opts.checkpoint_every
        self.returns, self.lengths = np.zeros(n_envs), np.zeros(n_envs, int)  # of each env's episode in progress
        self.bar = tqdm(total=steps, initial=step, unit="step", disable=not opts.progress, dynamic_ncols=True, desc=name)
        self._postfix_at = 0.0  # when show_progress next writes the bar's postfix

    def train_wall(self) -> float:
        return self.wall0 + time.perf_counter() - self.started - self.validator.session_s

    def out_of_time(self) -> bool:
        return self.opts.max_minutes is not None and self.train_wall() - self.wall0 >= 60 * self.opts.max_minutes

    @contextmanager
    def learning(self) -> Iterator[None]:
        """Times the learner's share of the wall time (``learner_s``)."""
        t = time.perf_counter()
        yield
        self.learner_s += time.perf_counter() - t

    def record(self, step: int, rewards: Any, dones: Any, infos: Any) -> bool:
        """One step of every env (now at env step ``step``): a curve row per episode that ended; True if one did."""
        self.returns += rewards
        self.lengths += 1
        ended = False
        for i, done in enumerate(dones):
            if done:
                self.episodes += 1
                self.curve.add(episode_row(step, self.train_wall(), self.episodes, self.returns[i], self.lengths[i], infos[i]))
                self.returns[i], self.lengths[i] = 0.0, 0
                ended = True
        self.bar.update(len(dones))
        return ended

    def show_progress(self, epsilon: float | None) -> None:
        """The recent episodes' return (and lap on LaneFollow-v0), ε and the best validation beside the bar.

        At most every ``POSTFIX_EVERY_S`` (the bar redraws ten times a second at most) and not without a bar: the recent
        figures read every row of the curve, which at 1,000 episodes cost more than an env step."""
        if self.bar.disable or time.perf_counter() < self._postfix_at:
            return
        self._postfix_at = time.perf_counter() + POSTFIX_EVERY_S
        if self.episodes:
            self.bar.set_postfix_str(
                f"return {self.curve.recent('return'):.1f}"
                + ("" if self.opts.env_id else f"  lap {self.curve.recent('lap_fraction'):.0%}")  # a foreign env has no lap
                + (f"  ε {epsilon:.2f}" if epsilon is not None else "")
                + self.validator.postfix(),
                refresh=False,
            )

    def state(self, step: int, **extra: Any) -> dict[str, Any]:
        """state.json's fields at ``step``; ``extra``: the loop's own (ε, replay size)."""
        return {
            "num_timesteps": step,
            "episodes": self.episodes,
            "wall_s": self.train_wall(),
            "learner_s": self.learner_s,
            **extra,
            **self.validator.state(),
        }

    def validate(self, step: int, save_policy: SaveFn) -> None:
        self.validator.run(step, self.train_wall(), save_policy, log=self.bar.write if self.opts.progress else None)

    def validate_if_due(self, step: int, save_policy: SaveFn) -> None:
        if self.validator.due(step):
            self.validate(step, save_policy)

    def checkpoint_if_due(self, step: int, save_checkpoint: SaveFn) -> None:
        if step >= self.next_checkpoint_at:
            self.next_checkpoint_at += self.opts.checkpoint_every
            self.checkpoint(save_checkpoint)

    def checkpoint(self, save_checkpoint: SaveFn) -> None:
        save_checkpoint(self.out / LAST_DIR)
        plot_curve(self.curve.path, self.out / "learning_curve.png", self.title)

    @contextmanager
    def checkpointed_on_interrupt(self, save_checkpoint: SaveFn) -> Iterator[None]:
        """Ctrl-C checkpoints the run (resumable) before it stops."""
        try:
            yield
        except KeyboardInterrupt:
            self.checkpoint(save_checkpoint)
            self.bar.close()
            raise

    def finish(self, step: int, steps: int, save_policy: SaveFn, save_checkpoint: SaveFn) -> None:
        """The final policy competes too (unless just validated, or the run only paused); then the last checkpoint."""
        if self.validator.every and (step >= steps or self.out_of_time()) and self.validator.last_at != step:
            self.validate(step, save_policy)
        self.bar.close()
        self.checkpoint(save_checkpoint)
