"""The learn-to-drive demo: record → analyse → train → evaluate on held-out tracks → film a lap → obstacles → RL → report.html.

The obstacle stage (``agv_scenarios``) drives the avoiding expert, the model just cloned and the plain expert
through obstacle scenarios on the first held-out track (a held-out scenario seed; warning from ground truth)
and films the avoiding expert's warned pass with the warning and protective fields drawn.

The RL stage (``rl_steps`` > 0) comes last, so every figure of the earlier stages is what it was without
it: DQN (``dqn-pre-cnn``) learns on the frozen trunk of the network this demo just cloned, keeps its
best validated checkpoint (:mod:`drivelab.rl.validate`) and drives the same held-out tracks; the report
compares cloning, RL and the expert in one table.

What OUT holds::

    data/  analysis/                 the expert's recording and its figures
    pilots/pilotnet/                 the cloned PilotNet      } every pilot the demo trains: each is graded
    pilots/dqn-pre-cnn/              the RL run (--rl-steps)  } again by ``drivelab evaluate OUT/pilots/NAME``
    evaluation/                      evaluation.json, agv_evaluation.json, rl_evaluation.json (per track and run);
                                     summary.png, worst_track_STEM.png (STEM: the pilot's folder name, or expert)
    autonomous_lap.mp4  obstacle_avoided.mp4  report.html  demo.json

``demo.json`` (paths relative to OUT; a figure that does not exist, e.g. no clearance without a pass, is null)::

    {"config": {DemoConfig's fields}, "times_s": {stage: wall seconds},
     "sections": {
       "cloning": {"tracks": [...], "laps", "max_seconds", "evaluation": "evaluation/evaluation.json",
                   "summary_plot": "evaluation/summary.png" (every pilot of the held-out tracks, RL's too), "video",
                   "training": {"rows", "epochs_done", "best_epoch", "best_val_mse", "samples_per_s"},
                   "pilots": [PILOT (the cloned model), PILOT (the expert)]},
       "obstacles": {"track", "scenarios": [...], "scenario_seed", "evaluation", "video",     (with agv_scenarios)
                     "pilots": [{"name", "folder", "overall": ScenarioEvaluation.overall()}, ...]},
       "rl": {"agent", "description", "env_steps", "episodes", "train_wall_s", "validation_s",  (with rl_steps)
              "best": the best validation or null, "checkpoint": "best" | "last", "evaluation",
              "pilots": [PILOT (cloned), PILOT (RL), PILOT (expert)]}}}

    PILOT = {"name", "folder": "pilots/NAME" or null (built in), "overall": Evaluation.overall() (autonomy_pct,
             mean_track_autonomy_pct, interventions, clean_laps, lateral_rmse_m, max_abs_offset_m, mean_speed_mph, ...),
             "worst_track": {"track", "autonomy_pct", "interventions", "lateral_rmse_m", "max_abs_offset_m", "plot"}}
"""

from __future__ import annotations

import json
import shutil
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from drivelab.data.augment import AugmentConfig
from drivelab.data.frame_cache import CACHE_DIR
from drivelab.demo_report import SUMMARY_PLOT, DemoPilot, plot_pilots, write_report
from drivelab.errors import ConfigError
from drivelab.sim.world import WorldConfig

if TYPE_CHECKING:
    from drivelab.driving import Evaluation


