"""``drivelab serve`` (a drive.py for the Udacity simulator) and ``drivelab connect`` (the embedded simulator as its client)."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

from drivelab.cli.common import add_pilot_options, add_world_args, log_to_stderr, sim_config_from_args, track_range


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "serve",
        help="stand in for drive.py: drive the Udacity simulator (or drivelab connect) with a pilot",
        description="Serve a pilot to the Udacity simulator over its socket protocol, as drive.py does: "
        "ws://HOST:PORT/socket.io/?EIO=4&transport=websocket, telemetry in, steer out, lock-step. "
        "Current Socket.IO clients (python-socketio 5) are accepted too.",
    )
    p.add_argument("pilot", help="a pilot folder (a trained model from drivelab train)")
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1; others expose the pilot to the network)")
    p.add_argument("--port", type=int, default=4567, help="TCP port (default 4567, the simulator's; 0 picks a free one)")
    add_pilot_options(p, speed_help="set speed of the PI speed control in mph (default 9, as drive.py)")
    p.add_argument(
        "--speed-control",
        choices=("pi", "limit", "pilot"),
        default="pi",
        help="throttle: drive.py's PI controller (default), 'limit' = 1 - steering^2 - (speed/limit)^2 with limit 25 mph "
        "(10 after exceeding it), or the pilot's own throttle - brake",
    )
    p.add_argument(
        "--record",
        type=Path,
        default=None,
        metavar="DIR",
        help="write what is driven as a Udacity log: DIR/driving_log.csv + DIR/IMG/center_*.jpg (appends)",
    )
    p.add_argument("--quiet", action="store_true", help="no status line per second")
    p.set_defaults(handler=cmd_serve)

    c = sub.add_parser(
        "connect",
        help="drive the embedded simulator from a drive.py-compatible server, evaluated like drivelab evaluate",
        description="Run the embedded simulator as a client speaking exactly the Unity simulator's protocol, so that "
        "any drive.py-compatible server (drive.py, a student's script, drivelab serve) drives drivelab's "
        "tracks; prints the evaluator's table (autonomy, laps, lateral RMSE).",
    )
    c.add_argument("--host", default="127.0.0.1", help="the server's address (default 127.0.0.1)")
    c.add_argument("--port", type=int, default=4567, help="the server's port (default 4567)")
    c.add_argument("--track", type=track_range, required=True, help="track seed(s): 10003, 10000-10004 or 1,5,7")
    c.add_argument("--laps", type=int, default=1, help="laps per track (default 1)")
    c.add_argument("--max-seconds", type=float, default=None, help="stop a drive after this much simulated time")
    c.add_argument(
        "--circle-radius",
        type=float,
        default=None,
        metavar="M",
        help="drive a circular track of this radius (m) instead of the seeded one: a short lap",
    )
    c.add_argument("--timeout", type=float, default=10.0, help="seconds to wait for each reply (default 10)")
    c.add_argument("--video", type=Path, default=None, help="write the dashboard video (MP4)")
    c.add_argument("--json", type=Path, default=None, help="write the evaluation as JSON (as drivelab evaluate --json)")
    add_world_args(c)
    c.set_defaults(handler=cmd_connect)


def _require_websockets(command: str) -> None:
    import importlib.util

    from drivelab.errors import DrivelabError

    if importlib.util.find_spec("websockets") is None:
        raise DrivelabError(f"drivelab {command} needs the websockets package: pip install 'drivelab[bridge]'")


def cmd_serve(args: argparse.Namespace) -> int:
    _require_websockets("serve")
    with log_to_stderr("drivelab.bridge"):
        return _serve(args)


def _serve(args: argparse.Namespace) -> int:
    from drivelab.bridge.server import BridgeServer
    from drivelab.driving.pilots import PilotOptions, pilot_spec
    from drivelab.errors import ConfigError, IncompatibleModelError

    pilot = pilot_spec(args.pilot, PilotOptions(speed_mph=args.speed, backend=args.backend)).build()
    if not pilot.cameras:
        raise ConfigError(
            f"{args.pilot}: this pilot uses no camera: it drives from the simulator's ground truth, which a simulator "
            "over the socket does not send (only the center camera and the speed); serve a model folder"
        )
    if set(pilot.cameras) - {"center"}:
        raise ConfigError(f"{args.pilot}: this pilot needs the cameras {', '.join(pilot.cameras)}; the simulator sends only the center one")
    check_rig = getattr(pilot, "check_rig", None)
    if check_rig is not None:  # the Unity simulator's center camera is the Udacity rig's
        from drivelab.sim.camera import udacity_rig

        try:
            check_rig({c.name: c for c in udacity_rig()})
        except IncompatibleModelError as e:
            logging.getLogger("drivelab.bridge").warning("%s; the Udacity simulator's camera is the standard rig", e)
    status = None if args.quiet else (lambda line: print(line, flush=True))
    server = BridgeServer(
        pilot,
        host=args.host,
        port=args.port,
        speed_control=args.speed_control,
        speed_mph=args.speed,
        record_dir=str(args.record) if args.record else None,
        status=status,
    )
    server.on_listening = lambda: print(
        f"drivelab serve: {pilot.name} on {server.url} (speed control {args.speed_control}"
        f"{f', {args.speed:g} mph' if args.speed_control == 'pi' else ''}"
        f"{f', recording to {args.record}' if args.record else ''}); Ctrl-C to stop",
        flush=True,
    )
    server.run()
    recorded = f"; {server.recorder.rows} rows recorded to {args.record}" if server.recorder is not None else ""
    print(
        f"drivelab serve: {server.stats.connections} connections, {server.stats.frames} frames "
        f"({server.stats.steers} steer, {server.stats.manuals} manual){recorded}",
        flush=True,
    )
    return 0


def cmd_connect(args: argparse.Namespace) -> int:
    from drivelab.bridge.client import RemotePilot, connect_drive
    from drivelab.driving import Evaluation, InterventionRule, table, write_json

    if args.laps < 1:
        raise ValueError(f"--laps must be >= 1, got {args.laps}")
    if args.circle_radius is not None and not args.circle_radius >= 15.0:
        raise ValueError(f"--circle-radius must be >= 15 m (the tightest curve a track may have), got {args.circle_radius}")
    _require_websockets("connect")
    cfg = sim_config_from_args(args)
    pilot = RemotePilot(args.host, args.port, timeout_s=args.timeout)
    with log_to_stderr("drivelab.bridge"):
        results = connect_drive(
            pilot,
            args.track,
            laps=args.laps,
            max_seconds=args.max_seconds,
            sim_config=cfg,
            circle_radius_m=args.circle_radius,
            video=str(args.video) if args.video else None,
        )
    ev = Evaluation(pilot.name, results, InterventionRule())
    print(table([ev]))
    s = pilot.stats
    print(
        f"protocol: {s.frames} telemetry frames, {s.steers} steer and {s.manuals} manual replies, "
        f"mean round trip {s.mean_round_trip_ms:.2f} ms, {s.pings} pings / {s.pongs} pongs"
    )
    if args.json:
        write_json([ev], args.json, cfg)
        print(f"wrote {args.json}")
    if args.video:
        print(f"wrote {args.video}")
    return 0
