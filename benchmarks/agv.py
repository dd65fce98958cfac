"""AGV behaviour on obstacles: pilots over held-out tracks × the named scenarios, with the warning's figures.

    python benchmarks/agv.py [--tracks 10020-10039] [--seeds 20000] [--scenarios all] [--pilots expert-avoid expert]
                             [--warning-model DIR] [--jobs 2] [--json out.json]
    python benchmarks/agv.py --merge a.json b.json       # one table from shards run side by side (e.g. by tracks)

Scenario seeds 20000+ are held out and named by no test. Prints the usual table and the AGV
table (route completion, driving score, collisions per km by kind, stops, return to the lane,
warning lead time and missed hazards — an obstacle, or a group of cones — false warnings per km) and the wall time.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from drivelab.cli.common import seed_range, track_range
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


def _shard(
    pilots: list[str], tracks: list[int], names: list[str], seeds: list[int], scenery: bool, model: str | None, progress: bool = False
) -> list[ScenarioEvaluation]:
    """Some tracks in this process (pilots are built where they drive: a model does not cross processes)."""
    estimator = None
    if model is not None:
        from drivelab.agv.perception import PerceptionEstimator

        estimator = lambda: PerceptionEstimator(model)  # noqa: E731
    cfg = SimConfig(world=WorldConfig(scenery=scenery))
    return evaluate_scenarios([pilot_spec(p) for p in pilots], tracks, names, seeds, cfg, estimator=estimator, progress=progress)


def _one_thread() -> None:
    """A worker beside others: one torch thread each, not one per core each."""
    import torch

    torch.set_num_threads(1)


def run_sharded(args: argparse.Namespace, names: list[str], model: str | None) -> list[ScenarioEvaluation]:
    """The tracks split over ``--jobs`` processes, the runs put back in track order per pilot."""
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    from tqdm import tqdm

    jobs = min(args.jobs, len(args.tracks))
    ctx = mp.get_context("forkserver" if "forkserver" in mp.get_all_start_methods() else "spawn")
    out: dict[str, ScenarioEvaluation] = {}
    with ProcessPoolExecutor(jobs, mp_context=ctx, initializer=_one_thread) as pool:
        futures = [pool.submit(_shard, args.pilots, [t], names, args.seeds, not args.no_scenery, model) for t in args.tracks]
        try:
            results = [f.result() for f in tqdm(futures, unit="track", desc=f"scenarios ({jobs} processes)")]
        except BaseException:
            pool.shutdown(cancel_futures=True)
            raise
        for evals in results:
            for e in evals:
                ev = out.setdefault(e.pilot, ScenarioEvaluation(e.pilot, []))
                ev.runs.extend(e.runs)
                ev.drives.extend(e.drives)
    return list(out.values())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tracks", type=track_range, default=track_range("10020-10039"))
    ap.add_argument("--seeds", type=seed_range, default=seed_range("20000"))
    ap.add_argument("--scenarios", default="all", help="comma-separated names or 'all'")
    ap.add_argument("--pilots", nargs="+", default=["expert-avoid", "expert"])
    ap.add_argument("--warning-model", type=Path, default=None, help="an obstacle perception model: the warning runs on the camera")
    ap.add_argument("--no-scenery", action="store_true")
    ap.add_argument("--jobs", type=int, default=1, help="processes, one track at a time each (default 1)")
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--merge", type=Path, nargs="+", default=None, help="print one AGV table from these --json files and exit")
    args = ap.parse_args()
    if args.merge:
        evals = merged(args.merge)
        print(agv_table(evals))
        print(f"\n{sum(len(e.runs) for e in evals)} scenario runs from {len(args.merge)} files")
        return
    names = list(NAMED_SCENARIOS) if args.scenarios == "all" else args.scenarios.split(",")
    if args.jobs < 1:
        ap.error(f"--jobs must be >= 1, got {args.jobs}")
    if not args.tracks:
        ap.error("--tracks names no track")
    t0 = time.monotonic()
    model = None if args.warning_model is None else str(args.warning_model)
    if args.jobs > 1:
        evals = run_sharded(args, names, model)
    else:
        evals = _shard(args.pilots, args.tracks, names, args.seeds, not args.no_scenery, model, progress=True)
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
