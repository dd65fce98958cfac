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
"""

from __future__ import annotations

import csv
import dataclasses
import math
import shutil
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from drivelab.errors import ConfigError, IncompatibleModelError
from drivelab.rl import foreign
from drivelab.rl.agents import AgentSpec, QLearningConfig, agent_spec, check_positive_int
from drivelab.rl.envs import make_lane_follow, make_vec_env
from drivelab.rl.qlearning import QTable, StateGrid, bellman_update, epsilon
from drivelab.rl.runfolder import (
    CANDIDATE_DIR,
    LAST_DIR,
    PRETRAINED_DIR,
    RUN_FORMAT,
    RUN_VERSION,
    describe_space,
    json_norm,
    load_qtable,
    load_sb3_checkpoint,
    read_run,
    read_state,
    save_qtable,
    save_sb3_checkpoint,
    save_sb3_policy,
    write_json,
)
from drivelab.rl.validate import (
    DEFAULT_EVAL_EVERY,
    DEFAULT_VAL_MAX_SECONDS,
    DEFAULT_VAL_TRACKS,
    ReturnScore,
    ValidationScore,
    check_val_tracks,
    promote,
    read_best,
    validate,
    validate_foreign,
)

# torch, Stable-Baselines3, matplotlib and the cloned model are imported where they are used: importing the trainer stays fast.

EPISODE_FIELDS = ("env_steps", "wall_s", "episode", "return", "length", "progress_m", "lap_fraction", "laps", "end_reason", "track")
#: a validation row (``episode`` empty): clean laps of laps driven on the validation tracks, autonomy, RMSE, speed, 1 if it became the best
#: (a foreign env's validation: ``val_laps`` holds its episodes, ``val_return`` their mean return)
VAL_FIELDS = ("val_clean_laps", "val_laps", "val_autonomy_pct", "val_rmse_m", "val_mph", "val_best", "val_return")
CURVE_FIELDS = EPISODE_FIELDS + VAL_FIELDS


@dataclass(frozen=True)
class TrainOptions:
    """One ``drivelab rl train`` call."""

    agent: str  #: a key of :data:`drivelab.rl.agents.AGENTS`
    out: Path  #: the run folder
    steps: int | None = None  #: total env steps of the run (None: the agent's default)
    n_envs: int = 2  #: parallel envs (subprocesses), so both cores work
    seed: int = 0
    resume: bool = False
    env_id: str | None = None  #: a foreign gymnasium id (e.g. CarRacing-v3) instead of LaneFollow-v0
    pretrained: str | None = None  #: dqn-pre-cnn: the cloned model folder
    freeze: bool = True  #: dqn-pre-cnn: keep the trunk fixed
    buffer_size: int | None = None  #: replay capacity (None: the agent's default)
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


def _hyper(spec: AgentSpec, opts: TrainOptions) -> Any:
    h = spec.hyper
    if opts.buffer_size is not None and hasattr(h, "buffer_size"):
        h = dataclasses.replace(h, buffer_size=check_positive_int("--buffer", opts.buffer_size))
    return h


class CurveWriter:
    """learning_curve.csv, one row per episode and per validation (appended on resume), and its plot."""

    def __init__(self, out: Path, resume: bool) -> None:
        self.path = out / "learning_curve.csv"
        rows = read_curve(self.path) if resume else []
        if not resume or not self.path.exists() or _header(self.path) != list(CURVE_FIELDS):
            # a fresh curve, or one written before the validation columns: rewrite it with today's header
            tmp = self.path.with_suffix(".csv.tmp")
            with tmp.open("w", newline="") as f:
                w = csv.writer(f)
                w.writerow(CURVE_FIELDS)
                w.writerows([[r.get(k) or "" for k in CURVE_FIELDS] for r in rows])
            tmp.replace(self.path)
        self.rows = read_curve(self.path)

    def add(self, row: dict[str, Any]) -> None:
        row = {k: row.get(k, "") for k in CURVE_FIELDS}
        self.rows.append(row)
        with self.path.open("a", newline="") as f:
            csv.writer(f).writerow([row[k] for k in CURVE_FIELDS])

    def recent(self, key: str, n: int = 10) -> float:
        vals = [float(r[key]) for r in episode_rows(self.rows)[-n:]]
        return float(np.mean(vals)) if vals else float("nan")


def _header(path: Path) -> list[str]:
    with path.open(newline="") as f:
        return next(csv.reader(f), [])


def read_curve(path: Path) -> list[dict[str, Any]]:
    """The rows of learning_curve.csv (episodes and validations; see :func:`episode_rows`, :func:`validation_rows`)."""
    if not path.exists():
        return []
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def episode_rows(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [r for r in rows if r.get("episode") not in (None, "")]


def validation_rows(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [r for r in rows if r.get("val_laps") not in (None, "")]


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


class Validator:
    """Validates the policy every ``eval_every`` env steps and keeps the best one as ``RUN/best``."""

    def __init__(self, out: Path, opts: TrainOptions, curve: CurveWriter, state: dict[str, Any], step: int) -> None:
        check_validation_options(opts)
        self.out, self.every, self.curve = out, opts.eval_every, curve
        self.foreign = opts.env_id is not None  # validated by its mean return on foreign.FOREIGN_VALIDATION_SEEDS
        self.tracks = check_val_tracks(opts.val_tracks) if self.every and not self.foreign else ()
        self.max_seconds = opts.val_max_seconds
        self.best: ValidationScore | ReturnScore | None = read_best(out) if opts.resume else None  # a resumed run keeps its best score
        self.total_s = float(state.get("validation_s", 0.0))
        self.session_s = 0.0
        self.last_at = int(state.get("validated_at", -1))
        self.next_at = (step // self.every + 1) * self.every if self.every else math.inf
        shutil.rmtree(out / CANDIDATE_DIR, ignore_errors=True)  # left by an interrupted validation

    def due(self, step: int) -> bool:
        return step >= self.next_at

    def run(self, step: int, wall_s: float, save_candidate: Any, log: Any = None) -> ValidationScore | ReturnScore:
        """Save the policy with ``save_candidate(folder)``, grade it, promote it if it is the best so far."""
        self.next_at = (step // self.every + 1) * self.every
        cand = self.out / CANDIDATE_DIR
        shutil.rmtree(cand, ignore_errors=True)
        cand.mkdir()
        save_candidate(cand)
        score: ValidationScore | ReturnScore
        if self.foreign:
            score = validate_foreign(self.out, CANDIDATE_DIR, step, foreign.FOREIGN_VALIDATION_SEEDS)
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
        if log is not None:
            log(f"validation at {step:,} steps: {text} ({score.eval_s:.0f} s)" + ("  -> best" if is_best else ""))
        return score

    def state(self) -> dict[str, Any]:
        return {"validation_s": self.total_s, "validated_at": self.last_at}

    def postfix(self) -> str:
        b = self.best
        if b is None:
            return ""
        what = f"{b.mean_return:.0f}" if isinstance(b, ReturnScore) else f"{b.clean_laps}/{b.tracks}"
        return f"  best {what} @{b.env_steps // 1000}k"


def plot_curve(csv_path: Path, png_path: Path, title: str) -> None:
    import matplotlib  # imported only to draw: it is slow to import and nothing else here needs it

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    every = read_curve(csv_path)
    rows, vals = episode_rows(every), validation_rows(every)
    # a foreign env has no laps: its episodes' row is the return only
    curves = [("return", "episode return")] + (
        [("lap_fraction", "lap completed (fraction)")] if any(math.isfinite(float(r["lap_fraction"] or "nan")) for r in rows) else []
    )
    n_rows = len(curves) + bool(vals)
    fig, axes = plt.subplots(n_rows, 2, figsize=(10, 1.0 + 2.85 * n_rows), sharey="row", squeeze=False)
    if vals:  # clean laps (%) and autonomy on the validation tracks, the best checkpoint ringed
        vx = np.array([float(r["env_steps"]) for r in vals])
        vw = np.array([float(r["wall_s"]) for r in vals]) / 60
        foreign = vals[-1].get("val_return") not in (None, "")  # a foreign env: its mean return
        if foreign:
            series = [(np.array([float(r["val_return"]) for r in vals]), "o-", "tab:green", "mean return")]
        else:
            clean = np.array([100 * float(r["val_clean_laps"]) / max(float(r["val_laps"]), 1) for r in vals])
            auto = np.array([float(r["val_autonomy_pct"]) for r in vals])
            series = [(clean, "o-", "tab:green", "clean laps %"), (auto, "s--", "tab:purple", "autonomy %")]
        best = np.array([r["val_best"] == "1" for r in vals])
        for j, (x, xlabel) in enumerate(((vx, "env steps"), (vw, "wall time (min, validation excluded)"))):
            ax = axes[-1, j]
            for y, style, color, label in series:
                ax.plot(x, y, style, ms=4, color=color, label=label)
            for k, xb in enumerate(x[best]):  # the policies that became RUN/best
                ax.axvline(xb, color="black", ls=":", lw=1, label="new best checkpoint" if k == 0 else None)
            if not foreign:
                ax.set_ylim(-3, 103)
            ax.set_xlim(left=0)
            ax.set_xlabel(xlabel)
            ax.set_ylabel(f"validation, {vals[-1]['val_laps']} {'episode' if foreign else 'track'}(s)")
            ax.grid(alpha=0.3)
        axes[-1, 0].legend(loc="lower right", fontsize=8)
    if rows:
        steps = np.array([float(r["env_steps"]) for r in rows])
        wall = np.array([float(r["wall_s"]) for r in rows]) / 60
        for i, (key, label) in enumerate(curves):
            y = np.array([float(r[key]) for r in rows])
            k = max(1, min(20, len(y) // 5))
            smooth = np.convolve(y, np.ones(k) / k, mode="valid")
            for j, (x, xlabel) in enumerate(((steps, "env steps"), (wall, "wall time (min)"))):
                ax = axes[i, j]
                ax.plot(x, y, ".", ms=3, alpha=0.35, color="tab:blue")
                ax.plot(x[k - 1 :], smooth, color="tab:red", lw=1.5, label=f"mean of {k}")
                ax.set_xlabel(xlabel)
                ax.set_ylabel(label)
                ax.grid(alpha=0.3)
        axes[0, 0].legend(loc="lower right")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(png_path, dpi=110)
    plt.close(fig)


def _run_meta(spec: AgentSpec, opts: TrainOptions, hyper: Any, steps: int, obs_space: Any, act_space: Any) -> dict[str, Any]:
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


def train(opts: TrainOptions) -> dict[str, Any]:
    """Train (or resume) a run; returns the final state (steps, episodes, wall time, ...)."""
    spec = agent_spec(opts.agent)
    steps = check_positive_int("--steps", opts.steps if opts.steps is not None else spec.default_steps)
    check_positive_int("--envs", opts.n_envs)
    check_validation_options(opts)
    if spec.vf == "pretrained" and not opts.pretrained and not opts.resume:
        raise ConfigError(f"agent {spec.name} needs --pretrained MODEL_DIR (a model folder from drivelab train)")
    if opts.env_id is not None and spec.algorithm == "qlearning":
        raise ConfigError("qlearning runs on drivelab/LaneFollow-v0 only (it needs the driving features d, φ, v)")
    if opts.env_id is not None and spec.extractor != "paper_cnn":
        raise ConfigError(
            f"--env {opts.env_id}: agent {spec.name} needs drivelab's LaneFollow-v0 observation; on a foreign env with "
            "an image observation use --agent dqn-cnn"
        )
    out = Path(opts.out)
    if not opts.resume and (out / "run.json").exists():
        raise ConfigError(f"{out} already holds a run; use --resume to continue it or another --out")
    if opts.resume and not out.exists():
        read_run(out)  # the clear "no such run folder" error
    out.mkdir(parents=True, exist_ok=True)
    (out / LAST_DIR).mkdir(exist_ok=True)
    if spec.algorithm == "qlearning":
        return _train_qlearning(spec, opts, steps, out)
    return _train_sb3(spec, opts, steps, out)


# --- Stable-Baselines3 agents --------------------------------------------------------------------
def _train_sb3(spec: AgentSpec, opts: TrainOptions, steps: int, out: Path) -> dict[str, Any]:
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
    caller_threads = torch.get_num_threads()
    try:
        model = build_model(spec, env, opts.seed, hyper, pretrained=pretrained, freeze=opts.freeze)
        meta = _run_meta(spec, opts, hyper, steps, model.observation_space, model.action_space)
        state: dict[str, Any] = {"num_timesteps": 0, "episodes": 0, "wall_s": 0.0, "learner_s": 0.0}
        if opts.resume:
            old = _check_resume(out, meta)
            meta["total_steps"] = max(steps, int(old.get("total_steps", steps)))
            steps = meta["total_steps"]
            state = load_sb3_checkpoint(model, out / LAST_DIR)
        else:
            write_json(out / "run.json", meta)
        curve = CurveWriter(out, opts.resume)
        learner = {"s": float(state.get("learner_s", 0.0))}
        train_fn = model.train

        def timed_train(*a: Any, **kw: Any) -> None:  # the learner's share of the time
            t = time.perf_counter()
            train_fn(*a, **kw)
            learner["s"] += time.perf_counter() - t

        model.train = timed_train  # type: ignore[method-assign]

        start_wall, wall0 = time.perf_counter(), float(state.get("wall_s", 0.0))
        validator = Validator(out, opts, curve, state, int(model.num_timesteps))
        episodes = {"n": int(state.get("episodes", 0))}
        returns = np.zeros(opts.n_envs)
        lengths = np.zeros(opts.n_envs, int)
        bar = tqdm(total=steps, initial=model.num_timesteps, unit="step", disable=not opts.progress, dynamic_ncols=True, desc=spec.name)
        next_ckpt = {"at": (model.num_timesteps // opts.checkpoint_every + 1) * opts.checkpoint_every}

        def train_wall() -> float:  # training wall time, validations excluded
            return wall0 + time.perf_counter() - start_wall - validator.session_s

        def out_of_time() -> bool:  # --max-minutes: this call's training time
            return opts.max_minutes is not None and train_wall() - wall0 >= 60 * opts.max_minutes

        def snapshot() -> dict[str, Any]:
            return {
                "num_timesteps": int(model.num_timesteps),
                "episodes": episodes["n"],
                "wall_s": train_wall(),
                "learner_s": learner["s"],
                "replay_bytes": replay_bytes(model.observation_space, model.action_space, hyper.buffer_size, opts.n_envs),
                **validator.state(),
            }

        def checkpoint() -> None:
            save_sb3_checkpoint(model, out / LAST_DIR, snapshot(), opts.save_replay)
            plot_curve(curve.path, out / "learning_curve.png", f"{spec.name} on {opts.env_id or 'LaneFollow-v0'} (seed {opts.seed})")

        def run_validation() -> None:
            def save(folder: Path) -> None:  # the policy only: no optimizer moments, no replay
                save_sb3_policy(model, folder, snapshot())

            validator.run(int(model.num_timesteps), train_wall(), save, log=bar.write if opts.progress else None)

        class Progress(BaseCallback):
            def _on_step(self) -> bool:
                rewards, dones, infos = self.locals["rewards"], self.locals["dones"], self.locals["infos"]
                returns[:] += rewards
                lengths[:] += 1
                for i, done in enumerate(dones):
                    if done:
                        info = infos[i]
                        episodes["n"] += 1
                        length_m = info.get("track_length_m") or math.nan
                        progress = float(info.get("progress_m", math.nan))
                        curve.add(
                            {
                                "env_steps": int(model.num_timesteps),
                                "wall_s": round(train_wall(), 2),
                                "episode": episodes["n"],
                                "return": round(float(returns[i]), 4),
                                "length": int(lengths[i]),
                                "progress_m": round(progress, 2),
                                "lap_fraction": round(progress / length_m, 4),
                                "laps": int(info.get("lap", 0)),
                                "end_reason": info.get("end_reason") or "",
                                "track": info.get("track", ""),
                            }
                        )
                        returns[i], lengths[i] = 0.0, 0
                bar.update(len(dones))
                if episodes["n"]:
                    eps = getattr(model, "exploration_rate", None)
                    bar.set_postfix_str(
                        f"return {curve.recent('return'):.1f}"
                        + ("" if opts.env_id else f"  lap {curve.recent('lap_fraction'):.0%}")  # a foreign env has no lap
                        + (f"  ε {eps:.2f}" if eps is not None else "")
                        + validator.postfix(),
                        refresh=False,
                    )
                if validator.due(model.num_timesteps):
                    run_validation()
                if model.num_timesteps >= next_ckpt["at"]:
                    next_ckpt["at"] += opts.checkpoint_every
                    checkpoint()
                if out_of_time() or (opts.stop_after is not None and model.num_timesteps >= opts.stop_after):
                    model._on_step()  # SB3 skips it for the step a callback stops at: keep target sync and ε in step
                    return False
                return True

        remaining = steps - model.num_timesteps
        try:
            if remaining > 0 and (opts.stop_after is None or model.num_timesteps < opts.stop_after):
                torch.set_num_threads(check_positive_int("--threads", opts.torch_threads))
                model.learn(total_timesteps=remaining, callback=Progress(), reset_num_timesteps=not opts.resume)
        except KeyboardInterrupt:
            checkpoint()
            bar.close()
            raise
        ended = model.num_timesteps >= steps or out_of_time()
        if validator.every and ended and validator.last_at != model.num_timesteps:
            run_validation()  # the final policy competes too
        bar.close()
        checkpoint()
        return snapshot()
    finally:
        env.close()
        torch.set_num_threads(caller_threads)  # a caller in the same process (the demo) keeps its own setting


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


# --- tabular Q-learning --------------------------------------------------------------------------
def _train_qlearning(spec: AgentSpec, opts: TrainOptions, steps: int, out: Path) -> dict[str, Any]:
    cfg: QLearningConfig = spec.hyper
    env = make_lane_follow(spec, **dict(opts.env_overrides))
    grid = StateGrid.of(cfg)
    table = QTable(grid.n_states, int(env.action_space.n))
    meta = _run_meta(spec, opts, cfg, steps, env.observation_space, env.action_space)
    state: dict[str, Any] = {"num_timesteps": 0, "episodes": 0, "wall_s": 0.0, "learner_s": 0.0}
    ckpt = out / LAST_DIR
    if opts.resume:
        old = _check_resume(out, meta)
        meta["total_steps"] = steps = max(steps, int(old.get("total_steps", steps)))
        state = read_state(ckpt)
        load_qtable(table.q, ckpt, spec.name)
    else:
        write_json(out / "run.json", meta)
    rng = np.random.default_rng([opts.seed, int(state["num_timesteps"])])
    curve = CurveWriter(out, opts.resume)
    step, episodes = int(state["num_timesteps"]), int(state["episodes"])
    wall0, t0, learner = float(state["wall_s"]), time.perf_counter(), float(state.get("learner_s", 0.0))
    validator = Validator(out, opts, curve, state, step)

    def train_wall() -> float:  # training wall time, validations excluded
        return wall0 + time.perf_counter() - t0 - validator.session_s

    def out_of_time() -> bool:  # --max-minutes: this call's training time
        return opts.max_minutes is not None and train_wall() - wall0 >= 60 * opts.max_minutes

    def snapshot() -> dict[str, Any]:
        return {
            "num_timesteps": step,
            "episodes": episodes,
            "wall_s": train_wall(),
            "learner_s": learner,
            "exploration_rate": epsilon(cfg, step, steps),
            "replay_bytes": 0,
            **validator.state(),
        }

    def save_table(folder: Path) -> None:
        save_qtable(table.q, folder)
        write_json(folder / "state.json", snapshot())

    def checkpoint() -> None:
        save_table(ckpt)
        plot_curve(curve.path, out / "learning_curve.png", f"{spec.name} (seed {opts.seed})")

    def run_validation() -> None:
        validator.run(step, train_wall(), save_table, log=bar.write if opts.progress else None)

    bar = tqdm(total=steps, initial=step, unit="step", disable=not opts.progress, dynamic_ncols=True, desc=spec.name)
    obs, info = env.reset(seed=opts.seed + episodes)
    s = grid.index_obs(obs)
    ret, length = 0.0, 0
    try:
        while step < (steps if opts.stop_after is None else min(steps, opts.stop_after)):
            a = table.act(s, epsilon(cfg, step, steps), rng)
            obs, r, term, trunc, info = env.step(a)
            s2 = grid.index_obs(obs)
            tl = time.perf_counter()
            bellman_update(table.q, s, a, r, s2, term, cfg.alpha, cfg.gamma)
            learner += time.perf_counter() - tl
            s, ret, length, step = s2, ret + r, length + 1, step + 1
            bar.update(1)
            if term or trunc:
                episodes += 1
                progress = float(info["progress_m"])
                curve.add(
                    {
                        "env_steps": step,
                        "wall_s": round(train_wall(), 2),
                        "episode": episodes,
                        "return": round(ret, 4),
                        "length": length,
                        "progress_m": round(progress, 2),
                        "lap_fraction": round(progress / info["track_length_m"], 4),
                        "laps": int(info["lap"]),
                        "end_reason": info["end_reason"] or "",
                        "track": info["track"],
                    }
                )
                bar.set_postfix_str(
                    f"return {curve.recent('return'):.1f}  lap {curve.recent('lap_fraction'):.0%}  ε {epsilon(cfg, step, steps):.2f}"
                    + validator.postfix(),
                    refresh=False,
                )
                obs, info = env.reset()
                s, ret, length = grid.index_obs(obs), 0.0, 0
            if validator.due(step):
                run_validation()
            if step % opts.checkpoint_every == 0:
                checkpoint()
            if out_of_time():
                break
    except KeyboardInterrupt:
        checkpoint()
        bar.close()
        raise
    if validator.every and (step >= steps or out_of_time()) and validator.last_at != step:
        run_validation()  # the final table competes too
    bar.close()
    checkpoint()
    return snapshot()