@dataclass(frozen=True)
class DemoConfig:
    train_tracks: tuple[int, ...] = (0, 1, 2, 3, 4, 5)
    seconds_per_track: float = 60.0
    noise_std: float = 0.1
    record_speed_mph: float = 20.0
    epochs: int = 8
    patience: int = 3
    eval_tracks: tuple[int, ...] = tuple(range(10000, 10020))
    eval_laps: int = 1
    eval_max_seconds: float | None = None
    drive_speed_mph: float = 9.0
    video_seconds: float | None = None  #: None: a whole lap
    jobs: int = 2
    seed: int = 0
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    #: env steps of dqn-pre-cnn on the cloned trunk (0: no RL stage). Off by default: measured on 2026-12-15 with nothing
    #: else running, the first five stages took 12.3 min and, later that day (the machine slower), 13.6 min; a 10k-step RL
    #: stage (83 s of training, then its 20-track evaluation) took the demo past 16.5 min, over its 15-minute budget;
    #: ``drivelab demo --rl-steps 10000`` runs it.
    rl_steps: int = 0
    rl_eval_every: int = 5_000  #: env steps between validations that keep the best checkpoint (0: the last drives)
    rl_val_tracks: tuple[int, ...] = (9990,)  #: reserved validation tracks (never trained on, not held out)
    rl_val_seconds: float = 60.0  #: simulated seconds per validation drive
    rl_buffer: int | None = None  #: replay capacity (None: the agent's)
    rl_env_overrides: tuple[tuple[str, object], ...] = ()  #: LaneFollow-v0 fields for the RL training env (tiny: one track, no scenery)
    #: the obstacle section (issue 10): these scenarios on the first held-out track, each at ``agv_seed`` (empty: no section)
    agv_scenarios: tuple[str, ...] = ("lane_box", "road_blocked", "shoulder", "slow_vehicle")
    agv_seed: int = 20000  #: a held-out scenario seed (as benchmarks/agv.py uses; no test names it)
    #: filmed with the avoiding expert: the warning, the pass and the return (a scenario whose expected action is "pass")
    agv_video_scenario: str = "lane_box"
    agv_max_seconds: float | None = None  #: simulated seconds per scenario run (None: the route's own time limit)
    agv_video_seconds: float | None = None  #: the obstacle video's length cap (None: about 35 m before the obstacle to 35 m past it)

    def __post_init__(self) -> None:
        from drivelab.sim.scenario import check_scenario_seeds, scenario_info

        for name in self.agv_scenarios:
            scenario_info(name)  # an unknown name lists the valid ones
        if self.agv_scenarios:
            check_scenario_seeds([self.agv_seed])
            if scenario_info(self.agv_video_scenario).action != "pass":
                raise ConfigError(
                    f"DemoConfig.agv_video_scenario must be a scenario to pass and come back from, got {self.agv_video_scenario!r}"
                )
            if self.agv_video_seconds is not None and not self.agv_video_seconds > 0:
                raise ConfigError(f"DemoConfig.agv_video_seconds must be > 0 (or None), got {self.agv_video_seconds!r}")

    @classmethod
    def quick(cls, seed: int = 0) -> DemoConfig:
        return cls(
            train_tracks=(0, 1, 2, 3),
            seconds_per_track=40.0,
            epochs=4,
            patience=2,
            eval_tracks=(10000, 10001),
            eval_max_seconds=60.0,
            video_seconds=20.0,
            seed=seed,
            rl_steps=0,  # --quick --rl-steps 3000 adds the stage (~1 min)
            rl_eval_every=1_500,
            rl_val_tracks=(9990,),
            rl_val_seconds=30.0,
            agv_scenarios=("lane_box",),  # measured 2026-12-15: 27 s with road_blocked too, the quick demo took 189 s
            agv_video_seconds=12.0,
        )

    @classmethod
    def tiny(cls) -> DemoConfig:
        """For the test suite: every stage runs, in seconds."""
        return cls(
            train_tracks=(0,),
            seconds_per_track=6.0,
            epochs=1,
            patience=1,
            eval_tracks=(10000,),
            eval_max_seconds=6.0,
            video_seconds=2.0,
            jobs=1,
            rl_steps=200,
            rl_eval_every=100,
            rl_val_tracks=(9990,),
            rl_val_seconds=2.0,
            rl_buffer=500,
            rl_env_overrides=(("track_pool", 1), ("world", WorldConfig(scenery=False))),
            agv_scenarios=("lane_box",),
            agv_seed=0,  # a training scenario seed: the held-out ones are for the benchmark and the demo only
            agv_max_seconds=6.0,
            agv_video_seconds=2.0,
        )


