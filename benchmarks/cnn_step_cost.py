"""Cost of one DQN gradient step of the paper's DQN-CNN trunk at several input sizes, side by side in one run.

    python benchmarks/cnn_step_cost.py [--threads 1] [--repeats 10]

Batch 32: two no-grad forward passes (online and target network on s'), then forward + backward +
Adam on s, as SB3's DQN does per update; trunk 3 conv 64 × 7×7/5×5/3×3 (strides 4, 2, 1), ReLU,
2×2 average pooling, + (v, d, φ), FC 256, 27 outputs. Prints ms per step for RGB and gray at 84×84 and 64×64.
"""

from __future__ import annotations

import argparse
import time

import torch
from torch import nn


def trunk(channels: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(channels, 64, 7, stride=4),
        nn.ReLU(),
        nn.Conv2d(64, 64, 5, stride=2),
        nn.ReLU(),
        nn.Conv2d(64, 64, 3, stride=1),
        nn.ReLU(),
        nn.AvgPool2d(2),
        nn.Flatten(),
    )


def step_ms(channels: int, size_px: int, repeats: int) -> tuple[int, float]:
    net, x = trunk(channels), torch.rand(32, channels, size_px, size_px)
    n_feat = int(net(x[:1]).shape[1])
    head = nn.Sequential(nn.Linear(n_feat + 3, 256), nn.ReLU(), nn.Linear(256, 27))
    opt = torch.optim.Adam([*net.parameters(), *head.parameters()], 1e-4)

    def step() -> None:
        with torch.no_grad():
            net(x), net(x)
        q = head(torch.cat([net(x), torch.zeros(32, 3)], 1))
        q.sum().backward()
        opt.step()
        opt.zero_grad()

    step()
    t = time.perf_counter()
    for _ in range(repeats):
        step()
    return n_feat, (time.perf_counter() - t) / repeats * 1000


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--repeats", type=int, default=10)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    print(f"{'input':>12s} {'features':>8s} {'ms/step':>8s}")
    for channels, size in ((3, 84), (1, 84), (3, 64), (1, 64)):
        n, ms = step_ms(channels, size, args.repeats)
        print(f"{f'{channels}×{size}×{size}':>12s} {n:8d} {ms:8.1f}")


if __name__ == "__main__":
    main()
