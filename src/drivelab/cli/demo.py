"""``drivelab demo``: a car learns to drive, with a report to look at."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "demo",
        help="record expert data, train PilotNet, evaluate and film it, drive obstacle scenarios (with --rl-steps: DQN), write report.html",
        description="record expert data, train PilotNet, evaluate it on held-out tracks, film a lap, drive obstacle scenarios "
        "(the avoiding expert, the cloned model, the plain expert) and film a warned pass; with --rl-steps N also train "
        "DQN (dqn-pre-cnn) on the cloned network's features and evaluate it on the same tracks; write report.html",
    )
    p.add_argument("--out", type=Path, default=Path("demo_out"), help="output folder (report.html and everything it shows)")
    p.add_argument("--quick", action="store_true", help="a small run (under 3 minutes)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--rl-steps",
        type=int,
        default=None,
        metavar="N",
        help="add the RL stage: N env steps of dqn-pre-cnn on the cloned trunk (e.g. 10000; adds ~4-5 min to the default demo)",
    )
    p.set_defaults(handler=cmd_demo)


def cmd_demo(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from drivelab.demo import DemoConfig, run_demo

    cfg = DemoConfig.quick(args.seed) if args.quick else DemoConfig(seed=args.seed)
    if args.rl_steps is not None:
        if args.rl_steps < 0:
            print("drivelab demo: --rl-steps must be >= 0", file=sys.stderr)
            return 2
        cfg = replace(cfg, rl_steps=args.rl_steps)
    report = run_demo(args.out, cfg)
    print(f"report: {report}")
    return 0