def run_demo(out_dir: str | Path, config: DemoConfig | None = None, progress: bool = True, log=print) -> Path:  # noqa: ANN001
    from drivelab.cloning.pilot import ModelPilot
    from drivelab.cloning.train import TrainConfig, train
    from drivelab.data.analysis import analyze
    from drivelab.driving import (
        ExpertLabelPart,
        PilotOptions,
        VideoPart,
        drive,
        evaluate,
        pilot_spec,
        record,
        table,
        write_json,
    )
    from drivelab.sim.simulator import Simulator

    cfg = config or DemoConfig()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    times: dict[str, float] = {}
    for sub in ("data", "analysis", PILOTS, "evaluation"):  # the demo's own folders start fresh
        shutil.rmtree(out / sub, ignore_errors=True)
    model_dir = out / PILOTS / CLONED_PILOT
    n = 5 + bool(cfg.agv_scenarios) + bool(cfg.rl_steps)

    t = time.perf_counter()
    log(f"[1/{n}] recording the expert (steering noise {cfg.noise_std}) on training tracks {list(cfg.train_tracks)}")
    rec = record(
        out / "data",
        list(cfg.train_tracks),
        laps=None,
        seconds=cfg.seconds_per_track,
        noise_std=cfg.noise_std,
        speed_mph=cfg.record_speed_mph,
        seed=cfg.seed,
        progress=progress,
    )
    times["record"] = time.perf_counter() - t
    log(f"      {rec['rows']} rows, {rec['realtime_factor']:.1f}x real time")

    t = time.perf_counter()
    log(f"[2/{n}] analysing the recording")
    stats, figs = analyze([out / "data"], out / "analysis", balance=None, seed=cfg.seed)
    times["analyze"] = time.perf_counter() - t
    log(stats.table())

    t = time.perf_counter()
    log(f"[3/{n}] training PilotNet for up to {cfg.epochs} epochs")
    tcfg = TrainConfig(epochs=cfg.epochs, patience=cfg.patience, seed=cfg.seed, augment=cfg.augment)
    res = train([out / "data"], model_dir, tcfg, progress=progress, log_fn=lambda m: log("      " + m))
    times["train"] = time.perf_counter() - t
    # the decoded frames sped the epochs up and are needed no more: 4.7 GB for the default demo, against 0.4 GB of JPEGs
    shutil.rmtree(out / "data" / CACHE_DIR, ignore_errors=True)

    t = time.perf_counter()
    log(f"[4/{n}] evaluating on held-out tracks {cfg.eval_tracks[0]}..{cfg.eval_tracks[-1]} at {cfg.drive_speed_mph} mph")
    options = PilotOptions(speed_mph=cfg.drive_speed_mph)
    evals = evaluate(
        [pilot_spec(model_dir, options), pilot_spec("expert", options)],
        list(cfg.eval_tracks),
        cfg.eval_laps,
        max_seconds=cfg.eval_max_seconds,
        progress=progress,
        jobs=cfg.jobs,
    )
    _rename(evals[0], CLONED_LABEL)
    write_json(evals, out / "evaluation" / "evaluation.json")
    times["evaluate"] = time.perf_counter() - t
    log(table(evals))

    t = time.perf_counter()
    log(f"[5/{n}] filming an autonomous lap")
    track = cfg.eval_tracks[0]
    video = out / "autonomous_lap.mp4"
    pilot = ModelPilot.load(model_dir, speed_mph=cfg.drive_speed_mph)
    vres = drive(
        Simulator(track), pilot, laps=1, max_seconds=cfg.video_seconds, parts=[ExpertLabelPart(), VideoPart(video)], progress=progress
    )
    times["video"] = time.perf_counter() - t

    agv = _agv_stage(out, cfg, 6, n, times, progress, log) if cfg.agv_scenarios else None
    rl = _rl_stage(out, cfg, n, times, progress, log) if cfg.rl_steps else None

    t = time.perf_counter()
    cloned = DemoPilot(CLONED_LABEL, _relative(model_dir, out), evals[0])
    pilots = [cloned, *([DemoPilot(rl["name"], rl["folder"], rl["evaluation"])] if rl else []), DemoPilot("expert", None, evals[1])]
    worst = plot_pilots(out, pilots)
    times["plots"] = time.perf_counter() - t
    report = out / "report.html"
    write_report(report, cfg, DemoConfig(), rec, stats, figs, res, pilots, worst, vres, video.name, times, rl, agv)
    summary = _summary(cfg, times, rec, res, pilots, worst, video.name, agv, rl)
    (out / "demo.json").write_text(json.dumps(summary, indent=2, default=str))
    log(f"done in {sum(times.values()):.0f} s: {report}")
    return report


PILOTS = "pilots"  #: OUT/pilots/NAME: every pilot the demo trains, each gradable by ``drivelab evaluate OUT/pilots/NAME``
CLONED_PILOT = "pilotnet"  #: the cloned model's folder name
CLONED_LABEL = "cloned PilotNet (this demo)"


