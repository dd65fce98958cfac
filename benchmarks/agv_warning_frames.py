"""Center frames of the plain expert's approach to an obstacle, each with perceptions' in-path probability and distance.

    python benchmarks/agv_warning_frames.py build/perc build/perc_bend2 --labels perc bends \
        --track 10034 --scenario lane_cones --seed 20000 --times 29.3 30.4 30.8 31.2 --out docs/images/agv_bend_taper.png

Draws docs/images/agv_bend_taper.png: the ground-truth distance of the nearest obstacle in the path (and its TTC at the
driving speed) over each frame, a perception's figures in green where it sees the obstacle (at or over its threshold),
in red where it does not.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np

from drivelab.agv.perception import PerceptionEstimator
from drivelab.driving.pilots import pilot_spec
from drivelab.driving.scenario_metrics import run_scenario
from drivelab.driving.warning import ObstacleEstimate
from drivelab.sim.avoidance import nearest_in_path
from drivelab.sim.simulator import SimConfig, Simulator
from drivelab.sim.world import WorldConfig
from drivelab.types import MPH_TO_MPS, Observation


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("models", nargs="+", type=Path, help="perception model folders")
    ap.add_argument("--labels", nargs="+", default=None, help="a name per model (default: the folders' names)")
    ap.add_argument("--track", type=int, default=10034)
    ap.add_argument("--scenario", default="lane_cones")
    ap.add_argument("--seed", type=int, default=20000)
    ap.add_argument("--times", nargs="+", type=float, default=[29.3, 30.4, 30.8, 31.2], help="simulated s of the frames")
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()
    labels = args.labels or [m.name for m in args.models]
    if len(labels) != len(args.models):
        ap.error(f"--labels names {len(labels)} models, {len(args.models)} given")
    sim = Simulator(args.track, SimConfig(world=WorldConfig(scenery=False)))
    estimators = [PerceptionEstimator(m) for m in args.models]
    spec = pilot_spec("expert")
    speed_mps = spec.options.speed_mph * MPH_TO_MPS
    dt = sim.config.dt_s
    shots: list[tuple[np.ndarray, float | None, list[tuple[float, float, float]]]] = []

    class Traced:
        """The first model warns (the drive needs one); every model reads each frame the warning is given."""

        cameras = ("center",)

        def reset(self) -> None:
            for e in estimators:
                e.reset()

        def estimate(self, observation: Observation) -> ObstacleEstimate:
            gt = sim.ground_truth
            if any(abs(gt.time_s - t) < dt / 2 for t in args.times):
                near = nearest_in_path(sim.track, sim.scenario, gt, sim.config.vehicle, max_distance_m=60.0)
                seen = [(*e.raw(observation), e.threshold) for e in estimators]
                shots.append((observation.frame("center").copy(), None if near is None else near.distance_m, seen))
            return estimators[0].estimate(observation)

    pilot = spec.build()
    run_scenario(sim, pilot, args.scenario, args.seed, speed_mps, Traced())
    if not shots:
        raise SystemExit(f"no frame at {args.times} s: the drive ended before")
    tiles = []
    font = cv2.FONT_HERSHEY_SIMPLEX
    for frame, distance_m, seen in shots:
        img = cv2.resize(cv2.cvtColor(frame, cv2.COLOR_RGB2BGR), (480, 240), interpolation=cv2.INTER_CUBIC)
        cv2.rectangle(img, (0, 0), (480, 26 + 18 * len(seen)), (255, 255, 255), -1)
        ttc = "" if distance_m is None else f" (TTC {distance_m / speed_mps:.1f} s)"
        head = "nothing in the path" if distance_m is None else f"nearest in path {distance_m:.1f} m ahead{ttc}"
        cv2.putText(img, head, (8, 18), font, 0.55, (0, 0, 0), 1, cv2.LINE_AA)
        for i, (label, (prob, dist, threshold)) in enumerate(zip(labels, seen, strict=True)):
            color = (0, 140, 0) if prob >= threshold else (0, 0, 200)
            cv2.putText(img, f"{label}: in path {prob:.2f}, {dist:.1f} m", (8, 38 + 18 * i), font, 0.55, color, 1, cv2.LINE_AA)
        tiles.append(img)
    tiles += [np.zeros_like(tiles[0])] * (len(tiles) % 2)
    grid = np.vstack([np.hstack(tiles[i : i + 2]) for i in range(0, len(tiles), 2)])
    args.out.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(args.out), grid, [cv2.IMWRITE_PNG_COMPRESSION, 9])
    print(f"wrote {args.out} ({len(shots)} frames)")


if __name__ == "__main__":
    main()
