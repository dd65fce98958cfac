"""The learn-to-drive demo: record → analyse → train → evaluate on held-out tracks → film a lap → obstacles → RL → report.html.

The obstacle stage (``agv_scenarios``) drives the avoiding expert, the model just cloned and the plain expert
through obstacle scenarios on the first held-out track (a held-out scenario seed; warning from ground truth)
and films the avoiding expert's warned pass with the warning and protective fields drawn.

The RL stage (``rl_steps`` > 0) comes last, so every figure of the earlier stages is what it was without
it: DQN (``dqn-pre-cnn``) learns on the frozen trunk of the network this demo just cloned, keeps its
best validated checkpoint (:mod:`drivelab.rl.validate`) and drives the same held-out tracks; the report
compares cloning, RL and the expert in one table.
"""

from __future__ import annotations

import base64
import html
import json
import math
import shutil
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

from drivelab.data.augment import AugmentConfig
from drivelab.errors import ConfigError
from drivelab.sim.world import WorldConfig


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
        plot_trajectory,
        record,
        table,
        write_json,
    )
    from drivelab.sim.simulator import Simulator

    cfg = config or DemoConfig()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    times: dict[str, float] = {}
    for sub in ("data", "model", "analysis", "evaluation", "rl"):  # the demo's own folders start fresh
        shutil.rmtree(out / sub, ignore_errors=True)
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
    res = train([out / "data"], out / "model", tcfg, progress=progress, log_fn=lambda m: log("      " + m))
    times["train"] = time.perf_counter() - t

    t = time.perf_counter()
    log(f"[4/{n}] evaluating on held-out tracks {cfg.eval_tracks[0]}..{cfg.eval_tracks[-1]} at {cfg.drive_speed_mph} mph")
    options = PilotOptions(speed_mph=cfg.drive_speed_mph)
    evals = evaluate(
        [pilot_spec(out / "model", options), pilot_spec("expert", options)],
        list(cfg.eval_tracks),
        cfg.eval_laps,
        max_seconds=cfg.eval_max_seconds,
        progress=progress,
        jobs=cfg.jobs,
    )
    (out / "evaluation").mkdir(parents=True, exist_ok=True)
    for model_run, expert_run in zip(evals[0].results, evals[1].results, strict=False):
        plot_trajectory([model_run, expert_run], out / "evaluation" / f"trajectory_track{model_run.track}.png")
    write_json(evals, out / "evaluation" / "evaluation.json")
    times["evaluate"] = time.perf_counter() - t
    log(table(evals))

    t = time.perf_counter()
    log(f"[5/{n}] filming an autonomous lap")
    track = cfg.eval_tracks[0]
    video = out / "autonomous_lap.mp4"
    pilot = ModelPilot.load(out / "model", speed_mph=cfg.drive_speed_mph)
    vres = drive(
        Simulator(track), pilot, laps=1, max_seconds=cfg.video_seconds, parts=[ExpertLabelPart(), VideoPart(video)], progress=progress
    )
    times["video"] = time.perf_counter() - t

    agv = _agv_stage(out, cfg, 6, n, times, progress, log) if cfg.agv_scenarios else None
    rl = _rl_stage(out, cfg, n, times, progress, log) if cfg.rl_steps else None

    report = out / "report.html"
    _write_report(report, cfg, rec, stats, figs, res, evals, vres, video.name, times, rl, agv)
    summary = {"config": asdict(cfg), "times_s": times, "rows": rec["rows"], "evaluation": [e.to_json() for e in evals]}
    if agv is not None:
        from drivelab.driving.agv import json_clean

        summary["agv"] = {e.pilot: json_clean(e.overall()) for e in agv["evals"]}
    if rl is not None:
        summary["rl"] = {k: v for k, v in rl.items() if k != "evaluation"} | {"evaluation": rl["evaluation"].to_json()}
    (out / "demo.json").write_text(json.dumps(summary, indent=2, default=str))
    log(f"done in {sum(times.values()):.0f} s: {report}")
    return report


