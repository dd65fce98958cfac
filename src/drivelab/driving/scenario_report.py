"""The scenario evaluation and its report.

:func:`evaluate_scenarios` drives every pilot over tracks × scenario seeds of
a named scenario; :func:`agv_table` prints the figures beside the usual table;
:func:`write_agv_json` writes them as JSON.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Sequence
from pathlib import Path

from drivelab._io import atomic_write_text
from drivelab.driving.backends import Backend, InProcess, run_episodes
from drivelab.driving.episodes import Episode, EstimatorRecipe
from drivelab.driving.pilots import PilotSpec
from drivelab.driving.results import unique_names
from drivelab.driving.scenario_metrics import ScenarioEvaluation
from drivelab.driving.warning import WarningConfig
from drivelab.sim.scenario import check_scenario_seeds, scenario_info
from drivelab.sim.simulator import SimConfig


def evaluate_scenarios(
    specs: Sequence[PilotSpec],
    tracks: Sequence[int],
    scenarios: Sequence[str],
    seeds: Sequence[int],
    sim_config: SimConfig | None = None,
    estimator: EstimatorRecipe | None = None,
    warning: WarningConfig | None = None,
    progress: bool = True,
    max_seconds: float | None = None,
    backend: Backend | None = None,
) -> list[ScenarioEvaluation]:
    """Every pilot on every track × scenario × seed, on ``backend`` (default: this process, one simulator per track).

    ``estimator``: the recipe of the warning's estimator (built once where the runs drive, reset for each; ground truth
    when None)."""
    for name in scenarios:
        scenario_info(name)  # an unknown name lists the valid ones
    seeds = check_scenario_seeds(seeds)
    names = unique_names(specs)
    backend = backend or InProcess()
    for s in specs:  # a bad folder fails here, before any drive (in this process, the pilot is kept for the drives)
        backend.runner.pilot(s) if isinstance(backend, InProcess) else s.build()
    episodes = [
        Episode(spec, t, n, sim_config, scenario=name, scenario_seed=seed, estimator=estimator, warning=warning, max_seconds=max_seconds)
        for t in tracks
        for name in scenarios
        for seed in seeds
        for spec, n in zip(specs, names, strict=True)
    ]
    done = run_episodes(episodes, backend, progress=progress, desc="scenarios", unit="run")
    out = [ScenarioEvaluation(n, []) for n in names]
    for k, r in enumerate(done):
        ev = out[k % len(specs)]
        assert r.scenario is not None
        ev.runs.append(r.scenario)
        ev.drives.append(r.drive)
    return out


def format_or_dash(x: float | None, spec: str = ".2f") -> str:
    """``x`` formatted, or "-" for a figure that does not exist (None, NaN, inf)."""
    return "-" if x is None or (isinstance(x, float) and (math.isnan(x) or math.isinf(x))) else format(x, spec)


def agv_table(evals: Sequence[ScenarioEvaluation]) -> str:
    """Per pilot and scenario: route completion, driving score, collisions per km by kind, stops, return (and the passes
    back within :data:`~drivelab.driving.scenario_metrics.RETURN_TARGET_S`), the safety driver's interventions
    (``interv.``: the car strayed more than 4 m from its lane's center or left the road; a pass it ended is not back),
    warnings."""
    width = max([14] + [len(e.pilot) for e in evals])
    head = (
        f"{'scenario':>13s} {'pilot':>{width}s} {'runs':>4s} {'RC %':>6s} {'DS':>6s} {'coll.':>5s} {'coll/km by kind':>22s} "
        f"{'stops ok/unn.':>13s} {'clear m':>7s} {'back s med/max':>14s} {'back m med/max':>14s} {'back<=5s':>8s} "
        f"{'interv.':>8s} {'lead s med/min':>14s} {'missed':>6s} {'FW/km':>5s}"
    )
    lines = [head, "-" * len(head)]
    scen = sorted({r.scenario for e in evals for r in e.runs}) + ["all"]
    for name in scen:
        for e in evals:
            runs = [r for r in e.runs if name in ("all", r.scenario)]
            if not runs:
                continue
            o = ScenarioEvaluation(e.pilot, runs).overall()
            per_km = ", ".join(f"{k} {x:.2f}" for k, x in o["collisions_per_km"].items()) or "0"  # type: ignore[union-attr]
            f = format_or_dash
            lines.append(
                f"{name:>13s} {e.pilot:>{width}s} {o['runs']:4d} {o['route_completion_pct']:6.1f} {o['driving_score']:6.1f} "
                f"{o['collisions']:5d} {per_km:>22s} {o['correct_stops']:6d}/{o['unnecessary_stops']:<6d} {f(o['min_clearance_m']):>7s} "
                f"{f(o['return_time_median_s'], '.1f') + '/' + f(o['return_time_max_s'], '.1f'):>14s} "
                f"{f(o['return_distance_median_m'], '.1f') + '/' + f(o['return_distance_max_m'], '.1f'):>14s} "
                f"{str(o['passes_back_within_5s']) + '/' + str(o['passes']):>8s} {o['interventions']:8d} "
                f"{f(o['lead_time_median_s']) + '/' + f(o['lead_time_min_s']):>14s} {o['missed']:6d} {o['false_warnings_per_km']:5.2f}"
            )
        if name != scen[-1]:
            lines.append("")
    return "\n".join(lines)


def json_clean(x: object) -> object:
    """Figures as strict JSON: a missing figure (NaN, inf) becomes null, in dicts and lists too."""
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {k: json_clean(y) for k, y in x.items()}
    if isinstance(x, list):
        return [json_clean(y) for y in x]
    return x


def write_agv_json(evals: Sequence[ScenarioEvaluation], path: str | os.PathLike[str]) -> None:
    doc = {
        "pilots": [{"pilot": e.pilot, "overall": json_clean(e.overall()), "runs": [json_clean(r.summary()) for r in e.runs]} for e in evals]
    }
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, json.dumps(doc, indent=2))
