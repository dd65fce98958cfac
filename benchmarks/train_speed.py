"""PilotNet training throughput through the real pipeline, beside bare model compute.

In one run: (a) samples/s of PilotNet training steps on synthetic tensors already in memory
(batch 64, Adam, channels_last) — the bare compute; (b) samples/s of ``drivelab train`` on a
recorded log (JPEG decoding, augmentation and preprocessing in the loader's worker processes),
from its last epoch, so that worker start-up is not counted. Target: (b) >= 80 % of (a).

    python benchmarks/train_speed.py [--seconds 60] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile

import torch


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0, help="length of the recorded log (30 rows per second)")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parent))
    from data_speed import train_rate

    from drivelab.cloning.train import TrainConfig, train
    from drivelab.data.record import record

    with tempfile.TemporaryDirectory() as tmp:
        record(f"{tmp}/data", [3], laps=None, seconds=args.seconds, noise_std=0.1, progress=False)
        bare_before = train_rate(steps=15)
        res = train([f"{tmp}/data"], f"{tmp}/model", TrainConfig(epochs=2, val=0.0), progress=False, log_fn=lambda m: None)
        bare_after = train_rate(steps=15)
    bare = statistics.mean([bare_before, bare_after])
    print(f"\n{'what':55s} {'samples/s':>10s}")
    print(f"{'bare compute: synthetic tensors (before / after)':55s} {bare_before:5.0f} / {bare_after:.0f}")
    print(f"{'drivelab train: real log, augmented, loader workers':55s} {res.samples_per_s:10.0f}")
    ratio = res.samples_per_s / bare
    print(f"pipeline / bare compute: {100 * ratio:.0f} % (target >= 80 %: {'met' if ratio >= 0.8 else 'NOT met'}); torch threads {torch.get_num_threads()}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"bare_samples_per_s": [bare_before, bare_after], "pipeline_samples_per_s": res.samples_per_s, "ratio": ratio}, f, indent=2)


if __name__ == "__main__":
    main()
