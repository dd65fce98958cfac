"""``drivelab cockpit``: drive the simulator yourself in a browser, record it, or watch a pilot and take over."""

from __future__ import annotations

import argparse
from pathlib import Path

from drivelab.cli.common import add_pilot_options, add_world_args, log_to_stderr


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "cockpit",
        help="drive it yourself: a browser cockpit with the Udacity simulator's training and autonomous modes",
        description="Serve a page on 127.0.0.1 that shows the cameras, the top-down view, the track map and the telemetry "
        "live. Training mode: drive with the keyboard (arrows or WASD), the mouse or a gamepad, and record a Udacity log. "
        "Autonomous mode: a pilot drives; T takes over (an intervention) and hands back. The first tab drives, others watch.",
    )
    p.add_argument("--track", type=int, default=0, help="the track seed to start on (default 0; the page can load others)")
    p.add_argument(
        "--pilot",
        action="append",
        default=[],
        metavar="DIR",
        help="a pilot folder (a trained model, an RL run) to offer besides expert and expert-avoid; repeat for several",
    )
    p.add_argument("--record", type=Path, default=Path("cockpit_recording"), metavar="DIR", help="where the record button writes (appends)")
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1; others let the network drive)")
    p.add_argument("--port", type=int, default=8000, help="TCP port (default 8000; 0 picks a free one)")
    add_pilot_options(p, speed_help="set speed of the experts and of pilots that only steer, in mph (default 9)")
    add_world_args(p, random_obstacles=False, layouts=False)
    p.set_defaults(handler=cmd_cockpit)


def cmd_cockpit(args: argparse.Namespace) -> int:
    from drivelab.cockpit.protocol import ChooseWorld
    from drivelab.cockpit.server import CockpitServer
    from drivelab.cockpit.session import CockpitConfig, CockpitSession
    from drivelab.driving.pilots import PilotOptions

    world = ChooseWorld(
        track=args.track,
        scenario=None if args.scenario in (None, "none") else args.scenario,
        scenario_seed=args.scenario_seed,
        scenery=not args.no_scenery,
        shadows=args.shadows,
        vary_lighting=args.vary_lighting,
        vary_palette=args.vary_palette,
    )
    config = CockpitConfig(
        world=world,
        pilots=tuple(args.pilot),
        pilot=args.pilot[0] if args.pilot else "expert",
        pilot_options=PilotOptions(speed_mph=args.speed, backend=args.backend),
        record_dir=args.record,
    )
    session = CockpitSession(config)
    server = CockpitServer(session, host=args.host, port=args.port)
    server.on_listening = lambda: print(f"drivelab cockpit: open {server.url} in a browser; Ctrl-C to stop", flush=True)
    with log_to_stderr("drivelab.cockpit"):
        server.run()
    late = f", {server.stats.late_ticks} of {server.stats.ticks} ticks late" if server.stats.late_ticks else ""
    print(f"drivelab cockpit: stopped{late}; recordings in {args.record}", flush=True)
    return 0
