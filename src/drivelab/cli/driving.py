"""``drivelab drive`` and ``drivelab evaluate``: any pilot on the embedded simulator, graded side by side."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from drivelab.cli.common import (
    add_backend_args,
    add_pilot_options,
    add_world_args,
    backend_from_args,
    seed_range,
    sim_config_from_args,
    track_range,
)
from drivelab.sim.route import TASKS as ROUTE_TASKS

#: the navigation benchmark's tasks (drivelab.driving.navigation.TASKS, which evaluate_routes checks), without importing it
NAV_TASKS = (*ROUTE_TASKS, "obstacles")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "drive",
        help="drive a lap of a track (the expert, a model or an RL run) and print how it went",
        description="drive a lap of a track (the expert, a model or an RL run) and print how it went",
    )
    p.add_argument("pilot", nargs="?", default=None, help="'expert' (default) or a pilot folder: a trained model, an RL run")
    p.add_argument("--driver", choices=("expert", "model"), default=None, help=argparse.SUPPRESS)  # the 0.1 spelling, still accepted
    p.add_argument("--track", type=int, default=0, help="track seed (0-9999 training, >= 10000 held out)")
    p.add_argument("--laps", type=int, default=1)
    p.add_argument("--speed", type=float, default=None, help="set speed in mph (expert default 20, others 9)")
    p.add_argument("--backend", choices=("auto", "onnx", "torch"), default="auto", help="inference engine of model pilots")
    p.add_argument("--noise", type=float, default=0.0, help="expert steering noise std (steering units)")
    p.add_argument("--video", type=Path, default=None, help="write an MP4 of the cameras, a top-down map and telemetry")
    p.add_argument("--json", type=Path, default=None, help="write the summary as JSON")
    p.add_argument("--max-seconds", type=float, default=None, help="stop after this much simulated time")
    p.add_argument("--seed", type=int, default=0, help="seed of the expert's noise")
    p.add_argument("--town", type=int, default=None, help="drive a route through the town of this seed instead of a loop")
    p.add_argument("--route", type=int, default=0, help="with --town: the route seed (0-9999 training, >= 10000 held out)")
    p.add_argument("--task", choices=ROUTE_TASKS, default="navigation", help="with --town: the kind of route (default navigation)")
    add_world_args(p)
    p.set_defaults(handler=cmd_drive)

    p = sub.add_parser(
        "evaluate",
        help="closed-loop evaluation with NVIDIA's autonomy metric: pilots side by side",
        description="Closed-loop evaluation with NVIDIA's autonomy metric. Each PILOT is 'expert' or a folder "
        "(a trained model, an RL run); all drive the same tracks, world and scenario under the same "
        "intervention rule (> 1 m from the lane center, off road, collision, or stalled: under 1 m of progress "
        "in 10 s with nothing in the way; 6 s each).",
    )
    p.add_argument("pilots", nargs="+", metavar="PILOT", help="'expert' or pilot folders")
    p.add_argument("--tracks", type=track_range, default=track_range("10000-10019"), help="track seeds (default 10000-10019, held out)")
    p.add_argument("--laps", type=int, default=1)
    add_pilot_options(p)
    p.add_argument("--json", type=Path, default=None)
    p.add_argument("--plots", type=Path, default=None, help="folder for per-track trajectory plots and summary.png")
    p.add_argument("--no-expert", action="store_true", help="no expert reference row unless 'expert' is named")
    add_backend_args(p)
    p.add_argument("--max-seconds", type=float, default=None, help="stop each drive after this much simulated time")
    p.add_argument(
        "--scenario-seeds",
        type=seed_range,
        default=None,
        metavar="A-B",
        help="with --scenario: the scenario seeds, each driven on every track (default 10000-10004, held out)",
    )
    p.add_argument("--agv-json", type=Path, default=None, help="with --scenario: write the obstacle figures of every run as JSON")
    g = p.add_argument_group("navigation benchmark (CARLA CoRL2017-style routes through towns)")
    g.add_argument("--towns", type=seed_range, default=None, metavar="A-B", help="drive routes through these towns instead of loops")
    g.add_argument(
        "--routes", type=seed_range, default=None, metavar="A-B", help="with --towns: route seeds, per task and town (default 10000-10004)"
    )
    g.add_argument(
        "--tasks",
        type=_task_list,
        default=None,
        metavar="T,..",
        help=f"with --towns: tasks among {', '.join(NAV_TASKS)} (default all; obstacles: a navigation route with a named scenario)",
    )
    add_world_args(p)
    p.set_defaults(handler=cmd_evaluate)


def _task_list(text: str) -> list[str]:
    tasks = [t.strip() for t in text.split(",") if t.strip()]
    for t in tasks:
        if t not in NAV_TASKS:
            raise argparse.ArgumentTypeError(f"unknown task {t!r}; the tasks are {', '.join(NAV_TASKS)}")
    return tasks


def cmd_drive(args: argparse.Namespace) -> int:
    from drivelab.driving import ExpertLabelPart, ExpertPilot, PilotOptions, VideoPart, drive, pilot_spec
    from drivelab.sim.expert import ExpertConfig
    from drivelab.sim.simulator import Simulator

    which = args.pilot or "expert"
    if args.driver == "model" and not args.pilot:
        print("drivelab drive: --driver model needs a MODEL folder", file=sys.stderr)
        return 2
    if args.driver == "expert":
        which = "expert"
    cfg = sim_config_from_args(args)
    if args.town is not None:
        from drivelab.sim.route import sample_route
        from drivelab.sim.simulator import load_world

        route = sample_route(load_world(args.town, cfg.town, cfg.world).town, args.route, args.task)
        sim = Simulator(args.town, cfg, route=route)
    else:
        sim = Simulator(args.track, cfg)
    if which == "expert":
        pilot = ExpertPilot(ExpertConfig(speed_mph=args.speed or 20.0, noise_std=args.noise), seed=args.seed)
    else:
        pilot = pilot_spec(which, PilotOptions(speed_mph=args.speed or 9.0, backend=args.backend)).build()
    if args.video and args.scenario:  # an obstacle scenario: the video shows the warning fields and state
        from drivelab.driving.warning import WarningPart

        warning = WarningPart()
        parts = [ExpertLabelPart(), warning, VideoPart(args.video, warning=warning)]
    else:
        parts = [ExpertLabelPart(), VideoPart(args.video)] if args.video else []
    result = drive(sim, pilot, laps=args.laps, max_seconds=args.max_seconds, parts=parts)
    if sim.planned_route is not None:
        outcome = "reached the goal" if result.goal_reached else f"did not reach the goal ({100 * result.route_completion:.1f} % of it)"
        print(
            f"town {args.town} route {args.route} ({args.task}, {result.route_length_m:.0f} m), {result.pilot}: {outcome} in "
            f"{result.elapsed_s:.1f} s, {result.interventions} interventions, {result.wrong_turns} wrong turns"
        )
    else:
        laps = ", ".join(f"{t:.1f} s" for t in result.lap_times_s) or "none completed"
        print(f"track {result.track} ({sim.track.length_m:.0f} m), {result.pilot}: lap times {laps}")
    print(
        f"  mean |d| {result.mean_abs_offset_m:.3f} m, max |d| {result.max_abs_offset_m:.3f} m, "
        f"mean speed {result.mean_speed_mph:.1f} mph, off-road steps {result.off_road_steps}, collision steps {result.collision_steps}"
    )
    if args.video:
        print(f"  video: {args.video} ({parts[-1].writer.frames} frames)")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result.summary(), indent=2))
    return 0


def cmd_evaluate(args: argparse.Namespace) -> int:
    from drivelab.driving import PilotOptions, evaluate, pilot_spec, plot_summary, plot_trajectory, table, write_json

    options = PilotOptions(speed_mph=args.speed, backend=args.backend)
    names = list(args.pilots)
    # with obstacles on the road the reference expert is the one that avoids them
    obstacles = args.scenario is not None or args.obstacles or (args.towns is not None and "obstacles" in (args.tasks or NAV_TASKS))
    reference = "expert-avoid" if obstacles else "expert"
    if reference not in names and not args.no_expert:
        names.append(reference)
    specs = [pilot_spec(n, options) for n in names]
    cfg = sim_config_from_args(args)
    if args.towns is not None:
        if args.scenario is not None or args.laps != 1 or args.obstacles:
            print("drivelab evaluate: --towns drives each route once to its goal; drop --scenario, --laps and --obstacles", file=sys.stderr)
            return 2
        return _evaluate_routes(args, specs, cfg)
    if args.routes is not None or args.tasks is not None:
        print("drivelab evaluate: --routes and --tasks need --towns A-B", file=sys.stderr)
        return 2
    if args.scenario is not None:
        if args.laps != 1 or args.obstacles:
            print(
                "drivelab evaluate: --scenario drives each route once, with its own obstacles; drop --laps and --obstacles", file=sys.stderr
            )
            return 2
        return _evaluate_scenarios(args, specs, cfg)
    if args.scenario_seeds is not None:
        print("drivelab evaluate: --scenario-seeds needs --scenario NAME", file=sys.stderr)
        return 2
    evals = evaluate(specs, args.tracks, args.laps, sim_config=cfg, max_seconds=args.max_seconds, backend=backend_from_args(args))
    print(table(evals))
    if args.json:
        write_json(evals, args.json, cfg)
    if args.plots:
        args.plots.mkdir(parents=True, exist_ok=True)
        for i in range(len(args.tracks)):
            runs = [e.results[i] for e in evals]
            plot_trajectory(runs, args.plots / f"trajectory_track{runs[0].track}.png", cfg)
        plot_summary(evals, args.plots / "summary.png")
        print(f"plots: {args.plots}/summary.png and {len(args.tracks)} trajectory plots")
    return 0


def _evaluate_routes(args: argparse.Namespace, specs: list, cfg: object) -> int:
    from drivelab._io import atomic_write_text
    from drivelab.driving.navigation import evaluate_routes, navigation_table, plot_routes

    routes = args.routes if args.routes is not None else list(range(10000, 10005))
    tasks = args.tasks or list(NAV_TASKS)
    evals = evaluate_routes(specs, args.towns, routes, tasks, cfg, max_seconds=args.max_seconds, backend=backend_from_args(args))  # type: ignore[arg-type]
    print(f"{len(args.towns)} towns x {len(tasks)} tasks x {len(routes)} routes; success = the goal reached with no intervention")
    print(navigation_table(evals))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        doc = {"towns": list(args.towns), "routes": list(routes), "pilots": [e.to_json() for e in evals]}
        atomic_write_text(args.json, json.dumps(doc, indent=2))
    if args.plots:
        args.plots.mkdir(parents=True, exist_ok=True)
        plot_routes(evals, args.plots / "routes.png", cfg)  # type: ignore[arg-type]
        print(f"plots: {args.plots}/routes.png")
    return 0


def _evaluate_scenarios(args: argparse.Namespace, specs: list, cfg: object) -> int:
    from dataclasses import replace

    from drivelab.driving import plot_summary, table, write_json
    from drivelab.driving.scenario_metrics import SCENARIO_RULE
    from drivelab.driving.scenario_report import agv_table, evaluate_scenarios, write_agv_json
    from drivelab.sim.scenario import NAMED_SCENARIOS, ScenarioConfig, scenario_info

    names = list(NAMED_SCENARIOS) if args.scenario == "all" else [args.scenario]
    for n in names:
        scenario_info(n)  # unknown names list the valid ones
    seeds = args.scenario_seeds if args.scenario_seeds is not None else list(range(10000, 10005))
    cfg = replace(cfg, scenario=ScenarioConfig())  # type: ignore[type-var]  # each run sets its own scenario
    evals = evaluate_scenarios(specs, args.tracks, names, seeds, cfg, max_seconds=args.max_seconds, backend=backend_from_args(args))
    plain = [e.evaluation(SCENARIO_RULE) for e in evals]
    print(f"{len(args.tracks)} tracks x {len(names)} scenario(s) x {len(seeds)} seeds; the safety driver intervenes off the road only")
    print(table(plain))
    print()
    print(agv_table(evals))
    if args.json:
        write_json(plain, args.json, cfg)  # type: ignore[arg-type]
    if args.agv_json:
        write_agv_json(evals, args.agv_json)
    if args.plots:
        args.plots.mkdir(parents=True, exist_ok=True)
        plot_summary(plain, args.plots / "summary.png")
    return 0
