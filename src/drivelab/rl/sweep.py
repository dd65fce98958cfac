"""``drivelab rl sweep``: agents × hyper-parameter settings × seeds as Ray Tune trials, and one table and one plot of them.

A trial is one whole :func:`drivelab.rl.train.train` run (``--envs`` envs, validated as ``drivelab rl train``
validates) into ``DIR/runs/<trial>/``. It reports to Tune after every validation (that validation and the best score
so far) and once at the end: the run's figures and its learning curve (as JSON). Everything the driver needs comes
back as Tune metrics, so a cluster needs no shared filesystem; the run folders stay on the nodes that trained them.
The driver records each finished trial in ``DIR/trials/<trial>.json`` the moment Tune reports it finished, and
writes from those records::

    sweep.json            what the sweep trains: agents, seeds, grid and the training options (--resume checks them)
    trials/<trial>.json   one finished trial: agent, setting, seed, its figures and learning curve (what Tune sent back)
    sweep_trials.csv      one row per finished trial
    sweep.csv, sweep.md   one row per agent × setting: mean and std over its seeds of the figures that matter
    learning_curves.png   episode return and validation against env steps: a colour per setting, seeds thin, the mean thick
    runs/<trial>/         the trial's run folder (drivelab evaluate DIR/runs/<trial> grades it), on the node that ran it
    tune/session_N/       Tune's own records of the N-th call

A setting is one combination of the ``--grid`` values (``learning_rate=0.0005__buffer_size=20000``; ``default``
without a grid); a trial's name is ``<agent>__<setting>__seed=<seed>``. ``--resume`` runs only the trials that have
no record (a trial interrupted midway continues from its run folder's last checkpoint when it lands on the node that
holds it, as ``drivelab rl train --resume`` does; elsewhere it starts over). The std is the sample standard deviation
over the seeds (n − 1; nan for a single seed).

Ray is an optional extra (``pip install -e '.[ray]'``), imported only when a sweep runs.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import logging
import math
import os
import shutil
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from drivelab._ray import RAY_HINT, import_ray, init_ray, local_cpus
from drivelab.errors import ConfigError, IncompatibleModelError
from drivelab.rl.agents import agent_spec, check_positive_int, hyper_value
from drivelab.rl.learning_curve import episode_rows, read_curve, validation_rows
from drivelab.rl.options import DEFAULT_EVAL_EVERY, DEFAULT_VAL_MAX_SECONDS, DEFAULT_VAL_TRACKS, TrainOptions
from drivelab.rl.runfolder import LAST_DIR, json_norm, write_json
from drivelab.rl.sweep_report import plot_learning_curves, write_tables
from drivelab.rl.train import check_options, train
from drivelab.rl.validate import ValidationScore, read_best

SWEEP_FORMAT = "drivelab-rl-sweep"
SWEEP_VERSION = 1
RECORD_DIR = "trials"  #: in a sweep folder: one JSON record per finished trial
RUNS_DIR = "runs"  #: in a sweep folder: one run folder per trial
TUNE_DIR = "tune"  #: in a sweep folder: Tune's records, one session_N per call

#: the options every trial of a sweep shares; --resume refuses a call that changes one of them
_SHARED = ("steps", "n_envs", "eval_every", "val_tracks", "val_max_seconds", "buffer_size", "pretrained", "torch_threads", "env_overrides")


@dataclass(frozen=True)
class SweepOptions:
    """One ``drivelab rl sweep`` call."""

    agents: tuple[str, ...]  #: keys of :data:`drivelab.rl.agents.AGENTS`
    seeds: tuple[int, ...]
    out: Path  #: the sweep folder
    steps: int | None = None  #: env steps of every trial (None: each agent's default)
    #: (hyper-parameter, values): every combination of the values is a setting, trained for every agent and seed; the
    #: names are fields every agent's hyper-parameter dataclass has (:func:`drivelab.rl.agents.tunable_fields`)
    grid: tuple[tuple[str, tuple[Any, ...]], ...] = ()
    ray_address: str | None = None  #: None: start a local Ray instance; "auto", "HOST:6379" or "ray://HOST:10001": join a cluster
    num_cpus: int | None = None  #: CPUs of the local Ray instance (None: the CPUs this process may run on)
    cpus_per_trial: float = 1.0  #: Ray CPUs each trial holds: trials run side by side as the CPUs allow
    resume: bool = False  #: continue the sweep in ``out``: the trials recorded there are not run again
    n_envs: int = 1  #: envs per trial (TrainOptions.n_envs; more than 1 wants as many --cpus-per-trial)
    eval_every: int = DEFAULT_EVAL_EVERY
    val_tracks: tuple[int, ...] = DEFAULT_VAL_TRACKS
    val_max_seconds: float | None = DEFAULT_VAL_MAX_SECONDS
    buffer_size: int | None = None
    pretrained: str | None = None  #: dqn-pre-cnn: the cloned model folder (a path every node can read)
    torch_threads: int = 1
    checkpoint_every: int = 10_000  #: env steps between a trial's checkpoints (what an interrupted trial continues from)
    env_overrides: tuple[tuple[str, Any], ...] = ()  #: EnvConfig fields for LaneFollow-v0 (tests: a fixed easy track)
    progress: bool = True  #: a progress bar of the trials


@dataclass(frozen=True)
class Trial:
    """One training run of a sweep: an agent, a setting of the grid's hyper-parameters, a seed."""

    agent: str
    hyper: tuple[tuple[str, Any], ...]  #: the setting: (field, value) pairs, values converted and checked
    seed: int

    @property
    def setting(self) -> str:
        return setting_name(self.hyper)

    @property
    def name(self) -> str:
        return f"{self.agent}__{self.setting}__seed={self.seed}"


