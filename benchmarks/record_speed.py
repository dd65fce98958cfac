"""Recording speed: simulated seconds per wall second of ``drivelab record`` (three cameras, JPEG).

Beside it, in the same run, what bounds it: rendering the three 320×160 frames (the main
thread), encoding them as JPEG, and the recorder alone, fed frames rendered beforehand as fast
as it takes them (JPEG encoding, atomic image writes and log rows on its writer thread; its
real-time factor is the most ``record`` could reach with rendering free). Target: >= 30x real
time at 30 fps on two cores.

    python benchmarks/record_speed.py [--seconds 30] [--rounds 3] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from dataclasses import replace

import cv2

TARGET_X = 30.0
FPS = 30.0
CAMERAS = ["center", "left", "right"]


def recorder_alone_x(sim, steps: list, repeats: int = 4) -> float:
    """Real-time factor of a Recorder fed the pre-rendered ``steps`` (ground truth, frames) back to back."""
    from drivelab.data.record import Recorder
    from drivelab.types import Controls

    controls = Controls(0.0, 0.5, 0.0)
    with tempfile.TemporaryDirectory() as tmp:
        rec = Recorder(tmp, fps=FPS)
        rec.start_track(sim, {})
        t = time.perf_counter()
        for k in range(repeats):
            for gt, frames in steps:  # each repeat later in simulated time: new file names, as in a drive
                rec.write(sim, replace(gt, time_s=gt.time_s + k * len(steps) / FPS), frames, controls, controls)
        rec.close()
        return repeats * len(steps) / FPS / (time.perf_counter() - t)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    from drivelab.driving.record import record
    from drivelab.sim.simulator import Simulator

    sim = Simulator(3)  # also warms the world cache the recordings use
    steps = []
    for _ in range(150):
        steps.append((sim.step(0.5, 0.0, 0.0), sim.render(CAMERAS)))
    factors, render_ms, encode_ms, recorder_x = [], [], [], []
    for _r in range(args.rounds):
        t = time.perf_counter()
        for _ in range(100):
            frames = sim.render(CAMERAS)
        render_ms.append((time.perf_counter() - t) * 10)
        t = time.perf_counter()
        for _ in range(100):
            for img in frames.values():
                cv2.imencode(".jpg", cv2.cvtColor(img, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 90])
        encode_ms.append((time.perf_counter() - t) * 10)
        recorder_x.append(recorder_alone_x(sim, steps))
        with tempfile.TemporaryDirectory() as tmp:
            factors.append(record(tmp, [3], laps=None, seconds=args.seconds, progress=False)["realtime_factor"])
    f, render = statistics.median(factors), statistics.median(render_ms)
    print(
        f"\nrender 3 cameras: {render:.2f} ms/frame (alone, at most {1000 / FPS / render:.1f}x real time); "
        f"encode 3 JPEGs: {statistics.median(encode_ms):.2f} ms/frame; "
        f"recorder alone: {statistics.median(recorder_x):.1f}x real time"
    )
    print(
        f"drivelab record, 3 cameras at 30 fps: {f:.1f}x real time (rounds: {', '.join(f'{x:.1f}' for x in factors)}); "
        f"target >= {TARGET_X:.0f}x: {'met' if f >= TARGET_X else 'NOT met'}"
    )
    if args.json:
        with open(args.json, "w") as fh:
            figures = {"realtime_factor": factors, "render3_ms": render_ms, "encode3_ms": encode_ms, "recorder_alone_x": recorder_x}
            json.dump(figures, fh, indent=2)


if __name__ == "__main__":
    main()
