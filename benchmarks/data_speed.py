"""Augmented 66×200 samples/s from the data loader, beside PilotNet's training throughput.

Records a short expert drive (or uses --data DIR), then in interleaved rounds measures
(a) samples/s produced by the DataLoader with background workers, all augmentations on, and
(b) samples/s of PilotNet training steps (batch 64, Adam, channels_last) on synthetic tensors.
The loader must not be the bottleneck: target (a) >= 2 x (b).

    python benchmarks/data_speed.py [--data DIR] [--workers 2] [--rounds 3] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time

import torch


def loader_rate(dataset, workers: int, batches: int, batch: int = 64) -> float:  # noqa: ANN001
    from drivelab.data.dataset import make_loader

    loader = make_loader(dataset, batch_size=batch, workers=workers, seed=0)
    it = iter(loader)
    next(it)  # workers started, first batch out
    t = time.perf_counter()
    n = 0
    for _ in range(batches):
        try:
            x, _ = next(it)
        except StopIteration:
            it = iter(loader)
            x, _ = next(it)
        n += len(x)
    return n / (time.perf_counter() - t)


def train_rate(steps: int, batch: int = 64) -> float:
    from drivelab.cloning.model import PilotNet

    model = PilotNet().to(memory_format=torch.channels_last).train()
    opt = torch.optim.Adam(model.parameters(), 1e-4)
    x = torch.randint(0, 256, (batch, 3, 66, 200), dtype=torch.uint8).to(memory_format=torch.channels_last)
    y = torch.randn(batch, 1)
    for _ in range(3):
        opt.zero_grad()
        torch.nn.functional.mse_loss(model(x), y).backward()
        opt.step()
    t = time.perf_counter()
    for _ in range(steps):
        opt.zero_grad()
        torch.nn.functional.mse_loss(model(x), y).backward()
        opt.step()
    return steps * batch / (time.perf_counter() - t)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=None, help="a recording folder (default: record 20 s on track 3)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    torch.set_num_threads(2)
    from drivelab.data.augment import AugmentConfig
    from drivelab.data.dataset import DrivingDataset
    from drivelab.data.reader import read_logs

    with tempfile.TemporaryDirectory() as tmp:
        data = args.data
        if data is None:
            from drivelab.driving.record import record

            record(tmp, [3], laps=None, seconds=20.0, noise_std=0.1, progress=False)
            data = tmp
        log = read_logs([data])
        ds = DrivingDataset(log, augment=AugmentConfig(), seed=0)
        loads, trains = [], []
        for _ in range(args.rounds):
            loads.append(loader_rate(ds, args.workers, batches=12))
            trains.append(train_rate(steps=12))
    load, train = statistics.median(loads), statistics.median(trains)
    print(f"\n{'what':52s} {'samples/s (median)':>19s}")
    print(f"{f'data loader, all augmentations, {args.workers} workers':52s} {load:19.0f}")
    print(f"{'PilotNet training steps (batch 64, channels_last)':52s} {train:19.0f}")
    print(f"ratio loader / training: {load / train:.2f}x (target >= 2x: {'met' if load >= 2 * train else 'NOT met'})")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(
                {"loader_samples_per_s": loads, "train_samples_per_s": trains, "ratio": load / train, "workers": args.workers}, f, indent=2
            )


if __name__ == "__main__":
    main()