def setting_name(hyper: Sequence[tuple[str, Any]]) -> str:
    """``learning_rate=0.0005__buffer_size=20000``, or ``default`` for the agent's own hyper-parameters."""
    return "__".join(f"{k}={_text(v)}" for k, v in hyper) or "default"


def _text(v: Any) -> str:
    return str(v).lower() if isinstance(v, bool) else repr(v) if isinstance(v, float) else str(v)


@dataclass(frozen=True)
class SweepResult:
    """What a sweep call did: every trial of the sweep, those this call ran, those with no record yet, the table."""

    trials: tuple[Trial, ...]
    ran: tuple[str, ...]  #: names of the trials this call ran to the end
    unfinished: tuple[str, ...]  #: names of the trials without a record (failed or interrupted): rerun with --resume
    errors: dict[str, str]  #: a failed trial's name -> its error (Tune's error file, or the message)
    rows: tuple[dict[str, Any], ...]  #: sweep.csv's rows
    markdown: str  #: sweep.md


def plan(opts: SweepOptions) -> list[Trial]:
    """The sweep's trials, agents × settings × seeds in the order given; every option is checked first, with its name."""
    if not opts.agents:
        raise ConfigError("--agents: give at least one agent (drivelab rl agents lists them)")
    if not opts.seeds:
        raise ConfigError("--seeds: give at least one seed")
    for what, items in (("--agents", opts.agents), ("--seeds", opts.seeds)):
        twice = sorted({str(x) for x in items if list(items).count(x) > 1})
        if twice:
            raise ConfigError(f"{what}: {', '.join(twice)} given more than once")
    for s in opts.seeds:
        if isinstance(s, bool) or not isinstance(s, int) or s < 0:
            raise ConfigError(f"--seeds must be integers >= 0, got {s!r}")
    c = opts.cpus_per_trial
    if isinstance(c, bool) or not isinstance(c, (int, float)) or not (math.isfinite(c) and c > 0):
        raise ConfigError(f"--cpus-per-trial must be a positive number of CPUs, got {c!r}")
    if opts.num_cpus is not None:
        check_positive_int("--cpus", opts.num_cpus)
    check_positive_int("--checkpoint-every", opts.checkpoint_every)
    keys = [k for k, _ in opts.grid]
    twice = sorted({k for k in keys if keys.count(k) > 1})
    if twice:
        raise ConfigError(f"--grid: {', '.join(twice)} given more than once")
    specs = [agent_spec(a) for a in opts.agents]
    values: list[list[Any]] = []
    for key, vals in opts.grid:
        if not vals:
            raise ConfigError(f"--grid {key}: give at least one value (--grid {key}=V1,V2)")
        converted = [[hyper_value(spec, key, v, what="--grid") for v in vals] for spec in specs]  # every agent has the field
        if any(c != converted[0] for c in converted):
            raise ConfigError(f"--grid {key}: the agents' fields of that name differ in type ({', '.join(opts.agents)})")
        if len(set(converted[0])) != len(converted[0]):
            raise ConfigError(f"--grid {key}: a value is given twice ({', '.join(map(str, vals))})")
        values.append(converted[0])
    settings = [tuple(zip(keys, combo, strict=True)) for combo in itertools.product(*values)]
    trials = [Trial(a, h, s) for a in opts.agents for h in settings for s in opts.seeds]
    for t in trials:
        check_options(_train_options(opts, t, Path(opts.out)))  # the trials' own checks, before any trial starts
    return trials