def _relative(path: Path, out: Path) -> str:
    return path.relative_to(out).as_posix()


def _rename(evaluation: Evaluation, name: str) -> None:
    """Name a pilot in its tables, plots and JSON: the evaluation and each of its drives."""
    evaluation.pilot = name
    for r in evaluation.results:
        r.pilot = name


def _summary(cfg: DemoConfig, times: dict, rec: dict, res, pilots: list[DemoPilot], worst: dict, video: str, agv, rl) -> dict:  # noqa: ANN001
    """demo.json (its shape: the module docstring)."""

    def entry(p: DemoPilot) -> dict:
        return {"name": p.name, "folder": p.folder, "overall": p.evaluation.overall(), "worst_track": worst[p.name]}

    cloned, expert = pilots[0], pilots[-1]
    sections: dict[str, dict] = {
        "cloning": {
            "tracks": list(cfg.eval_tracks),
            "laps": cfg.eval_laps,
            "max_seconds": cfg.eval_max_seconds,
            "training": {
                "rows": rec["rows"],
                "epochs_done": res.epochs_done,
                "best_epoch": res.best_epoch,
                "best_val_mse": min(res.val_mse) if res.val_mse else None,
                "samples_per_s": res.samples_per_s,
            },
            "evaluation": "evaluation/evaluation.json",
            "summary_plot": SUMMARY_PLOT,
            "video": video,
            "pilots": [entry(cloned), entry(expert)],
        }
    }
    if agv is not None:
        from drivelab.driving.scenario_report import json_clean

        folders = {CLONED_LABEL: cloned.folder}
        sections["obstacles"] = {
            "track": agv["track"],
            "scenarios": list(cfg.agv_scenarios),
            "scenario_seed": cfg.agv_seed,
            "evaluation": "evaluation/agv_evaluation.json",
            "video": agv["video"],
            "pilots": [{"name": e.pilot, "folder": folders.get(e.pilot), "overall": json_clean(e.overall())} for e in agv["evals"]],
        }
    if rl is not None:
        info = {k: v for k, v in rl.items() if k not in ("name", "folder", "evaluation")}
        sections["rl"] = info | {"evaluation": "evaluation/rl_evaluation.json", "pilots": [entry(p) for p in pilots]}
    return {"config": asdict(cfg), "times_s": times, "sections": sections}


AGV_VIDEO = "obstacle_avoided.mp4"
AGV_VIDEO_MARGIN_M = 35.0  #: the obstacle video starts this far before the first obstacle and ends this far past it


def _agv_stage(out: Path, cfg: DemoConfig, k: int, n: int, times: dict, progress: bool, log) -> dict:  # noqa: ANN001
    """Obstacles on a held-out track: the avoiding expert, the cloned model and the plain expert in every scenario, one filmed pass."""
    from drivelab.driving import PilotOptions, VideoPart, pilot_spec
    from drivelab.driving.scenario_metrics import run_scenario
    from drivelab.driving.scenario_report import agv_table, evaluate_scenarios, write_agv_json
    from drivelab.driving.warning import WarningPart
    from drivelab.sim.scenario import ScenarioConfig
    from drivelab.sim.simulator import Simulator
    from drivelab.types import MPH_TO_MPS

    t = time.perf_counter()
    track = cfg.eval_tracks[0]
    log(f"[{k}/{n}] obstacles on held-out track {track}: {', '.join(cfg.agv_scenarios)} (scenario seed {cfg.agv_seed})")
    options = PilotOptions(speed_mph=cfg.drive_speed_mph)
    specs = [pilot_spec("expert-avoid", options), pilot_spec(out / PILOTS / CLONED_PILOT, options), pilot_spec("expert", options)]
    evals = evaluate_scenarios(specs, [track], cfg.agv_scenarios, [cfg.agv_seed], progress=progress, max_seconds=cfg.agv_max_seconds)
    cloned = evals[1]
    cloned.pilot = CLONED_LABEL
    for r in cloned.runs:
        r.pilot = CLONED_LABEL
    write_agv_json(evals, out / "evaluation" / "agv_evaluation.json")
    log(agv_table(evals))

    # film the avoiding expert from shortly before the first obstacle until it is back in its lane; the drive goes on over
    # the whole route (unfilmed, fast), so the figures quoted beside the video are the complete run's
    sim = Simulator(track)
    speed = cfg.drive_speed_mph * MPH_TO_MPS
    first_m = min(o.s_m for o in ScenarioConfig(cfg.agv_video_scenario, cfg.agv_seed).build(sim.track).obstacles)
    from_s = max(0.0, (first_m - AGV_VIDEO_MARGIN_M) / speed)  # constant speed from the start: about 35 m before it
    until_s = (first_m + AGV_VIDEO_MARGIN_M) / speed
    if cfg.agv_video_seconds is not None:
        until_s = min(until_s, from_s + cfg.agv_video_seconds)
    warning = WarningPart()
    video = VideoPart(out / AGV_VIDEO, warning=warning, from_s=from_s, until_s=until_s)
    limit = None if cfg.agv_max_seconds is None else max(cfg.agv_max_seconds, until_s)  # a cut route is still filmed
    run, _ = run_scenario(sim, specs[0].build(), cfg.agv_video_scenario, cfg.agv_seed, speed, parts=[warning, video], max_seconds=limit)
    times["agv"] = time.perf_counter() - t
    log(f"      {video.writer.frames} video frames; {len(cfg.agv_scenarios) * len(specs)} scenario runs")
    return {"evals": evals, "track": track, "video": AGV_VIDEO, "video_run": run, "video_from_s": from_s}


