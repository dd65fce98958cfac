"""The demo's report: ``report.html`` from what :func:`drivelab.demo.run_demo` measured, and the plots it shows.

The held-out tracks are shown by what tells pilots apart: one summary plot of every pilot on every track
(``evaluation/summary.png``) and each pilot's worst track (``evaluation/worst_track_STEM.png``), not a
trajectory per track. The drives are the evaluation's own: nothing here drives again.
"""

from __future__ import annotations

import base64
import html
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from drivelab.driving import DriveResult, Evaluation


SUMMARY_PLOT = "evaluation/summary.png"  #: relative to OUT


@dataclass
class DemoPilot:
    """A pilot of the held-out tracks as the report and ``demo.json`` name it."""

    name: str
    folder: str | None  #: its folder relative to OUT (``pilots/NAME``); None for the built-in expert
    evaluation: Evaluation

    @property
    def file_stem(self) -> str:
        return Path(self.folder).name if self.folder else self.name


def worst_track(evaluation: Evaluation) -> DriveResult:
    """The lowest autonomy; of equal autonomy, the largest |d| (the nearest call to the 1 m intervention rule)."""
    return min(evaluation.results, key=lambda r: (r.autonomy_pct, -r.max_abs_offset_m))


def plot_pilots(out: Path, pilots: list[DemoPilot]) -> dict[str, dict]:
    """:data:`SUMMARY_PLOT` and each pilot's worst track (the others' paths on it as thin lines) -> per pilot name,
    its worst track's figures and plot (relative to ``out``)."""
    from drivelab.driving import plot_summary, plot_trajectory

    folder = out / "evaluation"
    folder.mkdir(parents=True, exist_ok=True)
    plot_summary([p.evaluation for p in pilots], out / SUMMARY_PLOT)
    worst = {}
    for p in pilots:
        run = worst_track(p.evaluation)
        # the expert (last) first, so its path is drawn in the same colour on every plot
        others = [r for q in reversed(pilots) if q is not p for r in q.evaluation.results if r.track == run.track]
        plot = folder / f"worst_track_{p.file_stem}.png"
        plot_trajectory([run, *others], plot)
        worst[p.name] = {
            "track": run.track,
            "autonomy_pct": run.autonomy_pct,
            "interventions": run.interventions,
            "lateral_rmse_m": run.rmse_offset_m,
            "max_abs_offset_m": run.max_abs_offset_m,
            "plot": plot.relative_to(out).as_posix(),
        }
    return worst


def _img(path: Path, alt: str) -> str:
    data = base64.b64encode(path.read_bytes()).decode()
    return f'<img alt="{html.escape(alt)}" src="data:image/png;base64,{data}">'


def _row(cells: list[str]) -> str:
    return "<tr>" + "".join(f"<td>{c}</td>" for c in cells) + "</tr>"


def _head(cells: list[str]) -> str:
    return "<tr>" + "".join(f"<th>{c}</th>" for c in cells) + "</tr>"


def _pilots_section(out: Path, pilots: list[DemoPilot], worst: dict[str, dict]) -> str:
    """The summary plot across pilots and tracks, and each pilot's worst track."""
    cards = []
    for p in pilots:
        w = worst[p.name]
        cards.append(
            f"<figure>{_img(out / w['plot'], f'worst track of {p.name}')}<figcaption><b>{html.escape(p.name)}</b>: track "
            f"{w['track']}, autonomy {w['autonomy_pct']:.2f} %, max |d| {w['max_abs_offset_m']:.3f} m</figcaption></figure>"
        )
    return f"""<h2>The pilots on the held-out tracks</h2>
<p>Autonomy and lateral RMSE of every pilot on every track (the legend: over all tracks).</p>
{_img(out / SUMMARY_PLOT, "autonomy and lateral RMSE per track and pilot")}
<h3>Each pilot's worst track</h3><p>The track of its lowest autonomy (of equal autonomy, its largest |d|): its path coloured
by distance to the lane center, red crosses at interventions, the other pilots' paths on that track as thin lines.</p>
<div class="grid">{"".join(cards)}</div>"""