def _train_options(opts: SweepOptions, trial: Trial, run_dir: Path, resume: bool = False) -> TrainOptions:
    return TrainOptions(
        agent=trial.agent,
        out=run_dir,
        steps=opts.steps,
        n_envs=opts.n_envs,
        seed=trial.seed,
        resume=resume,
        pretrained=opts.pretrained,
        buffer_size=opts.buffer_size,
        hyper_overrides=trial.hyper,
        checkpoint_every=opts.checkpoint_every,
        progress=False,
        env_overrides=opts.env_overrides,
        torch_threads=opts.torch_threads,
        eval_every=opts.eval_every,
        val_tracks=tuple(opts.val_tracks),
        val_max_seconds=opts.val_max_seconds,
    )


# ---------------------------------------------------------------------------------------------------------------------
# one trial, in a Ray worker


def _validation_metrics(row: dict[str, Any], best: Any) -> dict[str, Any]:
    """What a trial reports to Tune after a validation: that validation and the best score so far."""
    m: dict[str, Any] = {"final": 0, "env_steps": int(row["env_steps"])}
    for k in ("val_clean_laps", "val_laps", "val_autonomy_pct", "val_rmse_m", "val_mph", "val_return"):
        v = row.get(k, "")
        m[k] = float(v) if v not in ("", None) else math.nan
    m.update(_best_metrics(best))
    return m


def _best_metrics(best: Any) -> dict[str, Any]:
    if isinstance(best, ValidationScore):
        return {
            "best_env_steps": best.env_steps,
            "best_clean_laps": best.clean_laps,
            "best_tracks": best.tracks,
            "best_autonomy_pct": best.autonomy_pct,
            "best_rmse_m": best.lateral_rmse_m,
            "best_mph": best.mean_speed_mph,
        }
    return {k: math.nan for k in ("best_env_steps", "best_clean_laps", "best_tracks", "best_autonomy_pct", "best_rmse_m", "best_mph")}


def _num(v: Any) -> float:
    return float(v) if v not in ("", None) else math.nan


