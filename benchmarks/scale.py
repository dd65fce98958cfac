"""Scale-out: one evaluation in this process, on a local process pool and on a two-node Ray cluster, side by side.

    python benchmarks/scale.py [--pilot DIR] [--episodes 40] [--seconds 20] [--json out.json]

The same episodes (a cloned PilotNet — ``--pilot``, or a tiny one trained here first — on held-out
tracks 10000+, ``--seconds`` simulated each, no scenery) run three ways in one process, one after
the other: ``--jobs 1`` (in this process), ``--jobs 2`` (two local worker processes) and Ray tasks on
a ``ray.cluster_utils.Cluster`` of two nodes with one CPU each (each node a raylet of its own, as on two
machines, but both on this one). It checks that the three give the same table, prints the
speed-ups (goal: >= 1.7x on two cores), and measures Ray's overhead per episode: what a task costs
beyond the drive (its wall time as the driver sees it, less the drive's time in the worker) on
trivial 0.1 s episodes, and one scenario run's cost for a camera pilot and for the ground-truth
expert; from those it prints the throughput model of docs/scale.md (1,000 tracks x 7 scenarios x
5 pilots on 1-64 nodes).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import time
from pathlib import Path

from drivelab.driving import pilot_spec
from drivelab.driving.backends import InProcess, ProcessPool, RayBackend, run_episodes
from drivelab.driving.episodes import Episode
from drivelab.sim.simulator import SimConfig
from drivelab.sim.world import WorldConfig

NO_SCENERY = SimConfig(world=WorldConfig(scenery=False))
os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")  # the local cluster's nodes on loopback (read when ray is imported)


def tiny_pilot(root: Path) -> Path:
    """A PilotNet trained for one epoch on 6 s of expert driving (as the tests' fixture; ~15 s)."""
    from drivelab.cli import main

    main(["record", str(root / "data"), "--track", "0", "--seconds", "6", "--noise", "0.1", "--cameras", "center", "--no-scenery"])
    main(["train", str(root / "data"), "--out", str(root / "model"), "--epochs", "1", "--workers", "0"])
    return root / "model"


def timed(backend: object, episodes: list[Episode]) -> tuple[float, list]:
    t = time.perf_counter()
    results = run_episodes(episodes, backend, progress=False)  # type: ignore[arg-type]
    return time.perf_counter() - t, results


def on_cluster(episodes: list[Episode], trivial: list[Episode]) -> dict:
    """The episodes on a two-node cluster (one CPU each), and Ray's overhead per task on ``trivial`` ones."""
    import ray
    from ray.cluster_utils import Cluster

    t = time.perf_counter()
    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 1})
    cluster.add_node(num_cpus=1)
    cluster.wait_for_nodes()
    ray.init(address=cluster.address, log_to_driver=False, logging_level="warning")
    startup_s = time.perf_counter() - t
    try:
        run_episodes(trivial[:4], RayBackend(), progress=False)  # workers up and drivelab imported: not the overhead
        wall_s, results = timed(RayBackend(), episodes)
        one = RayBackend()
        costs = []
        for e in trivial:  # one at a time: the round trip of a task, less its drive
            t = time.perf_counter()
            (r,) = run_episodes([e], one, progress=False)
            costs.append(time.perf_counter() - t - r.wall_s)
        nodes = sorted({r.worker.split(":")[0] for r in results})
    finally:
        ray.shutdown()
        cluster.shutdown()
    return {
        "startup_s": startup_s,
        "wall_s": wall_s,
        "results": results,
        "overhead_ms": 1000 * statistics.median(costs),
        "overhead_p90_ms": 1000 * sorted(costs)[int(0.9 * len(costs))],
        "nodes_used": len(nodes),
    }


def scenario_costs(spec_model: object, tracks: range = range(10000, 10002)) -> dict[str, float]:
    """Median wall seconds of one scenario run (every named scenario on ``tracks``, seed 10000) in this process: the
    ground-truth expert (no camera) and a camera pilot (the cloned model: one 320x160 frame a step and its network)."""
    from drivelab.sim.scenario import NAMED_SCENARIOS

    out = {}
    for name, spec in (("expert-avoid", pilot_spec("expert-avoid")), ("camera pilot", spec_model)):
        eps = [Episode(spec, t, sim_config=NO_SCENERY, scenario=n, scenario_seed=10000) for t in tracks for n in NAMED_SCENARIOS]
        out[name] = statistics.median(r.wall_s for r in run_episodes(eps, InProcess(), progress=False))
    return out