AGV_VIDEO = "obstacle_avoided.mp4"
CLONED_LABEL = "cloned PilotNet (this demo)"
AGV_VIDEO_MARGIN_M = 35.0  #: the obstacle video starts this far before the first obstacle and ends this far past it


def _agv_stage(out: Path, cfg: DemoConfig, k: int, n: int, times: dict, progress: bool, log) -> dict:  # noqa: ANN001
    """Obstacles on a held-out track: the avoiding expert, the cloned model and the plain expert in every scenario, one filmed pass."""
    from drivelab.driving import PilotOptions, VideoPart, pilot_spec
    from drivelab.driving.agv import WarningPart, agv_table, evaluate_scenarios, run_scenario, write_agv_json
    from drivelab.sim.scenario import ScenarioConfig
    from drivelab.sim.simulator import Simulator
    from drivelab.types import MPH_TO_MPS

    t = time.perf_counter()
    track = cfg.eval_tracks[0]
    log(f"[{k}/{n}] obstacles on held-out track {track}: {', '.join(cfg.agv_scenarios)} (scenario seed {cfg.agv_seed})")
    options = PilotOptions(speed_mph=cfg.drive_speed_mph)
    specs = [pilot_spec("expert-avoid", options), pilot_spec(out / "model", options), pilot_spec("expert", options)]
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


RL_AGENT = "dqn-pre-cnn"