def run_metrics(run: Path, state: dict[str, Any]) -> dict[str, Any]:
    """A finished run's figures, as the trial reports them at its end: steps, speed, times, the best and the last
    validation, and the learning curve (``curve_json``: episodes as [env steps, wall s, return, lap fraction],
    validations as [env steps, wall s, clean laps, tracks, autonomy %, RMSE m, mph, 1 if it became the best])."""
    rows = read_curve(run / "learning_curve.csv")
    vals = validation_rows(rows)
    last = vals[-1] if vals else {}
    train_s, val_s = float(state["wall_s"]), float(state.get("validation_s", 0.0))
    curve = {
        "episodes": [[int(r["env_steps"]), _num(r["wall_s"]), _num(r["return"]), _num(r["lap_fraction"])] for r in episode_rows(rows)],
        "validations": [
            [int(r["env_steps"]), _num(r["wall_s"])]
            + [_num(r[k]) for k in ("val_clean_laps", "val_laps", "val_autonomy_pct", "val_rmse_m", "val_mph", "val_best")]
            for r in vals
        ],
    }
    return {
        "final": 1,
        "env_steps": int(state["num_timesteps"]),
        "episodes": int(state["episodes"]),
        "train_s": round(train_s, 2),
        "validation_s": round(val_s, 2),
        "learner_s": round(float(state.get("learner_s", 0.0)), 2),
        "env_steps_per_s": round(int(state["num_timesteps"]) / max(train_s, 1e-9), 2),
        "train_min": round(train_s / 60, 3),
        "wall_min": round((train_s + val_s) / 60, 3),
        **_best_metrics(read_best(run)),
        "last_clean_laps": _num(last.get("val_clean_laps")),
        "last_autonomy_pct": _num(last.get("val_autonomy_pct")),
        "last_rmse_m": _num(last.get("val_rmse_m")),
        "curve_json": json.dumps(curve, separators=(",", ":")),
    }


#: the keys of a trial's final report (:func:`run_metrics`, and whether the trial continued a checkpoint) that its record keeps
FINAL_KEYS = (
    "env_steps",
    "episodes",
    "train_s",
    "validation_s",
    "learner_s",
    "env_steps_per_s",
    "train_min",
    "wall_min",
    "best_env_steps",
    "best_clean_laps",
    "best_tracks",
    "best_autonomy_pct",
    "best_rmse_m",
    "best_mph",
    "last_clean_laps",
    "last_autonomy_pct",
    "last_rmse_m",
    "resumed",
    "curve_json",
)


def _resumable(run: Path) -> bool:
    return (run / "run.json").is_file() and (run / LAST_DIR / "state.json").is_file()


def run_trial(opts: TrainOptions, report: Any) -> dict[str, Any]:
    """One trial: train ``opts.out`` — continued from its last checkpoint when it has one, started over otherwise —
    calling ``report(metrics)`` after each validation and once at the end with :func:`run_metrics`; returns those."""
    out = Path(opts.out)
    resume = _resumable(out)
    if not resume and out.exists():
        shutil.rmtree(out)  # a run that stopped before its first checkpoint: nothing to continue
    state = train(dataclasses.replace(opts, resume=resume), on_validation=lambda row, best: report(_validation_metrics(row, best)))
    final = run_metrics(out, state)
    final["resumed"] = int(resume)
    report(final)
    return final


def _tune_trial(config: dict[str, Any], options: dict[str, TrainOptions]) -> None:
    """The Tune trainable: the trial ``config["trial"]`` of ``options``, reporting with :func:`ray.tune.report`."""
    import cv2
    from ray import tune

    cv2.setNumThreads(1)  # the trial's CPUs are its envs' and learner's, as Ray reserved them
    run_trial(options[config["trial"]], lambda metrics: tune.report(metrics))


# ---------------------------------------------------------------------------------------------------------------------
# the driver


def _import_ray(local: bool = False) -> Any:
    try:
        ray = import_ray(local)
        from ray import tune  # noqa: F401
    except ImportError as e:
        raise ConfigError(f"drivelab rl sweep runs its trials on Ray Tune, which is not installed ({e}): {RAY_HINT}") from None
    return ray


@contextmanager
def _ray_session(opts: SweepOptions) -> Iterator[Any]:
    """Ray, started locally (``num_cpus`` CPUs) or joined (``ray_address``); an instance already running in this process
    (tests) is used as it is. Only an instance started here is shut down at the end."""
    ray = _import_ray(local=opts.ray_address is None)
    started = False
    if not ray.is_initialized():  # a local instance on loopback only, or the cluster joined (drivelab._ray)
        init_ray(opts.ray_address, opts.num_cpus or local_cpus())
        started = True
    try:
        cpus = float(ray.cluster_resources().get("CPU", 0))
        if opts.cpus_per_trial > cpus:
            raise ConfigError(
                f"--cpus-per-trial {opts.cpus_per_trial:g} exceeds the {cpus:g} CPUs of the Ray instance: no trial could start"
                + (" (--cpus N sets the local instance's CPUs)" if opts.ray_address is None else "")
            )
        yield ray
    finally:
        if started:
            ray.shutdown()


