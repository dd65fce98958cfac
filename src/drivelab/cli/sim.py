"""``drivelab frames``: look at a track through the cameras."""

from __future__ import annotations

import argparse
from pathlib import Path

from drivelab.cli.common import add_world_args, sim_config_from_args


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "frames",
        help="save camera frames and a top-down view of a track as PNG files",
        description="save camera frames and a top-down view of a track as PNG files",
    )
    p.add_argument("out", type=Path, help="folder for the PNG files")
    p.add_argument("--track", type=int, default=0)
    p.add_argument("--at", type=float, nargs="+", default=[0.0, 100.0, 200.0], help="arc lengths (m) to render at")
    p.add_argument("--width", type=int, default=320)
    p.add_argument("--height", type=int, default=160)
    add_world_args(p)
    p.set_defaults(handler=cmd_frames)


def cmd_frames(args: argparse.Namespace) -> int:
    from dataclasses import replace

    import cv2
    import numpy as np

    from drivelab.sim.camera import udacity_rig
    from drivelab.sim.simulator import Simulator

    cfg = replace(sim_config_from_args(args), cameras=udacity_rig(args.width, args.height))
    sim = Simulator(args.track, cfg)
    args.out.mkdir(parents=True, exist_ok=True)
    for s in args.at:
        sim.reset(s_m=s)
        f = sim.render()
        row = np.hstack([f["left"], f["center"], f["right"]])
        path = args.out / f"track{args.track}_s{s:.0f}.png"
        cv2.imwrite(str(path), cv2.cvtColor(row, cv2.COLOR_RGB2BGR))
        cv2.imwrite(str(args.out / f"track{args.track}_s{s:.0f}_top.png"), cv2.cvtColor(sim.render_topdown(400, 80.0), cv2.COLOR_RGB2BGR))
        print(path)
    return 0
