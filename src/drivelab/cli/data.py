"""``drivelab record`` and ``drivelab analyze``: recordings in the Udacity format, and a look at them."""

from __future__ import annotations

import argparse
import json
import sys
import warnings
from pathlib import Path

from drivelab.cli.common import add_backend_args, add_world_args, backend_from_args, sim_config_from_args, track_range
from drivelab.sim.route import TASKS as ROUTE_TASKS


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "record",
        help="drive the expert and record frames in the Udacity simulator's format",
        description="drive the expert and record frames in the Udacity simulator's format",
    )
    p.add_argument("out", type=Path, help="recording folder (driving_log.csv, IMG/); rows append if it exists")
    p.add_argument("--track", type=track_range, default=None, help="track seed(s): 3, 0-4 or 1,5,7")
    p.add_argument("--towns", type=track_range, default=None, help="instead of loops (or beside them): routes through these towns")
    p.add_argument("--routes", type=track_range, default=None, help="with --towns: route seeds, each driven in every town")
    p.add_argument("--task", choices=ROUTE_TASKS, default="navigation", help="with --towns: the kind of route (default navigation)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--laps", type=int, default=None, help="laps per track (default 1)")
    g.add_argument("--seconds", type=float, default=None, help="simulated seconds per track instead of laps")
    p.add_argument("--fps", type=float, default=30.0, help="frames recorded per simulated second (default 30, as the paper)")
    p.add_argument("--noise", type=float, default=0.0, help="steering noise std: the car drifts and the labels recover")
    p.add_argument("--cameras", default="center,left,right", help="comma-separated camera names")
    p.add_argument("--speed", type=float, default=20.0, help="expert set speed in mph")
    p.add_argument("--header", action="store_true", help="write a header line (the simulator writes none)")
    p.add_argument("--relative-paths", action="store_true", help="write IMG/... paths (the simulator writes absolute ones)")
    p.add_argument("--seed", type=int, default=0, help="seed of the steering noise")
    add_world_args(p)
    add_backend_args(p, "tracks' drives")
    p.set_defaults(handler=cmd_record)

    p = sub.add_parser(
        "analyze",
        help="summarise driving logs and plot steering, speed and sample frames",
        description="summarise driving logs and plot steering, speed and sample frames",
    )
    p.add_argument("logs", nargs="+", type=Path, help="recording folders or driving_log.csv files")
    p.add_argument("--out", type=Path, required=True, help="folder for the report PNGs")
    p.add_argument(
        "--balance",
        type=float,
        default=None,
        metavar="KEEP",
        help="also show the histogram after keeping only this fraction of near-zero-steering rows",
    )
    p.add_argument("--strict", action="store_true", help="missing or truncated images are an error")
    p.add_argument("--json", type=Path, default=None, help="write the table as JSON")
    p.set_defaults(handler=cmd_analyze)


def cmd_record(args: argparse.Namespace) -> int:
    from drivelab.driving.record import record

    if args.track is None and args.towns is None:
        print("drivelab record: give --track A-B (loops) or --towns A-B --routes A-B (routes through towns)", file=sys.stderr)
        return 2
    if (args.towns is None) != (args.routes is None):
        print("drivelab record: --towns and --routes go together", file=sys.stderr)
        return 2
    routes = [(t, r, args.task) for t in args.towns for r in args.routes] if args.towns is not None else []
    cameras = tuple(c.strip() for c in args.cameras.split(",") if c.strip())
    laps = None if args.seconds is not None else (args.laps or 1)
    summary = record(
        args.out,
        args.track or [],
        laps=laps,
        seconds=args.seconds,
        fps=args.fps,
        noise_std=args.noise,
        speed_mph=args.speed,
        cameras=cameras,
        header=args.header,
        sim_config=sim_config_from_args(args),
        seed=args.seed,
        relative_paths=args.relative_paths,
        backend=backend_from_args(args),
        routes=routes,
    )
    sim_s = sum(d["elapsed_s"] for d in summary["drives"])
    where = ", ".join(x for x in (f"{len(args.track)} track(s)" if args.track else "", f"{len(routes)} route(s)" if routes else "") if x)
    print(
        f"recorded {summary['rows']} rows ({sim_s:.0f} s of driving on {where}) to {args.out} "
        f"in {summary['wall_s']:.1f} s, {summary['realtime_factor']:.1f}x real time"
    )
    return 0


def cmd_analyze(args: argparse.Namespace) -> int:
    from dataclasses import asdict

    from drivelab.data.analysis import analyze

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        st, files = analyze(args.logs, args.out, balance=args.balance, strict=args.strict)
    for w in caught:
        print(f"warning: {w.message}")
    print(f"{len(args.logs)} log(s):")
    print(st.table())
    for f in files:
        print(f"wrote {f}")
    if args.json:
        args.json.write_text(json.dumps(asdict(st), indent=2))
    return 0
