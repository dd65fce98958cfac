"""PilotNet training throughput through the real pipeline, beside bare model compute.

In one run, interleaved rounds (so a noisy machine slows both alike) of
(a) bare compute: training steps on a synthetic batch already in memory (batch 64, Adam,
    channels_last), and
(b) the pipeline: the same steps fed by ``drivelab train``'s data loader over a recorded log
    (JPEG decoding, augmentation, preprocessing in worker processes; workers already started).
Target: (b) >= 80 % of (a).

    python benchmarks/train_speed.py [--seconds 40] [--rounds 5] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time

import torch


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=40.0, help="length of the recorded log (30 rows per second)")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--batches", type=int, default=15, help="training steps per round")
    ap.add_argument("--workers", type=int, default=None, help="loader workers (default: as drivelab train)")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    import os

    from drivelab.cloning.model import PilotNet
    from drivelab.data.augment import AugmentConfig
    from drivelab.data.dataset import DrivingDataset, make_loader
    from drivelab.data.reader import read_logs
    from drivelab.driving.record import record

    workers = args.workers if args.workers is not None else min(2, max(1, (os.cpu_count() or 2) - 1))
    model = PilotNet().to(memory_format=torch.channels_last).train()
    opt = torch.optim.Adam(model.parameters(), 1e-4)

    def step(x: torch.Tensor, y: torch.Tensor) -> None:
        opt.zero_grad(set_to_none=True)
        torch.nn.functional.mse_loss(model(x.contiguous(memory_format=torch.channels_last)), y).backward()
        opt.step()

    xs = torch.randint(0, 256, (64, 3, 66, 200), dtype=torch.uint8).to(memory_format=torch.channels_last)
    ys = torch.randn(64, 1)
    bare, pipe = [], []
    with tempfile.TemporaryDirectory() as tmp:
        record(tmp, [3], laps=None, seconds=args.seconds, noise_std=0.1, progress=False)
        loader = make_loader(DrivingDataset(read_logs([tmp]), augment=AugmentConfig()), batch_size=64, workers=workers)
        batches = iter(loader)
        for _ in range(3):
            step(*next(batches))
        for r in range(args.rounds):
            t = time.perf_counter()
            for _ in range(args.batches):
                step(xs, ys)
            bare.append(64 * args.batches / (time.perf_counter() - t))
            t = time.perf_counter()
            n = 0
            while n < args.batches:
                try:
                    x, y = next(batches)
                except StopIteration:
                    loader.sampler.set_epoch(r + 1)
                    batches = iter(loader)
                    continue
                step(x, y)
                n += 1
            pipe.append(64 * args.batches / (time.perf_counter() - t))
    b, p = statistics.median(bare), statistics.median(pipe)
    print(f"\n{'what (median of rounds)':58s} {'samples/s':>10s}")
    print(f"{'bare compute: synthetic batch in memory':58s} {b:10.0f}")
    print(f"{f'pipeline: recorded log, augmented, {workers} loader worker(s)':58s} {p:10.0f}")
    print(
        f"pipeline / bare compute: {100 * p / b:.0f} % (target >= 80 %: {'met' if p >= 0.8 * b else 'NOT met'}); "
        f"torch threads {torch.get_num_threads()}"
    )
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"bare_samples_per_s": bare, "pipeline_samples_per_s": pipe, "ratio": p / b, "workers": workers}, f, indent=2)


if __name__ == "__main__":
    main()
