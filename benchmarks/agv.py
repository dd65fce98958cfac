"""AGV behaviour on obstacles: pilots over held-out tracks × the named scenarios, with the warning's figures.

    python benchmarks/agv.py [--tracks 10020-10039] [--seeds 20000] [--scenarios all] [--pilots expert-avoid expert]
                             [--warning-model DIR] [--jobs 2 | --ray [ADDRESS]] [--json out.json]
    python benchmarks/agv.py --merge a.json b.json       # one table from shards run side by side (e.g. by tracks)

Scenario seeds 20000+ are held out and named by no test. Prints the usual table and the AGV
table (route completion, driving score, collisions per km by kind, stops, return to the lane,
warning lead time and missed hazards — an obstacle, or a group of cones — false warnings per km) and the wall time.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from drivelab.cli.common import add_backend_args, backend_from_args, seed_range, track_range
from drivelab.driving.evaluate import table
from drivelab.driving.pilots import pilot_spec
from drivelab.driving.scenario_metrics import SCENARIO_RULE, ReturnToLane, ScenarioEvaluation, ScenarioRun
from drivelab.driving.scenario_report import agv_table, evaluate_scenarios, write_agv_json
from drivelab.sim.scenario import NAMED_SCENARIOS
from drivelab.sim.simulator import SimConfig
from drivelab.sim.world import WorldConfig


def _num(x: float | None) -> float:
    """JSON null (how --json writes inf) back to inf."""
    return float("inf") if x is None else float(x)


def merged(paths: list[Path]) -> list[ScenarioEvaluation]:
    """The runs of several ``--json`` files, per pilot (in order of first appearance)."""
    import json
    from dataclasses import fields

    names = {f.name for f in fields(ScenarioRun)}
    out: dict[str, ScenarioEvaluation] = {}
    for path in paths:
        for p in json.loads(path.read_text())["pilots"]:
            ev = out.setdefault(p["pilot"], ScenarioEvaluation(p["pilot"], []))
            for r in p["runs"]:
                kw = {k: v for k, v in r.items() if k in names}
                kw["returns"] = [
                    ReturnToLane(tuple(x["obstacles"]), _num(x["time_s"]), _num(x["distance_m"]), bool(x.get("intervened", False)))
                    for x in r["returns"]
                ]
                kw["min_clearance_m"] = _num(kw["min_clearance_m"])
                ev.runs.append(ScenarioRun(**kw))
    return list(out.values())


def run(args: argparse.Namespace, names: list[str], model: str | None) -> list[ScenarioEvaluation]:
    """Every pilot on tracks x scenarios x seeds, on ``--jobs`` local processes or ``--ray``."""
    estimator = None
    if model is not None:
        from drivelab.agv.perception import PerceptionSpec

        estimator = PerceptionSpec(str(model))
    cfg = SimConfig(world=WorldConfig(scenery=not args.no_scenery))
    specs = [pilot_spec(p) for p in args.pilots]
    backend = backend_from_args(args)
    return evaluate_scenarios(specs, args.tracks, names, args.seeds, cfg, estimator=estimator, backend=backend)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tracks", type=track_range, default=track_range("10020-10039"))
    ap.add_argument("--seeds", type=seed_range, default=seed_range("20000"))
    ap.add_argument("--scenarios", default="all", help="comma-separated names or 'all'")
    ap.add_argument("--pilots", nargs="+", default=["expert-avoid", "expert"])
    ap.add_argument("--warning-model", type=Path, default=None, help="an obstacle perception model: the warning runs on the camera")
    ap.add_argument("--no-scenery", action="store_true")
    add_backend_args(ap)
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--merge", type=Path, nargs="+", default=None, help="print one AGV table from these --json files and exit")
    args = ap.parse_args()
    if args.merge:
        evals = merged(args.merge)
        print(agv_table(evals))
        print(f"\n{sum(len(e.runs) for e in evals)} scenario runs from {len(args.merge)} files")
        return
    names = list(NAMED_SCENARIOS) if args.scenarios == "all" else args.scenarios.split(",")
    if not args.tracks:
        ap.error("--tracks names no track")
    t0 = time.monotonic()
    model = None if args.warning_model is None else str(args.warning_model)
    evals = run(args, names, model)
    wall = time.monotonic() - t0
    print(table([e.evaluation(SCENARIO_RULE) for e in evals]))
    print()
    print(agv_table(evals))
    runs = len(args.tracks) * len(names) * len(args.seeds)
    warn = "camera model " + str(args.warning_model) if args.warning_model else "ground truth"
    print(f"\n{runs} scenario runs per pilot, warning from {warn}; wall time {wall:.0f} s")
    if args.json:
        write_agv_json(evals, args.json)


if __name__ == "__main__":
    main()
