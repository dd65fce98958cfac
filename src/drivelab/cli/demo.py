"""``drivelab demo``: a car learns to drive, with a report to look at."""

from __future__ import annotations

import argparse
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "demo",
        help="record expert data, train PilotNet, evaluate it on held-out tracks, train DQN on its features, write report.html",
        description="record expert data, train PilotNet, evaluate it on held-out tracks, film a lap, train DQN (dqn-pre-cnn) "
        "on the cloned network's features and evaluate it on the same tracks, write report.html",
    )
    p.add_argument("--out", type=Path, default=Path("demo_out"), help="output folder (report.html and everything it shows)")
    p.add_argument("--quick", action="store_true", help="a small run (under 3 minutes)")
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(handler=cmd_demo)


def cmd_demo(args: argparse.Namespace) -> int:
    from drivelab.demo import DemoConfig, run_demo

    cfg = DemoConfig.quick(args.seed) if args.quick else DemoConfig(seed=args.seed)
    report = run_demo(args.out, cfg)
    print(f"report: {report}")
    return 0
