"""PilotNet batch-1 latency in torch and onnxruntime, and the closed-loop frame rate of driving.

Trains a throwaway model on a short recording (weights do not change the timing), then measures
in one run: batch-1 latency (median and p99 over many calls) for torch and onnxruntime, and the
frames/s of ``drivelab drive MODEL`` without video (render, preprocess, infer, step).
Targets: onnxruntime <= 1 ms, torch <= 2 ms per frame.

    python benchmarks/inference_speed.py [--calls 2000] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time

import numpy as np


def latency_ms(fn, x: np.ndarray, calls: int) -> tuple[float, float]:  # noqa: ANN001
    for _ in range(50):
        fn(x)
    times = np.empty(calls)
    for i in range(calls):
        t = time.perf_counter()
        fn(x)
        times[i] = time.perf_counter() - t
    return float(np.median(times) * 1e3), float(np.percentile(times, 99) * 1e3)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--calls", type=int, default=2000)
    ap.add_argument("--drive-seconds", type=float, default=30.0)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    import torch

    from drivelab.cloning.pilot import ModelPilot, SteeringModel
    from drivelab.cloning.train import TrainConfig, train
    from drivelab.driving import drive
    from drivelab.driving.record import record
    from drivelab.sim.simulator import Simulator

    with tempfile.TemporaryDirectory() as tmp:
        record(f"{tmp}/data", [3], laps=None, seconds=3.0, progress=False)
        train([f"{tmp}/data"], f"{tmp}/model", TrainConfig(epochs=1, val=0.0, workers=0), progress=False, log_fn=lambda m: None)
        x = np.random.default_rng(0).integers(0, 256, (1, 66, 200, 3), dtype=np.uint8)
        rows = {}
        for backend, threads in (("torch", 1), ("torch", 2), ("onnx", 1), ("onnx", 2)):
            torch.set_num_threads(threads)
            m = SteeringModel(f"{tmp}/model", backend=backend, threads=threads)
            rows[f"{backend}, {threads} thread(s)"] = latency_ms(m, x, args.calls)
        torch.set_num_threads(2)
        sim = Simulator(10000)
        pilot = ModelPilot.load(f"{tmp}/model")
        t = time.perf_counter()
        res = drive(sim, pilot, laps=1, max_seconds=args.drive_seconds, progress=False)
        fps = res.steps / (time.perf_counter() - t)
    print(f"\n{'PilotNet batch 1':28s} {'median ms':>10s} {'p99 ms':>8s}")
    for k, (med, p99) in rows.items():
        print(f"{k:28s} {med:10.3f} {p99:8.3f}")
    best_onnx = min(v[0] for k, v in rows.items() if k.startswith("onnx"))
    best_torch = min(v[0] for k, v in rows.items() if k.startswith("torch"))
    print(f"closed loop (drivelab drive MODEL, no video): {fps:.0f} frames/s ({res.steps} frames)")
    print(f"target onnxruntime <= 1 ms: {'met' if best_onnx <= 1 else 'NOT met'}; torch <= 2 ms: {'met' if best_torch <= 2 else 'NOT met'}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"latency_ms": {k: {"median": v[0], "p99": v[1]} for k, v in rows.items()}, "closed_loop_fps": fps}, f, indent=2)


if __name__ == "__main__":
    main()