RL_AGENT = "dqn-pre-cnn"  #: also its run folder's name under OUT/pilots


def _rl_stage(out: Path, cfg: DemoConfig, n: int, times: dict, progress: bool, log) -> dict:  # noqa: ANN001
    """Train dqn-pre-cnn on the demo's cloned trunk (one env, seeded), then drive its best checkpoint on the held-out tracks."""
    from drivelab.driving import evaluate, pilot_spec, table, write_json
    from drivelab.rl.agents import agent_spec
    from drivelab.rl.options import TrainOptions
    from drivelab.rl.train import train
    from drivelab.rl.validate import read_best

    run_dir = out / PILOTS / RL_AGENT
    t = time.perf_counter()
    log(f"[{n}/{n}] reinforcement learning: {RL_AGENT} on the cloned network's frozen trunk, {cfg.rl_steps:,} env steps")
    state = train(
        TrainOptions(
            agent=RL_AGENT,
            out=run_dir,
            steps=cfg.rl_steps,
            n_envs=1,  # as benchmarks/rl_learning.py measures it
            seed=cfg.seed,
            pretrained=str(out / PILOTS / CLONED_PILOT),
            progress=progress,
            buffer_size=cfg.rl_buffer,
            checkpoint_every=cfg.rl_steps,
            save_replay=False,  # the demo never resumes
            eval_every=cfg.rl_eval_every,
            val_tracks=cfg.rl_val_tracks,
            val_max_seconds=cfg.rl_val_seconds,
            env_overrides=cfg.rl_env_overrides,
        )
    )
    times["rl_train"] = time.perf_counter() - t
    best = read_best(run_dir)
    log(
        f"      {state['num_timesteps']:,} steps, {state['episodes']} episodes, {state['wall_s']:.0f} s training"
        + (f", best validation at {best.env_steps:,} steps" if best else "")
    )
    t = time.perf_counter()
    (rl_eval,) = evaluate(
        [pilot_spec(run_dir)],
        list(cfg.eval_tracks),
        cfg.eval_laps,
        max_seconds=cfg.eval_max_seconds,
        progress=progress,
        jobs=cfg.jobs,
    )
    checkpoint = "best" if best else "last"
    name = f"{RL_AGENT} (RL, {checkpoint} checkpoint)"
    _rename(rl_eval, name)
    write_json([rl_eval], out / "evaluation" / "rl_evaluation.json")
    times["rl_evaluate"] = time.perf_counter() - t
    log(table([rl_eval]))
    return {
        "agent": RL_AGENT,
        "description": agent_spec(RL_AGENT).description,
        "env_steps": int(state["num_timesteps"]),
        "episodes": int(state["episodes"]),
        "train_wall_s": round(float(state["wall_s"]), 1),
        "validation_s": round(float(state.get("validation_s", 0.0)), 1),
        "best": best.to_json() if best else None,
        "checkpoint": checkpoint,
        "name": name,
        "folder": _relative(run_dir, out),
        "evaluation": rl_eval,
    }
