"""PilotNet training throughput through the real pipeline, beside bare model compute.

In one run, interleaved rounds (so a noisy machine slows both alike) of
(a) bare compute: training steps on a synthetic batch already in memory (batch 64, Adam,
    channels_last), and
(b) the pipeline decoding JPEGs: the same steps fed by the data loader over a recorded log
    (JPEG decoding, augmentation, preprocessing in worker processes; workers already started), and
(c) the pipeline with the frame cache, as ``drivelab train`` runs it: frames decoded once into
    ``.drivelab_cache/`` beside the log (built before the rounds), augmentation per sample, and
(d) the same with no worker process (loading in the training process, between steps).
Target: (c) >= 95 % of (a).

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
    from drivelab.data.dataset import DrivingDataset, cameras_read, make_loader
    from drivelab.data.frame_cache import cache_frames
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
    bare: list[float] = []
    pipes: dict[str, list[float]] = {"decoded": [], "cached": [], "cached, in process": []}
    with tempfile.TemporaryDirectory() as tmp:
        record(tmp, [3], laps=None, seconds=args.seconds, noise_std=0.1, progress=False)
        log = read_logs([tmp])
        augment = AugmentConfig()
        cache = cache_frames(log, cameras_read(log, augment), progress=False)
        settings = {"decoded": (None, workers), "cached": (cache, workers), "cached, in process": (cache, 0)}
        loaders = {
            k: make_loader(DrivingDataset(log, augment=augment, frames=f), batch_size=64, workers=w) for k, (f, w) in settings.items()
        }
        batches = {k: iter(loader) for k, loader in loaders.items()}
        for k in loaders:
            for _ in range(3):
                step(*next(batches[k]))
        for r in range(args.rounds):
            t = time.perf_counter()
            for _ in range(args.batches):
                step(xs, ys)
            bare.append(64 * args.batches / (time.perf_counter() - t))
            for k, loader in loaders.items():
                t = time.perf_counter()
                n = 0
                while n < args.batches:
                    try:
                        x, y = next(batches[k])
                    except StopIteration:
                        loader.sampler.set_epoch(r + 1)
                        batches[k] = iter(loader)
                        continue
                    step(x, y)
                    n += 1
                pipes[k].append(64 * args.batches / (time.perf_counter() - t))
    b = statistics.median(bare)
    p = {k: statistics.median(v) for k, v in pipes.items()}
    print(f"\n{'what (median of rounds)':58s} {'samples/s':>10s} {'/ bare':>7s}")
    print(f"{'bare compute: synthetic batch in memory':58s} {b:10.0f}")
    print(f"{f'pipeline: JPEGs decoded per sample, {workers} loader worker(s)':58s} {p['decoded']:10.0f} {100 * p['decoded'] / b:6.0f}%")
    print(f"{f'pipeline: frame cache (drivelab train), {workers} worker(s)':58s} {p['cached']:10.0f} {100 * p['cached'] / b:6.0f}%")
    in_process = p["cached, in process"]
    print(f"{'pipeline: frame cache, 0 workers (in the training process)':58s} {in_process:10.0f} {100 * in_process / b:6.0f}%")
    met = "met" if p["cached"] >= 0.95 * b else "NOT met"
    print(f"frame cache / bare compute: target >= 95 %: {met}; torch threads {torch.get_num_threads()}")
    if args.json:
        with open(args.json, "w") as f:
            out = {"bare_samples_per_s": bare, "workers": workers}
            out |= {"pipeline_samples_per_s": pipes, "ratio": {k: p[k] / b for k in p}}
            json.dump(out, f, indent=2)


if __name__ == "__main__":
    main()
