"""Environment steps per second: drivelab's RL setting, its three-camera setting, and CarRacing-v3.

All settings run in this one process, pinned to one CPU core with OpenCV single-threaded, in
interleaved rounds (A B C D A B C D ...), so that a noisy machine slows them alike; the table
gives the median and the best round of each, and ratios of medians side by side.

    python benchmarks/sim_speed.py [--steps 3000] [--rounds 5] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time
from collections.abc import Callable

import cv2
import numpy as np


def drivelab_stepper(**env_kwargs: object) -> Callable[[int], float]:
    import drivelab
    from drivelab.sim.expert import ExpertDriver

    env = drivelab.make(track=3, **env_kwargs)
    env.reset(seed=0)
    sim = env.unwrapped.sim
    expert = ExpertDriver(sim.track, dt_s=sim.config.dt_s)

    def run(steps: int) -> float:
        t = time.perf_counter()
        for _ in range(steps):
            e, _ = expert.act(sim.ground_truth)  # the expert keeps the car on the road, so the frames show the track
            _, _, term, trunc, _ = env.step(np.array([e.throttle, e.steering, e.brake], np.float32))
            if term or trunc:
                env.reset()
                expert.reset()
        return steps / (time.perf_counter() - t)

    run(30)  # warm-up
    return run


def car_racing_stepper() -> Callable[[int], float]:
    import gymnasium as gym

    env = gym.make("CarRacing-v3")
    env.reset(seed=0)
    env.action_space.seed(0)

    def run(steps: int) -> float:
        t = time.perf_counter()
        for _ in range(steps):
            _, _, term, trunc, _ = env.step(env.action_space.sample())
            if term or trunc:
                env.reset()
        return steps / (time.perf_counter() - t)

    run(10)
    return run


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=3000, help="steps per setting, over all rounds (RL setting)")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--json", default=None, help="write the figures to this file")
    args = ap.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    cv2.setNumThreads(1)
    from drivelab.sim.world import WorldConfig

    rl, three, car = "drivelab RL: 1 camera 84x84", "drivelab: 3 cameras 320x160", "gymnasium CarRacing-v3 (random)"
    settings: dict[str, tuple[Callable[[int], float], int]] = {
        rl: (drivelab_stepper(camera_size=(84, 84)), args.steps),
        three: (drivelab_stepper(cameras=("center", "left", "right")), args.steps // 4),
        "drivelab RL, no scenery": (drivelab_stepper(camera_size=(84, 84), world=WorldConfig(scenery=False)), args.steps),
    }
    try:
        settings[car] = (car_racing_stepper(), max(args.steps // 10, 100))
    except Exception as e:  # box2d missing: still report drivelab's figures
        print(f"CarRacing-v3 not measured: {e}")
    rates: dict[str, list[float]] = {k: [] for k in settings}
    for _ in range(args.rounds):
        for name, (run, steps) in settings.items():
            rates[name].append(run(max(steps // args.rounds, 10)))
    med = {k: statistics.median(v) for k, v in rates.items()}
    best = {k: max(v) for k, v in rates.items()}
    cr = med.get(car)
    print(f"\n{'setting (1 core)':40s} {'median/s':>10s} {'best/s':>9s} {'vs CarRacing':>13s}")
    for name in settings:
        ratio = f"{med[name] / cr:12.1f}x" if cr else ""
        print(f"{name:40s} {med[name]:10.0f} {best[name]:9.0f} {ratio:>13s}")
    targets = {"RL >= 1500 steps/s": med[rl] >= 1500, "3 cameras >= 400 steps/s": med[three] >= 400}
    if cr:
        targets["RL >= 10x CarRacing-v3"] = med[rl] >= 10 * cr
    for k, ok in targets.items():
        print(f"target {k} (median): {'met' if ok else 'NOT met'}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(
                {
                    "median_steps_per_s": med,
                    "best_steps_per_s": best,
                    "rounds": rates,
                    "targets": targets,
                    "cpu": platform.processor() or platform.machine(),
                    "cores_used": 1,
                },
                f,
                indent=2,
            )


if __name__ == "__main__":
    main()