def _rl_section(out: Path, cfg, pilots: list[DemoPilot], rl: dict | None) -> str:  # noqa: ANN001
    """Cloning, RL and the expert on the same held-out tracks, and the RL learning curve."""
    if rl is None:
        return ""
    head = ["pilot", "autonomy % (mean of tracks)", "interventions", "clean laps", "lateral RMSE m", "max |d| m", "mph"]
    body = []
    for p in pilots:
        o = p.evaluation.overall()
        cells = [
            html.escape(p.name),
            f"{o['mean_track_autonomy_pct']:.2f}",
            str(o["interventions"]),
            f"{o['clean_laps']}/{o['tracks'] * cfg.eval_laps}",
            f"{o['lateral_rmse_m']:.3f}",
            f"{o['max_abs_offset_m']:.3f}",
            f"{o['mean_speed_mph']:.1f}",
        ]
        body.append(_row(cells))
    best = rl["best"]
    chosen = (
        f"The best validation ({best['clean_laps']}/{best['tracks']} clean laps, autonomy {best['autonomy_pct']:.1f} %, "
        f"RMSE {best['lateral_rmse_m']:.3f} m on reserved tracks {', '.join(map(str, cfg.rl_val_tracks))}, "
        f"{cfg.rl_val_seconds:g} s each) came at {best['env_steps']:,} env steps; that checkpoint drives here."
        if best
        else "No validation ran; the last checkpoint drives here."
    )
    curve = out / rl["folder"] / "learning_curve.png"
    return f"""<h2>Reinforcement learning: DQN on the cloned network's features</h2>
<p><b>{html.escape(rl["agent"])}</b>: {html.escape(rl["description"])}. It learned from reward alone (LaneFollow-v0:
progress along the lane, minus distance from the center, heading error and speed above 10 mph; −20 for leaving the lane) on
random training tracks, starting from the convolutional trunk of the network cloned above: <b>{rl["env_steps"]:,} env steps</b>
({rl["episodes"]} episodes, {rl["train_wall_s"]:.0f} s of training, {rl["validation_s"]:.0f} s of validation, one env,
seed {cfg.seed}). It was validated every {cfg.rl_eval_every:,} steps (and at the end) on tracks never trained on and kept its
best policy. {chosen}</p>
<table>{_head(head)}{"".join(body)}</table>
<p>Held-out tracks {cfg.eval_tracks[0]}–{cfg.eval_tracks[-1]}, the same rule for every pilot (the cloned model and the expert
drive at {cfg.drive_speed_mph} mph; the RL agent picks 5 or 10 mph itself).</p>
{_img(curve, "RL learning curve") if curve.exists() else ""}"""


def _agv_section(cfg, agv: dict | None) -> str:  # noqa: ANN001
    """The obstacle scenarios: one row per scenario and pilot, and the filmed pass."""
    if agv is None:
        return ""
    from drivelab.driving.scenario_metrics import ScenarioEvaluation
    from drivelab.driving.scenario_report import format_or_dash as num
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
            body.append(_row(cells))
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
<table>{_head(head)}{"".join(body)}</table>
<h3>A warned and avoided obstacle</h3>
<video src="{agv["video"]}" controls muted loop width="960"></video>
<p><b>expert-avoid</b> in <code>{html.escape(cfg.agv_video_scenario)}</code> (filmed from {agv["video_from_s"]:.0f} s of the route):
the top-down view shows the warning field (amber) and the protective field (red), filled while active, and the warning state.
It {", ".join(facts[:-1])} and {facts[-1]}.</p>"""


def _budgets_section(cfg, full, cloned_folder: str, rl: dict | None) -> str:  # noqa: ANN001
    """This run's budgets beside the full commands' (``full``: the default DemoConfig) and what those reached: measured
    figures, dated, from docs/ (the demo does not measure them)."""
    per_drive = "a whole lap" if cfg.eval_max_seconds is None else f"{cfg.eval_max_seconds:g} s"
    rows = [
        [
            "cloning",
            f"{len(cfg.train_tracks)} training tracks × {cfg.seconds_per_track:g} s, up to {cfg.epochs} epochs; "
            f"{len(cfg.eval_tracks)} held-out tracks, {per_drive} each",
            f"<code>make demo</code>: {len(full.train_tracks)} training tracks × {full.seconds_per_track:g} s, up to "
            f"{full.epochs} epochs; {len(full.eval_tracks)} held-out tracks, a whole lap each",
            "100 % autonomy, 20/20 clean laps, 0 interventions in 4,854 s, lateral RMSE 0.106 m (2026-12-14; "
            "the same to the last digit since)",
        ],
        [
            "RL (dqn-pre-cnn)",
            f"{rl['env_steps']:,} env steps" if rl else "not run (<code>--rl-steps N</code> adds it)",
            "<code>python benchmarks/rl_learning.py --agents dqn-pre-cnn --steps 20000 --eval-every 5000 --envs 1 "
            f"--seed S --pretrained OUT/{cloned_folder}</code> (OUT: the default demo's)",
            "20/20 clean laps on the 20 held-out tracks after 20k env steps on seeds 0, 1 and 2, lateral RMSE "
            "0.069–0.130 m; at 10k steps (seed 0): 20/20, 0.20 m (2026-12-15)",
        ],
        [
            "obstacles",
            f"{len(cfg.agv_scenarios)} scenario(s) on held-out track {cfg.eval_tracks[0]}, scenario seed {cfg.agv_seed}, "
            "the ground-truth warning"
            if cfg.agv_scenarios
            else "not run",
            "<code>python benchmarks/agv.py --no-scenery --tracks 10020-10039 --seeds 20000 --pilots PILOT --jobs 2</code>: "
            "20 held-out tracks × 7 scenarios; the camera-only pilot from <code>drivelab agv build-pilot</code> (84 min of steps)",
            "expert-avoid: 0 collisions, driving score 100 in 140 runs (2026-12-22); the camera-only pilot: 0 collisions "
            "in 280 runs (seeds 20000 and 20001), driving score 100.0 and 99.7 (2026-12-23)",
        ],
    ]
    head = ["stage", "this run", "the full command", "what it reached"]
    return f"""<h2>What the full commands reach</h2>