def throughput_model(costs: dict[str, float], overhead_s: float, efficiency: float, startup_s: float) -> str:
    """Hours for 1,000 tracks x 7 scenarios x 5 pilots (4 camera pilots and the expert) on 1-64 nodes of 2 and of 16
    cores: the episodes' core-seconds (measured per episode, plus Ray's overhead) over the cores, at the parallel
    efficiency measured on the two-node cluster, plus the cluster's start."""
    episodes = {"camera pilot": 1000 * 7 * 4, "expert-avoid": 1000 * 7 * 1}
    core_s = sum(n * (costs[k] + overhead_s) for k, n in episodes.items())
    lines = ["| nodes | 2 cores each | 16 cores each |", "|---|---|---|"]
    for nodes in (1, 2, 4, 8, 16, 32, 64):
        cells = [f"{(startup_s + core_s / (nodes * cores * efficiency)) / 3600:.2f} h" for cores in (2, 16)]
        lines.append(f"| {nodes} | {cells[0]} | {cells[1]} |")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--pilot", type=Path, default=None, help="a cloned model folder (default: a tiny one trained first)")
    ap.add_argument("--episodes", type=int, default=40)
    ap.add_argument("--seconds", type=float, default=20.0, help="simulated seconds per episode")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()

    with tempfile.TemporaryDirectory() as tmp:
        folder = args.pilot or tiny_pilot(Path(tmp))
        spec = pilot_spec(folder)
        episodes = [Episode(spec, 10000 + k, sim_config=NO_SCENERY, laps=None, max_seconds=args.seconds) for k in range(args.episodes)]
        trivial = [Episode(spec, 10000 + k % 4, sim_config=NO_SCENERY, laps=None, max_seconds=0.1) for k in range(30)]
        costs = scenario_costs(spec)
        one_s, ref = timed(InProcess(), episodes)
        pool_s, pooled = timed(ProcessPool(2), episodes)
        ray = on_cluster(episodes, trivial)
    same = [r.drive.summary() for r in ref] == [r.drive.summary() for r in pooled] == [r.drive.summary() for r in ray["results"]]
    drive_s = [r.wall_s for r in ref]
    out = {
        "episodes": args.episodes,
        "simulated_s_each": args.seconds,
        "jobs1_wall_s": one_s,
        "jobs2_wall_s": pool_s,
        "ray_2nodes_wall_s": ray["wall_s"],
        "jobs2_speedup": one_s / pool_s,
        "ray_2nodes_speedup": one_s / ray["wall_s"],
        "ray_cluster_startup_s": ray["startup_s"],
        "ray_overhead_ms_per_episode": ray["overhead_ms"],
        "ray_overhead_p90_ms": ray["overhead_p90_ms"],
        "ray_nodes_used": ray["nodes_used"],
        "episode_s_median": statistics.median(drive_s),
        "same_table": same,
        "scenario_run_s": costs,
    }
    print(f"{args.episodes} episodes of {args.seconds:.0f} s simulated (a cloned PilotNet, held-out tracks, no scenery)")
    print(f"  --jobs 1 (this process):        {one_s:7.1f} s")
    print(f"  --jobs 2 (local processes):     {pool_s:7.1f} s   {one_s / pool_s:.2f}x")
    print(f"  Ray, 2 nodes x 1 CPU:           {ray['wall_s']:7.1f} s   {one_s / ray['wall_s']:.2f}x   (goal >= 1.7x)")
    print(f"  Ray cluster start: {ray['startup_s']:.1f} s", end="; ")
    print(f"overhead per episode: median {ray['overhead_ms']:.1f} ms, p90 {ray['overhead_p90_ms']:.1f} ms")
    print(f"  one episode drives in {statistics.median(drive_s):.2f} s (median); the same table on all three: {same}")
    efficiency = min(1.0, (one_s / ray["wall_s"]) / 2)
    print(f"  one scenario run: {', '.join(f'{k} {v:.2f} s' for k, v in costs.items())} (median, this process)")
    print(f"\n1,000 tracks x 7 scenarios x 5 pilots (4 camera pilots, expert-avoid), at {efficiency:.0%} parallel efficiency:")
    print(throughput_model(costs, ray["overhead_ms"] / 1000, efficiency, ray["startup_s"]))
    if args.json:
        args.json.write_text(json.dumps(out, indent=2))
    if not same:
        raise SystemExit("the backends gave different tables")


if __name__ == "__main__":
    main()