@contextmanager
def _quiet_tune() -> Iterator[None]:
    """Tune's per-iteration tables and warnings off: the sweep shows its own progress bar (RAY_AIR_NEW_OUTPUT=0 with
    verbose=0) and its own messages."""
    old = os.environ.get("RAY_AIR_NEW_OUTPUT")
    os.environ["RAY_AIR_NEW_OUTPUT"] = "0"
    tune_log = logging.getLogger("ray.tune")
    level = tune_log.level
    # its notes name Tuner.restore and it logs a failed trial's traceback: the sweep prints --resume and each failed trial's
    # error (the last line; the whole traceback in the error file it names) itself
    tune_log.setLevel(logging.CRITICAL)
    try:
        yield
    finally:
        tune_log.setLevel(level)
        if old is None:
            os.environ.pop("RAY_AIR_NEW_OUTPUT", None)
        else:
            os.environ["RAY_AIR_NEW_OUTPUT"] = old


def _card(opts: SweepOptions) -> dict[str, Any]:
    return json_norm(
        {
            "format": SWEEP_FORMAT,
            "version": SWEEP_VERSION,
            "agents": list(opts.agents),
            "seeds": list(opts.seeds),
            "grid": {k: list(v) for k, v in opts.grid},
            "options": {k: getattr(opts, k) for k in _SHARED},
        }
    )


def _check_sweep(opts: SweepOptions, out: Path) -> None:
    """A new sweep needs a folder without one; a resumed one the sweep.json of a sweep with this call's shared options."""
    path = out / "sweep.json"
    if not opts.resume:
        if path.exists() or (out / RECORD_DIR).exists() or (out / RUNS_DIR).exists():
            raise ConfigError(f"{out} already holds a sweep; use --resume to continue it or another --out")
        return
    if not path.is_file():
        raise ConfigError(f"{out}: no sweep to resume (sweep.json is missing); run it without --resume first")
    old, new = json.loads(path.read_text()).get("options", {}), _card(opts)["options"]
    for key in _SHARED:
        if old.get(key) != new[key]:
            raise IncompatibleModelError(
                f"{out}: cannot resume: the sweep was run with {key} = {old.get(key)!r}, this call gives {new[key]!r}"
            )


