"""The ``drivelab`` command line: one sub-command per stage of the pipeline."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

Handler = Callable[[argparse.Namespace], int]
_COMMANDS: dict[str, tuple[str, Callable[[argparse.ArgumentParser], None], Handler]] = {}


def command(name: str, help: str, configure: Callable[[argparse.ArgumentParser], None]) -> Callable[[Handler], Handler]:
    def deco(fn: Handler) -> Handler:
        _COMMANDS[name] = (help, configure, fn)
        return fn
    return deco


def track_range(text: str) -> list[int]:
    """'3', '10000-10019' or '1,2,5-7' -> a list of track seeds."""
    out: list[int] = []
    try:
        for part in text.split(","):
            part = part.strip()
            if "-" in part:
                a, b = part.split("-", 1)
                lo, hi = int(a), int(b)
                if hi < lo:
                    raise ValueError
                out.extend(range(lo, hi + 1))
            elif part:
                out.append(int(part))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected track seeds like '3', '10000-10019' or '1,2,5-7', got {text!r}") from None
    if not out or min(out) < 0:
        raise argparse.ArgumentTypeError(f"track seeds must be integers >= 0, got {text!r}")
    return out


def add_world_args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("world")
    g.add_argument("--no-scenery", action="store_true", help="no trees, lamps, parked cars or walls")
    g.add_argument("--obstacles", type=int, default=0, help="cones, boxes and stopped cars on the road (default 0)")
    g.add_argument("--shadows", action="store_true", help="objects cast long shadows across the road")
    g.add_argument("--vary-lighting", action="store_true", help="seeded random brightness and sun direction")
    g.add_argument("--vary-palette", action="store_true", help="seeded random road, grass and sky colours")
    g.add_argument("--layout", choices=("two_way", "single"), default="two_way", help="two-way road (default) or one wide lane")


def world_config_from_args(args: argparse.Namespace):  # noqa: ANN201 - imports stay lazy
    from drivelab.sim.simulator import SimConfig
    from drivelab.sim.track import TrackConfig
    from drivelab.sim.world import WorldConfig

    track = TrackConfig(layout=args.layout, lane_width_m=7.4 if args.layout == "single" else 3.7)
    world = WorldConfig(scenery=not args.no_scenery, obstacles=args.obstacles, shadows=args.shadows,
                        vary_lighting=args.vary_lighting, vary_palette=args.vary_palette)
    return SimConfig(track=track, world=world)


def _drive_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("model", nargs="?", help="a trained model folder (omit to drive the expert)")
    p.add_argument("--driver", choices=("expert", "model"), default=None, help="who drives (default: model if MODEL is given, else expert)")
    p.add_argument("--track", type=int, default=0, help="track seed (0-9999 training, >= 10000 held out)")
    p.add_argument("--laps", type=int, default=1)
    p.add_argument("--speed", type=float, default=None, help="set speed in mph (expert default 20, model default 9)")
    p.add_argument("--noise", type=float, default=0.0, help="expert steering noise std (steering units)")
    p.add_argument("--video", type=Path, default=None, help="write an MP4 of the cameras, a top-down map and telemetry")
    p.add_argument("--json", type=Path, default=None, help="write the summary as JSON")
    p.add_argument("--max-seconds", type=float, default=None, help="stop after this much simulated time")
    p.add_argument("--seed", type=int, default=0, help="seed of the expert's noise")
    add_world_args(p)


@command("drive", "drive a lap of a track (expert or model) and print how it went", _drive_args)
def cmd_drive(args: argparse.Namespace) -> int:
    from drivelab.driving import ExpertPilot, VideoPart, drive
    from drivelab.sim.expert import ExpertConfig
    from drivelab.sim.simulator import Simulator

    driver = args.driver or ("model" if args.model else "expert")
    cfg = world_config_from_args(args)
    sim = Simulator(args.track, cfg)
    if driver == "expert":
        pilot = ExpertPilot(ExpertConfig(speed_mph=args.speed or 20.0, noise_std=args.noise), seed=args.seed)
    else:
        if not args.model:
            print("drivelab drive: --driver model needs a MODEL folder", file=sys.stderr)
            return 2
        from drivelab.cloning.pilot import ModelPilot

        pilot = ModelPilot.load(args.model, speed_mph=args.speed or 9.0)
    parts = [VideoPart(str(args.video))] if args.video else []
    result = drive(sim, pilot, laps=args.laps, max_seconds=args.max_seconds, parts=parts)
    s = result.summary()
    laps = ", ".join(f"{t:.1f} s" for t in result.lap_times_s) or "none completed"
    print(f"track {result.track} ({sim.track.length_m:.0f} m), {result.pilot}: lap times {laps}")
    print(f"  mean |d| {result.mean_abs_offset_m:.3f} m, max |d| {result.max_abs_offset_m:.3f} m, "
          f"mean speed {result.mean_speed_mph:.1f} mph, off-road steps {result.off_road_steps}, collision steps {result.collision_steps}")
    if args.video:
        print(f"  video: {args.video} ({parts[0].writer.frames} frames)")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(s, indent=2))
    return 0


def _frames_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("out", type=Path, help="folder for the PNG files")
    p.add_argument("--track", type=int, default=0)
    p.add_argument("--at", type=float, nargs="+", default=[0.0, 100.0, 200.0], help="arc lengths (m) to render at")
    p.add_argument("--width", type=int, default=320)
    p.add_argument("--height", type=int, default=160)
    add_world_args(p)


@command("frames", "save camera frames and a top-down view of a track as PNG files", _frames_args)
def cmd_frames(args: argparse.Namespace) -> int:
    import cv2
    import numpy as np

    from drivelab.sim.camera import udacity_rig
    from drivelab.sim.simulator import SimConfig, Simulator

    base = world_config_from_args(args)
    cfg = SimConfig(track=base.track, world=base.world, cameras=udacity_rig(args.width, args.height))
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


def build_parser() -> argparse.ArgumentParser:
    from drivelab import __version__

    parser = argparse.ArgumentParser(prog="drivelab", description="Camera-based autonomous driving on an ordinary computer.")
    parser.add_argument("--version", action="version", version=f"drivelab {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    _load_commands()
    for name, (help_, configure, fn) in _COMMANDS.items():
        p = sub.add_parser(name, help=help_, description=help_)
        configure(p)
        p.set_defaults(handler=fn)
    return parser


def _load_commands() -> None:
    """Commands of later pipeline stages register themselves when their module is imported."""
    import importlib

    for mod in ("drivelab.data.cli", "drivelab.cloning.cli"):
        try:
            importlib.import_module(mod)
        except ModuleNotFoundError as e:
            if e.name is None or not mod.startswith(e.name):
                raise


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.handler(args) or 0)
    except (ValueError, FileNotFoundError, OSError) as e:
        print(f"drivelab {args.command}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"drivelab {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # run as the package's module so that sub-command modules register with it
    from drivelab.cli import main as package_main

    sys.exit(package_main())