<p>Where this run's budgets are smaller, the full commands' figures as measured (docs/results.md, docs/rl.md, docs/agv.md).</p>
<table class="text">{_head(head)}{"".join(_row(r) for r in rows)}</table>"""


def write_report(  # noqa: ANN001
    path: Path,
    cfg,
    full_cfg,
    rec: dict,
    stats,
    figs: list[Path],
    res,
    pilots: list[DemoPilot],
    worst: dict[str, dict],
    vres,
    video: str,
    times: dict,
    rl: dict | None = None,
    agv: dict | None = None,
) -> None:
    """``cfg``: this run's DemoConfig, ``full_cfg`` the default one; ``pilots``: the cloned model first, the expert last (the
    RL pilot between them when it ran)."""
    out = path.parent
    cloned = pilots[0].folder
    model, expert = pilots[0].evaluation, pilots[-1].evaluation
    o = model.overall()
    rows = []
    for r, e in zip(model.results, expert.results, strict=True):
        cells = [
            str(r.track),
            f"{r.autonomy_pct:.2f}",
            str(r.interventions),
            str(r.clean_laps),
            f"{r.rmse_offset_m:.3f}",
            f"{r.max_abs_offset_m:.3f}",
            f"{r.mean_speed_mph:.1f}",
            f"{e.autonomy_pct:.2f}",
            str(e.interventions),
            f"{e.rmse_offset_m:.3f}",
            f"{e.max_abs_offset_m:.3f}",
        ]
        rows.append(_row(cells))
    eo = expert.overall()
    foot = [
        f"<b>all {o['tracks']}</b>",
        f"<b>{o['mean_track_autonomy_pct']:.2f}</b>",
        str(o["interventions"]),
        str(o["clean_laps"]),
        f"{o['lateral_rmse_m']:.3f}",
        f"{o['max_abs_offset_m']:.3f}",
        f"{o['mean_speed_mph']:.1f}",
        f"{eo['mean_track_autonomy_pct']:.2f}",
        str(eo["interventions"]),
        f"{eo['lateral_rmse_m']:.3f}",
        f"{eo['max_abs_offset_m']:.3f}",
    ]
    head = ["track", "autonomy %", "interventions", "clean laps", "lateral RMSE m", "max |d| m", "mph"]
    head += ["expert autonomy %", "expert interv.", "expert RMSE m", "expert max |d| m"]
    val_best = min(res.val_mse) if res.val_mse else float("nan")
    stopped = ", stopped early" if res.stopped_early else ""
    doc = f"""<!doctype html><html><head><meta charset="utf-8"><title>drivelab demo report</title>
<style>body{{font-family:system-ui,sans-serif;max-width:1100px;margin:2em auto;padding:0 1em;color:#222}}
table{{border-collapse:collapse;font-size:14px}}td,th{{border:1px solid #ccc;padding:3px 8px;text-align:right}}
table.text td,table.text th{{text-align:left;vertical-align:top}}th{{background:#f3f3f3}}img{{max-width:100%}}
.grid{{display:flex;flex-wrap:wrap;gap:1em 2%}}.grid figure{{width:49%;margin:0}}.grid img{{width:100%}}
figcaption{{font-size:13px}}pre{{background:#f6f6f6;padding:8px;white-space:pre-wrap}}</style></head><body>
<h1>drivelab: a car that learned to drive</h1>
<p>An expert drove {len(cfg.train_tracks)} training tracks ({rec["rows"]} rows recorded from three cameras at 30 fps, steering
noise σ = {cfg.noise_std} so that the recording contains recoveries). PilotNet (<code>{cloned}</code>, 252,219
parameters) learned to steer from the center camera, side cameras and flat-ground viewpoint shifts, and then drove
<b>{len(cfg.eval_tracks)} tracks it had never seen</b> (seeds ≥ 10000) at {cfg.drive_speed_mph} mph. Every pilot the demo
trains is a folder under <code>{Path(cloned).parent}/</code>: <code>drivelab evaluate {Path(cloned).parent}/NAME</code> grades it again.</p>
<h2>Result: autonomy {o["mean_track_autonomy_pct"]:.2f} % (mean over tracks),
{o["interventions"]} interventions in {o["elapsed_s"]:.0f} s</h2>
<p>NVIDIA's metric: an intervention whenever the car is more than 1 m from the lane center, leaves the road or collides; each
costs 6 s; autonomy = (1 − interventions · 6 s / elapsed s) · 100.</p>
<table>{_head(head)}{"".join(rows)}{_row(foot)}</table>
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
{_pilots_section(out, pilots, worst)}
{_agv_section(cfg, agv)}
{_rl_section(out, cfg, pilots, rl)}
{_budgets_section(cfg, full_cfg, pilots[0].folder, rl)}
<h2>Run</h2><pre>{html.escape(json.dumps({k: round(v, 1) for k, v in times.items()}))} seconds per stage</pre>
</body></html>"""
    path.write_text(doc, encoding="utf-8")