def _write_card(opts: SweepOptions, out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    (out / RECORD_DIR).mkdir(exist_ok=True)
    write_json(out / "sweep.json", _card(opts))


def read_records(out: Path) -> dict[str, dict[str, Any]]:
    """The finished trials of the sweep in ``out``, by name."""
    records = {}
    for p in sorted((Path(out) / RECORD_DIR).glob("*.json")):
        rec = json.loads(p.read_text())
        records[rec["trial"]] = rec
    return records


def _record(out: Path, trial: Trial, metrics: dict[str, Any], node: str | None) -> dict[str, Any]:
    rec = {
        "trial": trial.name,
        "agent": trial.agent,
        "setting": trial.setting,
        "hyper": [[k, v] for k, v in trial.hyper],
        "seed": trial.seed,
        "node": node,
        "run_dir": str(out / RUNS_DIR / trial.name),
        **{k: metrics[k] for k in FINAL_KEYS if k in metrics and k != "curve_json"},
        "curve": json.loads(metrics["curve_json"]),
    }
    write_json(out / RECORD_DIR / f"{trial.name}.json", rec)
    return rec


def sweep(opts: SweepOptions) -> SweepResult:
    """Run the sweep's trials that have no record yet on Ray Tune, record each as it finishes, then write the table and
    the plot of every recorded trial of the sweep (:mod:`drivelab.rl.sweep` lists the files)."""
    trials = plan(opts)
    out = Path(opts.out).resolve()
    _check_sweep(opts, out)
    done = set(read_records(out)) & {t.name for t in trials}
    todo = [t for t in trials if t.name not in done]
    ran: list[str] = []
    errors: dict[str, str] = {}
    if todo:
        with _ray_session(opts):  # Ray's errors (not installed, too few CPUs) come before the folder is touched
            _write_card(opts, out)
            ran, errors = _run_on_tune(opts, out, todo, len(trials), len(done))
    else:
        _write_card(opts, out)
    records = read_records(out)
    rows, markdown = write_tables(out, trials, records)
    plot_learning_curves(out / "learning_curves.png", trials, records)
    unfinished = tuple(t.name for t in trials if t.name not in records)
    return SweepResult(tuple(trials), tuple(ran), unfinished, errors, tuple(rows), markdown)


def _run_on_tune(opts: SweepOptions, out: Path, todo: list[Trial], total: int, done: int) -> tuple[list[str], dict[str, str]]:
    from ray import tune
    from tqdm import tqdm

    options = {t.name: _train_options(opts, t, out / RUNS_DIR / t.name) for t in todo}
    by_name = {t.name: t for t in todo}
    ran: list[str] = []
    errors: dict[str, str] = {}
    bar = tqdm(total=total, initial=done, unit="trial", desc="sweep", disable=not opts.progress, dynamic_ncols=True)
    running: dict[str, str] = {}

    def show() -> None:
        bar.set_postfix_str(
            f"running {len(running)}" + (f", failed {len(errors)}" if errors else "") + "".join(f"  {v}" for v in running.values() if v),
            refresh=True,
        )

    class Recorder(tune.Callback):
        """On the driver: a record per finished trial, the progress bar."""

        def on_trial_start(self, iteration: int, trials: list[Any], trial: Any, **info: Any) -> None:
            running[trial.config["trial"]] = ""
            show()

        def on_trial_result(self, iteration: int, trials: list[Any], trial: Any, result: dict[str, Any], **info: Any) -> None:
            name = trial.config["trial"]
            if result.get("final") == 0 and name in running:
                t = by_name[name]
                running[name] = f"s{t.seed}@{int(result['env_steps']):,}: {result['val_clean_laps']:.0f}/{result['val_laps']:.0f}"
                show()

        def on_trial_complete(self, iteration: int, trials: list[Any], trial: Any, **info: Any) -> None:
            name = trial.config["trial"]
            running.pop(name, None)
            result = trial.last_result or {}
            if result.get("final") != 1:
                errors[name] = "the trial ended without its final report"
            else:
                _record(out, by_name[name], result, result.get("hostname") or result.get("node_ip"))
                ran.append(name)
                bar.update(1)
            show()

        def on_trial_error(self, iteration: int, trials: list[Any], trial: Any, **info: Any) -> None:
            name = trial.config["trial"]
            running.pop(name, None)
            errors[name] = _trial_error(trial)
            show()

    session = 1 + sum(1 for p in (out / TUNE_DIR).glob("session_*")) if (out / TUNE_DIR).exists() else 1
    trainable = tune.with_resources(tune.with_parameters(_tune_trial, options=options), {"cpu": opts.cpus_per_trial})
    tuner = tune.Tuner(
        trainable,
        param_space={"trial": tune.grid_search([t.name for t in todo])},
        tune_config=tune.TuneConfig(trial_name_creator=lambda tr: tr.config["trial"], trial_dirname_creator=lambda tr: tr.config["trial"]),
        run_config=tune.RunConfig(
            name=f"session_{session}",
            storage_path=str(out / TUNE_DIR),
            verbose=0,
            callbacks=[Recorder()],
            failure_config=tune.FailureConfig(max_failures=0),
        ),
    )
    try:
        with _quiet_tune():
            tuner.fit()
    finally:
        bar.close()
    return ran, errors


def _trial_error(trial: Any) -> str:
    path = getattr(trial, "error_file", None)
    try:
        text = Path(path).read_text().strip().splitlines() if path else []
    except OSError:
        text = []
    last = text[-1] if text else "failed"
    return f"{last} ({path})" if path else last