def _rl_stage(out: Path, cfg: DemoConfig, n: int, times: dict, progress: bool, log) -> dict:  # noqa: ANN001
    """Train dqn-pre-cnn on the demo's cloned trunk (one env, seeded), then drive its best checkpoint on the held-out tracks."""
    from drivelab.driving import evaluate, pilot_spec, table, write_json
    from drivelab.rl.agents import agent_spec
    from drivelab.rl.options import TrainOptions
    from drivelab.rl.train import train
    from drivelab.rl.validate import read_best

    t = time.perf_counter()
    log(f"[{n}/{n}] reinforcement learning: {RL_AGENT} on the cloned network's frozen trunk, {cfg.rl_steps:,} env steps")
    state = train(
        TrainOptions(
            agent=RL_AGENT,
            out=out / "rl",
            steps=cfg.rl_steps,
            n_envs=1,  # as benchmarks/rl_learning.py measures it
            seed=cfg.seed,
            pretrained=str(out / "model"),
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
    best = read_best(out / "rl")
    log(
        f"      {state['num_timesteps']:,} steps, {state['episodes']} episodes, {state['wall_s']:.0f} s training"
        + (f", best validation at {best.env_steps:,} steps" if best else "")
    )
    t = time.perf_counter()
    (rl_eval,) = evaluate(
        [pilot_spec(out / "rl")],
        list(cfg.eval_tracks),
        cfg.eval_laps,
        max_seconds=cfg.eval_max_seconds,
        progress=progress,
        jobs=cfg.jobs,
    )
    rl_eval.pilot = f"{RL_AGENT} (RL)"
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
        "checkpoint": "best" if best else "last",
        "evaluation": rl_eval,
    }


def _img(path: Path, alt: str) -> str:
    data = base64.b64encode(path.read_bytes()).decode()
    return f'<img alt="{html.escape(alt)}" src="data:image/png;base64,{data}">'


def _rl_section(path: Path, cfg: DemoConfig, evals, rl: dict | None) -> str:  # noqa: ANN001
    """Cloning, RL and the expert on the same held-out tracks, and the RL learning curve."""
    if rl is None:
        return ""
    rows = [("cloned PilotNet (this demo)", evals[0]), (f"{rl['agent']} (RL, {rl['checkpoint']} checkpoint)", rl["evaluation"])]
    if len(evals) > 1:
        rows.append(("expert", evals[1]))
    head = ["pilot", "autonomy % (mean of tracks)", "interventions", "clean laps", "lateral RMSE m", "max |d| m", "mph"]
    body = []
    for name, ev in rows:
        o = ev.overall()
        cells = [
            html.escape(name),
            f"{o['mean_track_autonomy_pct']:.2f}",
            str(o["interventions"]),
            f"{o['clean_laps']}/{o['tracks'] * cfg.eval_laps}",
            f"{o['lateral_rmse_m']:.3f}",
            f"{o['max_abs_offset_m']:.3f}",
            f"{o['mean_speed_mph']:.1f}",
        ]
        body.append("<tr>" + "".join(f"<td>{c}</td>" for c in cells) + "</tr>")
    best = rl["best"]
    chosen = (
        f"The best validation ({best['clean_laps']}/{best['tracks']} clean laps, autonomy {best['autonomy_pct']:.1f} %, "
        f"RMSE {best['lateral_rmse_m']:.3f} m on reserved tracks {', '.join(map(str, cfg.rl_val_tracks))}, "
        f"{cfg.rl_val_seconds:g} s each) came at {best['env_steps']:,} env steps; that checkpoint drives here."
        if best
        else "No validation ran; the last checkpoint drives here."
    )
    curve = path.parent / "rl" / "learning_curve.png"
    return f"""<h2>Reinforcement learning: DQN on the cloned network's features</h2>
<p><b>{html.escape(rl["agent"])}</b>: {html.escape(rl["description"])}. It learned from reward alone (LaneFollow-v0:
progress along the lane, minus distance from the center, heading error and speed above 10 mph; −20 for leaving the lane) on
random training tracks, starting from the convolutional trunk of the network cloned above: <b>{rl["env_steps"]:,} env steps</b>
({rl["episodes"]} episodes, {rl["train_wall_s"]:.0f} s of training, {rl["validation_s"]:.0f} s of validation, one env,
seed {cfg.seed}). It was validated every {cfg.rl_eval_every:,} steps (and at the end) on tracks never trained on and kept its
best policy. {chosen}</p>
<table><tr>{"".join(f"<th>{h}</th>" for h in head)}</tr>{"".join(body)}</table>
<p>Held-out tracks {cfg.eval_tracks[0]}–{cfg.eval_tracks[-1]}, the same rule for every pilot (the cloned model and the expert
drive at {cfg.drive_speed_mph} mph; the RL agent picks 5 or 10 mph itself).</p>
{_img(curve, "RL learning curve") if curve.exists() else ""}"""


def _agv_section(cfg: DemoConfig, agv: dict | None) -> str:
    """The obstacle scenarios: one row per scenario and pilot, and the filmed pass."""
    if agv is None:
        return ""
    from drivelab.driving.agv import ScenarioEvaluation
    from drivelab.driving.agv import format_or_dash as num
    from drivelab.sim.scenario import scenario_info

    head = [
        "scenario",
        "expected",
        "pilot",
        "route completion %",
        "driving score",
        "collisions",
        "stops correct / unnecessary",
        "min clearance m",
        "back in lane s (max)",
        "warning lead s (min)",
        "missed",
    ]
    body = []
    for name in [*cfg.agv_scenarios, "all"] if len(cfg.agv_scenarios) > 1 else cfg.agv_scenarios:
        action = scenario_info(name).action if name != "all" else ""
        for ev in agv["evals"]:
            o = ScenarioEvaluation(ev.pilot, [r for r in ev.runs if name in ("all", r.scenario)]).overall()
            cells = [
                f"<b>{name}</b>" if name == "all" else name,
                action,
                html.escape(ev.pilot),
                f"{o['route_completion_pct']:.1f}",
                f"<b>{o['driving_score']:.1f}</b>",
                str(o["collisions"]),
                f"{o['correct_stops']} / {o['unnecessary_stops']}",
                num(o["min_clearance_m"]),
                "hit" if o["collisions"] else num(o["return_time_max_s"], ".1f"),
                num(o["lead_time_min_s"]),
                str(o["missed"]),
            ]
            body.append("<tr>" + "".join(f"<td>{c}</td>" for c in cells) + "</tr>")
    run = agv["video_run"]
    lead = f"was warned {min(run.lead_times_s):.2f} s before it would have reached the obstacle" if run.lead_times_s else ""
    facts = [lead or "was not warned"]
    if math.isfinite(run.min_clearance_m):
        facts.append(f"passed with {run.min_clearance_m:.2f} m of clearance")
    if run.returns and math.isfinite(run.returns[0].time_s):
        facts.append(f"was back within 0.3 m of its lane center {run.returns[0].time_s:.1f} s after passing")
    facts.append(f"hit {sum(run.collisions.values())} obstacles on its whole route")
    return f"""<h2>Obstacles on the route: warn, avoid, come back</h2>
<p>Held-out track {agv["track"]}, scenario seed {cfg.agv_seed} (held out). <b>expert-avoid</b> plans around what the simulator
knows (a smooth offset into the free lane with at least 0.5 m of clearance, a stop before a blocked road, a safe gap behind a
slower car); the <b>cloned PilotNet</b> above never saw an obstacle in its training data and only keeps its lane; the plain
<b>expert</b> follows the lane whatever stands on it. The two-stage warning (time to collision below 2.4 s or the warning field,
then the protective field: the stopping distance plus a margin) runs on the simulator's ground truth here; the camera warning
and the camera-only avoiding pilot are <code>drivelab agv</code>'s (docs/agv.md). The driving score is CARLA's: route completion
× 0.65 per box or cone hit × 0.60 per car hit; the clearance is the gap between the car's body and the obstacle's beside
it (0: they touch); "back in lane" is the time until the car was within 0.3 m of its lane center after a pass ("hit": the
run collided instead).</p>
<table><tr>{"".join(f"<th>{h}</th>" for h in head)}</tr>{"".join(body)}</table>
<h3>A warned and avoided obstacle</h3>
<video src="{agv["video"]}" controls muted loop width="960"></video>
<p><b>expert-avoid</b> in <code>{html.escape(cfg.agv_video_scenario)}</code> (filmed from {agv["video_from_s"]:.0f} s of the route):
the top-down view shows the warning field (amber) and the protective field (red), filled while active, and the warning state.
It {", ".join(facts[:-1])} and {facts[-1]}.</p>"""


def _write_report(  # noqa: ANN001
    path: Path,
    cfg: DemoConfig,
    rec: dict,
    stats,
    figs: list[Path],
    res,
    evals,
    vres,
    video: str,
    times: dict,
    rl: dict | None = None,
    agv: dict | None = None,
) -> None:
    model, expert = evals[0], evals[1] if len(evals) > 1 else None
    o = model.overall()
    rows = []
    for i, r in enumerate(model.results):
        e = expert.results[i] if expert else None
        cells = [
            str(r.track),
            f"{r.autonomy_pct:.2f}",
            str(r.interventions),
            str(r.clean_laps),
            f"{r.rmse_offset_m:.3f}",
            f"{r.max_abs_offset_m:.3f}",
            f"{r.mean_speed_mph:.1f}",
        ]
        if e is not None:
            cells += [f"{e.autonomy_pct:.2f}", str(e.interventions), f"{e.rmse_offset_m:.3f}", f"{e.max_abs_offset_m:.3f}"]
        rows.append("<tr>" + "".join(f"<td>{c}</td>" for c in cells) + "</tr>")
    foot = [
        f"<b>all {o['tracks']}</b>",
        f"<b>{o['mean_track_autonomy_pct']:.2f}</b>",
        str(o["interventions"]),
        str(o["clean_laps"]),
        f"{o['lateral_rmse_m']:.3f}",
        f"{o['max_abs_offset_m']:.3f}",
        f"{o['mean_speed_mph']:.1f}",
    ]
    if expert:
        eo = expert.overall()
        foot += [
            f"{eo['mean_track_autonomy_pct']:.2f}",
            str(eo["interventions"]),
            f"{eo['lateral_rmse_m']:.3f}",
            f"{eo['max_abs_offset_m']:.3f}",
        ]
    head = ["track", "autonomy %", "interventions", "clean laps", "lateral RMSE m", "max |d| m", "mph"]
    if expert:
        head += ["expert autonomy %", "expert interv.", "expert RMSE m", "expert max |d| m"]
    trajectories = sorted((path.parent / "evaluation").glob("trajectory_track*.png"), key=lambda p: int(p.stem.split("track")[1]))
    val_best = min(res.val_mse) if res.val_mse else float("nan")
    stopped = ", stopped early" if res.stopped_early else ""
    doc = f"""<!doctype html><html><head><meta charset="utf-8"><title>drivelab demo report</title>
<style>body{{font-family:system-ui,sans-serif;max-width:1100px;margin:2em auto;padding:0 1em;color:#222}}
table{{border-collapse:collapse;font-size:14px}}td,th{{border:1px solid #ccc;padding:3px 8px;text-align:right}}
th{{background:#f3f3f3}}img{{max-width:100%}}.grid img{{width:32%;margin:0.3%}}pre{{background:#f6f6f6;padding:8px}}</style></head><body>
<h1>drivelab: a car that learned to drive</h1>
<p>An expert drove {len(cfg.train_tracks)} training tracks ({rec["rows"]} rows recorded from three cameras at 30 fps, steering
noise σ = {cfg.noise_std} so that the recording contains recoveries). PilotNet ({res.model_dir.name}, 252,219 parameters) learned to
steer from the center camera, side cameras and flat-ground viewpoint shifts, and then drove <b>{len(cfg.eval_tracks)} tracks it had
never seen</b> (seeds ≥ 10000) at {cfg.drive_speed_mph} mph.</p>
<h2>Result: autonomy {o["mean_track_autonomy_pct"]:.2f} % (mean over tracks),
{o["interventions"]} interventions in {o["elapsed_s"]:.0f} s</h2>
<p>NVIDIA's metric: an intervention whenever the car is more than 1 m from the lane center, leaves the road or collides; each
costs 6 s; autonomy = (1 − interventions · 6 s / elapsed s) · 100.</p>
<table><tr>{"".join(f"<th>{h}</th>" for h in head)}</tr>{"".join(rows)}<tr>{"".join(f"<td>{c}</td>" for c in foot)}</tr></table>
<h2>An autonomous lap</h2>
<video src="{video}" controls muted loop width="960"></video>
<p>Top: left, center and right cameras (only the center one drives). Bottom: top-down view, track map, the model's steering
(yellow) beside the expert's (blue) for the same state. Track {vres.track}, {vres.elapsed_s:.0f} s of driving, max |d|
{vres.max_abs_offset_m:.2f} m, no safety driver.</p>
<h2>The data</h2><pre>{html.escape(stats.table())}</pre>
{_img(figs[0], "steering histogram")}{_img(figs[1], "steering and speed over time")}
<h3>Sample frames: raw, preprocessed (66×200, shown in RGB), augmented</h3>{_img(figs[2], "sample frames")}
<h2>Training</h2><p>{res.epochs_done} epochs (best {res.best_epoch}, validation MSE {val_best:.5f}{stopped}),
{res.samples_per_s:.0f} samples/s.</p>{_img(res.model_dir / "loss.png", "loss curve")}
<h2>Trajectories on the held-out tracks</h2><p>Path coloured by distance to the lane center; red crosses mark interventions; the
expert's path in green.</p><div class="grid">{"".join(_img(p, p.stem) for p in trajectories)}</div>
{_agv_section(cfg, agv)}
{_rl_section(path, cfg, evals, rl)}
<h2>Run</h2><pre>{html.escape(json.dumps({k: round(v, 1) for k, v in times.items()}))} seconds per stage</pre>
</body></html>"""
    path.write_text(doc, encoding="utf-8")
