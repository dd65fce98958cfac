"""Towns: how long one takes to build, and a camera's speed in a town beside its speed on a loop.

Builds the towns of a few seeds (the road graph, lanes and connectors; the world: scenery and drivable mask; the ground
texture and sky, painted when a camera first needs them), timing each part; then renders the center camera (320x160,
scenery on) along a route of a town and
along a loop, in interleaved rounds (town, loop, town, loop ...) in this one process with OpenCV single-threaded, and
gives the medians and their ratio. Targets (issue 33): a town with >= 3 km of road builds in <= 5 s; a camera in a
town renders at >= 80 % of its speed on a loop.

    python benchmarks/town_speed.py [--towns 0,1,2] [--frames 300] [--rounds 5] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time

import cv2
import numpy as np


def build_times(seed: int) -> dict[str, float]:
    from drivelab.sim.town import Town
    from drivelab.sim.world import WorldConfig, build_town_world

    t0 = time.perf_counter()
    town = Town.generate(seed)
    t1 = time.perf_counter()
    world = build_town_world(town, WorldConfig())
    t2 = time.perf_counter()
    world.textures  # noqa: B018 - the ground and sky are painted when a camera first needs them
    t3 = time.perf_counter()
    return {
        "town": seed,
        "road_km": town.road_length_m / 1000,
        "junctions": len(town.junctions),
        "geometry_s": t1 - t0,
        "world_s": t2 - t1,
        "paint_s": t3 - t2,
        "total_s": t3 - t0,
        "objects": len(world.objects),
    }


def camera_runner(sim, track, start_s: float, length_m: float):  # noqa: ANN001, ANN201
    """Renders the center camera at poses spaced along the lane (the same poses every round)."""

    def run(frames: int) -> float:
        s = start_s + np.linspace(0.0, length_m, frames)
        t = time.perf_counter()
        for si in s:
            x, y, yaw = track.lane_pose(float(si))
            sim.render_pose("center", x, y, yaw)
        return frames / (time.perf_counter() - t)

    run(10)
    return run


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--towns", default="0,1,2,10000")
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    cv2.setNumThreads(1)
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})

    from drivelab.sim.route import sample_route
    from drivelab.sim.simulator import SimConfig, Simulator, load_world

    builds = [build_times(int(s)) for s in args.towns.split(",")]
    head = ("town", 6), ("road km", 7), ("junctions", 9), ("geometry s", 10), ("world s", 7), ("paint s", 7), ("total s", 7), ("objects", 7)
    print(" ".join(f"{name:>{width}s}" for name, width in head))
    for b in builds:
        print(
            f"{b['town']:6d} {b['road_km']:7.2f} {b['junctions']:9d} {b['geometry_s']:10.2f} {b['world_s']:7.2f} {b['paint_s']:7.2f} "
            f"{b['total_s']:7.2f} {b['objects']:7d}"
        )

    cfg = SimConfig()
    town_seed = int(args.towns.split(",")[0])
    route = sample_route(load_world(town_seed, cfg.town, cfg.world).town, 0, "navigation")
    town_sim = Simulator(town_seed, cfg, route=route)
    loop_sim = Simulator(3, cfg)
    length = min(route.goal_s_m, loop_sim.track.length_m) - 1.0
    runs = {"town": camera_runner(town_sim, route.track, 0.0, length), "loop": camera_runner(loop_sim, loop_sim.track, 0.0, length)}
    fps: dict[str, list[float]] = {k: [] for k in runs}
    for _ in range(args.rounds):
        for k, run in runs.items():
            fps[k].append(run(args.frames))
    med = {k: statistics.median(v) for k, v in fps.items()}
    print(f"\ncenter camera 320x160 with scenery, {args.frames} frames x {args.rounds} interleaved rounds, one core:")
    for k, v in fps.items():
        print(f"  {k:5s} median {med[k]:7.1f} frames/s (best {max(v):7.1f})")
    print(f"  town / loop: {med['town'] / med['loop']:.2f}  (target >= 0.80)")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(
                {
                    "builds": builds,
                    "camera_fps": fps,
                    "ratio": med["town"] / med["loop"],
                    "machine": platform.node(),
                    "load": os.getloadavg(),
                },
                f,
                indent=2,
            )


if __name__ == "__main__":
    main()
