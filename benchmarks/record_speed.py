"""Recording speed: simulated seconds per wall second of ``drivelab record`` (three cameras, JPEG).

Beside it, in the same run, the cost of the two parts it is made of: rendering the three
320×160 frames and encoding them as JPEG. Target: >= 10x real time at 30 fps.

    python benchmarks/record_speed.py [--seconds 30] [--rounds 3] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time

import cv2


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    from drivelab.driving.record import record
    from drivelab.sim.simulator import Simulator

    sim = Simulator(3)  # also warms the world cache the recordings use
    factors, render_ms, encode_ms = [], [], []
    for _r in range(args.rounds):
        t = time.perf_counter()
        for _ in range(100):
            frames = sim.render(["center", "left", "right"])
        render_ms.append((time.perf_counter() - t) * 10)
        t = time.perf_counter()
        for _ in range(100):
            for img in frames.values():
                cv2.imencode(".jpg", cv2.cvtColor(img, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 90])
        encode_ms.append((time.perf_counter() - t) * 10)
        with tempfile.TemporaryDirectory() as tmp:
            factors.append(record(tmp, [3], laps=None, seconds=args.seconds, progress=False)["realtime_factor"])
    f = statistics.median(factors)
    print(f"\nrender 3 cameras: {statistics.median(render_ms):.2f} ms/frame; encode 3 JPEGs: {statistics.median(encode_ms):.2f} ms/frame")
    print(
        f"drivelab record, 3 cameras at 30 fps: {f:.1f}x real time (rounds: {', '.join(f'{x:.1f}' for x in factors)}); "
        f"target >= 10x: {'met' if f >= 10 else 'NOT met'}"
    )
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"realtime_factor": factors, "render3_ms": render_ms, "encode3_ms": encode_ms}, fh, indent=2)


if __name__ == "__main__":
    main()
