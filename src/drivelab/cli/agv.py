"""``drivelab agv``: obstacle behaviour — recordings with scenarios, the camera perception, the camera-only avoiding pilot."""

from __future__ import annotations

import argparse
from pathlib import Path

from drivelab.cli.agv_build import BuildConfig
from drivelab.cli.common import add_backend_args, backend_from_args, seed_range, track_range, training_fields

BUILD_DEFAULTS = BuildConfig()

_SCENARIOS_HELP = (
    "comma-separated scenario names or 'all' (lane_box, lane_cones, stopped_car, lane_blocked, road_blocked, shoulder, slow_vehicle)"
)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "agv",
        help="obstacles: record the avoiding expert, train the camera perception and the camera-only avoiding pilot",
        description="Obstacle behaviour (docs/agv.md): record the avoiding expert over obstacle scenarios, train and calibrate "
        "the camera's obstacle perception, and train the camera-only avoiding pilot (drivelab evaluate DIR --scenario all grades it).",
    )
    agv = p.add_subparsers(dest="agv_command", required=True, metavar="SUBCOMMAND")

    r = agv.add_parser("record", help="record expert-avoid over tracks × scenarios × seeds (Udacity format + obstacles.csv)")
    r.add_argument("--out", type=Path, required=True, help="recording folder (appended to)")
    r.add_argument("--tracks", type=track_range, default=track_range("0-15"), help="training tracks (< 10000; default 0-15)")
    r.add_argument("--scenarios", default="all", help=_SCENARIOS_HELP)
    r.add_argument("--seeds", type=seed_range, default=seed_range("0"), help="training scenario seeds (< 10000; default 0)")
    r.add_argument("--fps", type=float, default=10.0, help="recorded frames per simulated second (default 10)")
    r.add_argument("--noise", type=float, default=0.05, help="steering noise of the driven expert (the label stays clean)")
    r.add_argument("--speed", type=float, default=9.0, help="set speed in mph (default 9)")
    r.add_argument("--no-scenery", action="store_true", help="no trees, lamps, parked cars or walls")
    r.add_argument("--drive-seconds", type=float, default=75.0, metavar="S", help="each drive at most S simulated s (default 75)")
    r.add_argument(
        "--pilot",
        default="expert-avoid",
        metavar="PILOT",
        help="who drives (default expert-avoid); a camera pilot folder from train-pilot drives while expert-avoid labels "
        "every frame with its own steering from there (DAgger: train-pilot on both recordings learns the way out of the "
        "pilot's own mistakes); --noise then does nothing",
    )
    add_backend_args(r)
    r.set_defaults(handler=cmd_record)

    tp = agv.add_parser(
        "train-perception",
        help="collect auto-labelled frames, train the obstacle CNN, choose its threshold on validation tracks",
        description="Collect center frames labelled by the simulator on training tracks, train the obstacle perception CNN, then "
        "choose the in-path threshold on validation drives over other training tracks (never held-out ones) and store it, with "
        "the table it was chosen from, in model.json.",
    )
    tp.add_argument("--out", type=Path, required=True, help="model folder (model.safetensors + model.json)")
    tp.add_argument("--tracks", type=track_range, default=track_range("0-9"), help="training tracks (default 0-9)")
    tp.add_argument("--seeds", type=seed_range, default=seed_range("0-1"), help="scenario seeds, avoiding expert (default 0-1)")
    tp.add_argument(
        "--plain-seeds", type=seed_range, default=None, help="more seeds driven by the plain expert straight at the obstacles (e.g. 2-3)"
    )
    tp.add_argument(
        "--val-tracks", type=track_range, default=track_range("10-11"), help="validation tracks for the threshold (default 10-11)"
    )
    tp.add_argument("--val-seeds", type=seed_range, default=seed_range("0"), help="validation scenario seeds (default 0)")
    tp.add_argument("--max-false-per-km", type=float, default=0.05, help="the threshold keeps false warnings at most this (default 0.05)")
    tp.add_argument("--epochs", type=int, default=8)
    tp.add_argument(
        "--max-seconds",
        type=float,
        default=600.0,
        help="training time cap in s, 0: none (default 600); a training it stops is under-trained (the card says so)",
    )
    tp.add_argument("--every", type=int, default=6, help="keep every n-th frame (default 6)")
    tp.add_argument(
        "--no-lane",
        action="store_true",
        help="no head for the car's own lane (an obstacle-net-v1, trained as before it had one): the perception a pilot "
        "looks through in its lane needs none; the pass perception's is what holds a pass while the lane is taken",
    )
    tp.add_argument(
        "--recordings",
        nargs="+",
        type=Path,
        default=[],
        metavar="DIR",
        help="train on these recordings' center frames too, labelled by their obstacles.csv (e.g. a camera pilot's drives "
        "from drivelab agv record --pilot: obstacles seen from the poses the pilot gets into); rows on --val-tracks are left out",
    )
    tp.add_argument("--recording-every", type=int, default=3, metavar="N", help="keep every N-th row of --recordings (default 3)")
    tp.add_argument(
        "--recording-min-offset",
        type=float,
        default=0.0,
        metavar="M",
        help="keep only --recordings rows with the car at least M m from its lane center (e.g. 1: the poses after a swerve; "
        "the pilot's own approaches in the lane taught the network to see shoulder obstacles in its path); default 0: all",
    )
    tp.add_argument(
        "--bend-tracks",
        type=int,
        default=0,
        metavar="N",
        help="also drive N more training tracks (from --bend-pool) where obstacles can stand just after the tightest bends: "
        "both experts at each in-path scenario's seed with the tightest approach (the warning's late leads were there), the "
        "avoiding expert at the shoulder's and on an obstacle-free lap (the same bends with nothing in the path)",
    )
    tp.add_argument(
        "--bend-pool", type=track_range, default=track_range("100-399"), metavar="A-B", help="the tracks --bend-tracks chooses from"
    )
    tp.add_argument("--seed", type=int, default=0)
    tp.add_argument("--no-scenery", action="store_true")
    tp.add_argument(
        "--drive-seconds", type=float, default=None, metavar="S", help="each collected and validation drive at most S simulated s"
    )
    tp.set_defaults(handler=cmd_train_perception)

    c = agv.add_parser("calibrate", help="choose a perception model's threshold on validation drives of training tracks")
    c.add_argument("model", type=Path, help="a perception model folder")
    c.add_argument("--val-tracks", type=track_range, default=track_range("10-11"))
    c.add_argument("--val-seeds", type=seed_range, default=seed_range("0"))
    c.add_argument("--max-false-per-km", type=float, default=0.05)
    c.add_argument("--no-scenery", action="store_true")
    c.set_defaults(handler=cmd_calibrate)

    tr = agv.add_parser(
        "train-pilot",
        help="the camera-only avoiding pilot: PilotNet on expert-avoid recordings + a perception model for the speed",
        description="Train PilotNet (drivelab train's pipeline) on recordings from 'drivelab agv record' into OUT/steering, a "
        "second PilotNet on their lane-following rows into OUT/lane (it steers back after a pass), copy the perception model "
        "into OUT/perception, and write OUT/agv_pilot.json. Drive or grade it with drivelab evaluate OUT.",
    )
    tr.add_argument("data", nargs="+", type=Path, help="recording folders from drivelab agv record")
    tr.add_argument("--perception", type=Path, required=True, help="a perception model folder (drivelab agv train-perception)")
    tr.add_argument("--out", type=Path, required=True, help="pilot folder")
    tr.add_argument("--epochs", type=int, default=8)
    tr.add_argument("--batch", type=int, default=64)
    tr.add_argument("--lr", type=float, default=3e-4)
    tr.add_argument("--val", type=float, default=0.1, help="validation fraction")
    tr.add_argument("--seed", type=int, default=0)
    tr.add_argument("--patience", type=int, default=3)
    tr.add_argument(
        "--oversample-passing",
        type=int,
        default=3,
        metavar="K",
        help="train on the passing rows K times and every --lane-every-th other row (default 3; 0: the recordings as they are)",
    )
    tr.add_argument("--lane-every", type=int, default=4, metavar="N", help="keep every N-th row that is not passing (default 4)")
    tr.add_argument(
        "--exclude-scenarios",
        default=None,
        metavar="NAMES",
        help="comma-separated scenarios whose rows are not trained on (default with --oversample-passing > 0: slow_vehicle; one "
        "frame cannot tell a slower car from a stopped one, and the expert follows the one and passes the other, so a network "
        "trained on both half-swerves for either; the pilot tells them apart from the camera's distances over time and follows "
        "a slower car with the lane network; '' keeps every scenario)",
    )
    tr.add_argument(
        "--lane-epochs",
        type=int,
        default=3,
        metavar="N",
        help="epochs of the lane network on the rows that are not passing (default 3; 0: no lane network, the avoiding "
        "network steers throughout)",
    )
    tr.add_argument(
        "--lane-returns",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="train the lane network on the recordings' returns to the lane after a pass too (the car off its lane, the "
        "obstacle behind, its lane clear ahead; default on): without them it has only its lane's view to come back from "
        "the other lane by, and it steered outward until the safety driver took over in 14 of 140 held-out runs",
    )
    tr.add_argument("--balance", type=float, default=None, metavar="KEEP", help="keep only this fraction of near-zero-steering rows")
    tr.add_argument(
        "--flip",
        action="store_true",
        help="mirror images as drivelab train does (off by default: a mirrored right lane looks like the other lane, "
        "and the pilot then stays there after a pass)",
    )
    tr.add_argument("--workers", type=int, default=None, help="data loader processes")
    tr.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's)")
    tr.add_argument("--resume", action="store_true", help="continue an interrupted PilotNet run")
    tr.set_defaults(handler=cmd_train_pilot)

    sp = agv.add_parser(
        "set-perception",
        help="give a camera pilot another perception model (its steering networks stay as trained)",
        description="Replace PILOT/perception with a copy of PERCEPTION (e.g. retrained with --recordings of the pilot's own "
        "drives) and note its source in PILOT/agv_pilot.json; with --passing, install it as the pass perception instead, "
        "looked through from a pass until the return is over. The networks that steer are not touched.",
    )
    sp.add_argument("pilot", type=Path, help="a camera pilot folder (drivelab agv train-pilot)")
    sp.add_argument("perception", type=Path, help="a perception model folder (drivelab agv train-perception)")
    sp.add_argument(
        "--passing",
        action="store_true",
        help="install it as PILOT/pass_perception: the one in charge from a pass's start (or its hold: the card's "
        "pass_perception_from) until the return is over (one trained with --recordings --recording-min-offset on the "
        "pilot's own drives); the other stays in charge in the lane",
    )
    sp.set_defaults(handler=cmd_set_perception)

    t = agv.add_parser(
        "trace",
        help="drive a camera pilot through one scenario run and write what it read and decided, step by step (CSV)",
        description="One scenario run of a camera pilot (drivelab agv train-pilot) with a CSV row per step: the ground truth "
        "(the car's pose, the nearest obstacle in its path and in its lane) beside the pilot's readings (the in-path estimate, "
        "its own and the other lane) and decisions (the avoiding network's share, pass, hold, mirror, inward hold, creep, wait, speed "
        "cap). Prints the run's metrics. Held-out tracks and seeds are allowed: this grades nothing, it explains a run.",
    )
    t.add_argument("pilot", type=Path, help="a camera pilot folder (drivelab agv train-pilot)")
    t.add_argument("--track", type=int, required=True, help="track seed")
    t.add_argument("--scenario", required=True, help="scenario name (lane_box, lane_cones, stopped_car, lane_blocked, ...)")
    t.add_argument("--scenario-seed", type=int, default=0, help="the obstacles' placement seed (default 0)")
    t.add_argument("--out", type=Path, required=True, help="the trace, a CSV file")
    t.add_argument("--from-s", type=float, default=0.0, metavar="S", help="trace from this simulated time (default 0)")
    t.add_argument("--until-s", type=float, default=None, metavar="S", help="... until this one (default: the run's end)")
    t.add_argument("--speed", type=float, default=9.0, help="set speed in mph (default 9)")
    t.add_argument("--no-scenery", action="store_true", help="no trees, lamps, parked cars or walls")
    t.set_defaults(handler=cmd_trace)

    b = agv.add_parser(
        "build-pilot",
        help="the whole camera-pilot recipe of docs/agv.md in one resumable command (hours on 2 cores)",
        description="Record the avoiding expert, train the lane perception and the first pilot, run two DAgger rounds, train "
        "the pass perception on the pilot's own drives and install it: the nine commands of docs/agv.md, each in its own "
        "process, into OUT. OUT/build.json holds the steps done; the same command again goes on from the first step not done. "
        "The pilot is OUT/pilot_d2.",
    )
    b.add_argument("--out", type=Path, required=True, help="build folder (created; an unfinished one is continued)")
    b.add_argument("--jobs", type=int, default=2, help="recording processes side by side, by track (default 2, one per core)")
    b.add_argument("--dry-run", action="store_true", help="print the steps and their commands, run nothing")
    d = BUILD_DEFAULTS
    b.add_argument("--tracks", default=d.tracks, help=f"recording and DAgger tracks (default {d.tracks})")
    b.add_argument("--perception-tracks", default=d.perception_tracks, help=f"default {d.perception_tracks}")
    b.add_argument("--val-tracks", default=d.val_tracks, help=f"the perceptions' threshold tracks (default {d.val_tracks})")
    b.add_argument(
        "--epochs",
        type=int,
        default=None,
        metavar="N",
        help="every training at most N epochs (a quick try; default: the recipe's 6 for the perceptions, 4, 4, 3 for the "
        "pilots, 3 for their lane networks)",
    )
    b.add_argument("--drive-seconds", type=float, default=None, metavar="S", help="each recorded or collected drive at most S simulated s")
    b.add_argument(
        "--bend-tracks",
        type=int,
        default=d.perception_bend_tracks,
        metavar="N",
        help="the lane perception's --bend-tracks: obstacles after tight bends too (default %(default)s, as measured; "
        "0: the recipe before 2026-12-22)",
    )
    b.set_defaults(handler=cmd_build_pilot)


def _scenarios(text: str) -> list[str]:
    from drivelab.sim.scenario import NAMED_SCENARIOS, scenario_info

    names = list(NAMED_SCENARIOS) if text == "all" else [n.strip() for n in text.split(",") if n.strip()]
    for n in names:
        scenario_info(n)  # an unknown name lists the valid ones
    return names


def _sim_config(no_scenery: bool):  # noqa: ANN202 - imports stay lazy
    from drivelab.sim.simulator import SimConfig
    from drivelab.sim.world import WorldConfig

    return SimConfig(world=WorldConfig(scenery=not no_scenery))


def cmd_record(args: argparse.Namespace) -> int:
    from drivelab.agv.record import record_scenarios
    from drivelab.driving.pilots import PilotOptions, pilot_spec

    res = record_scenarios(
        args.out,
        args.tracks,
        _scenarios(args.scenarios),
        args.seeds,
        args.fps,
        args.noise,
        args.speed,
        sim_config=_sim_config(args.no_scenery),
        max_seconds=_positive(args.drive_seconds, "--drive-seconds"),
        pilot=pilot_spec(args.pilot, PilotOptions(speed_mph=args.speed)),
        backend=backend_from_args(args),
    )
    print(f"recorded {res['drives']} drives, {res['rows']} rows into {args.out} in {res['wall_s']:.0f} s")
    return 0


def cmd_train_perception(args: argparse.Namespace) -> int:
    from drivelab.agv import perception as P
    from drivelab.agv.record import check_training_split
    from drivelab.errors import ConfigError
    from drivelab.sim.scenario import NAMED_SCENARIOS

    if not args.max_seconds >= 0:  # before minutes of collecting (nan too)
        raise ValueError(f"--max-seconds must be >= 0 (0: no limit), got {args.max_seconds}")
    if args.epochs < 1:
        raise ValueError(f"--epochs must be >= 1, got {args.epochs}")
    seeds = list(args.seeds) + list(args.plain_seeds or [])
    check_training_split(args.tracks, seeds, "train-perception")
    check_training_split(args.val_tracks, args.val_seeds, "train-perception validation")
    if set(args.val_tracks) & set(args.tracks):
        raise ConfigError(f"--val-tracks {sorted(set(args.val_tracks) & set(args.tracks))} are also training tracks; choose others")
    if args.out.exists() and any(args.out.iterdir()):
        raise FileExistsError(f"{args.out} exists and is not empty; choose another --out")
    cfg = _sim_config(args.no_scenery)
    names = list(NAMED_SCENARIOS)
    plain = [n for n in names if n != "shoulder"]  # the plain expert's: the in-path scenarios
    if args.bend_tracks < 0:
        raise ValueError(f"--bend-tracks must be >= 0, got {args.bend_tracks}")
    bends: list[tuple[int, str, int]] = []  # in-path obstacles after tight bends, driven by both experts
    clear_bends: list[tuple[int, str, int]] = []  # the same bends with nothing in the path: the avoiding expert
    if args.bend_tracks:  # chosen before minutes of collecting, as the recordings are read
        from drivelab.agv.record import bend_drives

        skip = set(args.tracks) | set(args.val_tracks)
        chosen = bend_drives(args.bend_tracks, names, args.bend_pool, skip=skip, track_config=cfg.track)
        tracks = list(dict.fromkeys(b.track for b in chosen))
        bends = [(b.track, b.scenario, b.seed) for b in chosen if b.scenario in plain]
        # without these the network learnt that a tight bend has an obstacle after it (false warnings in bends)
        clear_bends = [(b.track, b.scenario, b.seed) for b in chosen if b.scenario not in plain] + [(t, "none", 0) for t in tracks]
        lo = min(b.approach_curvature_inv_m for b in chosen)
        print(
            f"bend tracks {', '.join(map(str, tracks))}: {len(bends)} drives at in-path obstacles per expert and "
            f"{len(clear_bends)} with none in the path, approaches bending {lo:.3f} 1/m and more"
        )
    recorded = P.Frames()
    if args.recordings:  # read them first: a bad folder fails before minutes of collecting
        xr, yr, skipped = P.from_recordings(
            args.recordings, args.recording_every, skip_tracks=args.val_tracks, min_offset_m=args.recording_min_offset
        )
        n_in = int(yr[:, 0].sum())
        print(f"{len(xr)} frames from {len(args.recordings)} recordings ({n_in} in path; {skipped} rows on validation tracks left out)")
        recorded.extend(xr, yr)
        del xr, yr  # held by `recorded` alone, freed as they are joined
    cap = None if args.drive_seconds is None else _positive(args.drive_seconds, "--drive-seconds")
    frames = P.collect(args.tracks, names, args.seeds, cfg, every=args.every, max_seconds=cap)
    if args.plain_seeds:
        P.collect(args.tracks, plain, args.plain_seeds, cfg, every=args.every, avoid=False, max_seconds=cap, into=frames)
    for avoid in (True, False) if bends else ():
        P.collect_drives(bends, cfg, every=args.every, avoid=avoid, max_seconds=cap, into=frames)
    if clear_bends:
        P.collect_drives(clear_bends, cfg, every=args.every, max_seconds=cap, into=frames)
    x, y = P.Frames.join(frames, recorded)
    net, m = P.train(x, y, epochs=args.epochs, seed=args.seed, max_seconds=args.max_seconds or None, lane=not args.no_lane)
    card = P.PerceptionCard(
        architecture=P.architecture_of(net),
        train_tracks=tuple(args.tracks),
        train_scenarios=tuple(names),
        train_seeds=tuple(seeds),
        train_bend_drives=tuple(bends + clear_bends),
        train_recordings=tuple(str(r) for r in args.recordings),
        recording_min_offset_m=args.recording_min_offset,
        samples=len(x),
        epochs=args.epochs,
        seconds=m["seconds"],
        steps=int(m["steps"]),
        steps_planned=int(m["steps_planned"]),
        val_accuracy=m["val_accuracy"],
        val_distance_mae_m=m["val_distance_mae_m"],
        val_lane_accuracy=m.get("val_lane_accuracy"),
        val_lane_distance_mae_m=m.get("val_lane_distance_mae_m"),
        val_lane_mirrored_accuracy=m.get("val_lane_mirrored_accuracy"),
    )
    threshold, info = P.calibrate(net, args.val_tracks, names, args.val_seeds, cfg, max_false_per_km=args.max_false_per_km, max_seconds=cap)
    P.save(net, P.with_calibration(card, threshold, info), args.out)
    print(
        f"trained on {len(x)} frames ({m['seconds']:.0f} s): validation accuracy {m['val_accuracy']:.3f}, distance MAE "
        f"{m['val_distance_mae_m']:.2f} m; threshold {threshold} chosen on tracks {_span(args.val_tracks)}; wrote {args.out}"
    )
    if "val_lane_accuracy" in m:
        print(
            f"the car's lane: validation accuracy {m['val_lane_accuracy']:.3f} ({m['val_lane_mirrored_accuracy']:.3f} mirrored), "
            f"distance MAE {m['val_lane_distance_mae_m']:.2f} m"
        )
    if m["steps"] < m["steps_planned"]:  # the limit stopped it
        print(
            f"warning: the training stopped at --max-seconds {args.max_seconds:g} after {m['steps']} of {m['steps_planned']} "
            f"steps ({args.epochs * m['steps'] / m['steps_planned']:.1f} of {args.epochs} epochs), its learning rate not "
            "annealed: this model is under-trained and depends on the machine's speed; --max-seconds 0 trains every epoch"
        )
    return 0


def _positive(value: float, flag: str) -> float:
    if not value > 0:
        raise ValueError(f"{flag} must be > 0, got {value}")
    return value


def _span(xs: list[int]) -> str:
    return f"{xs[0]}-{xs[-1]}" if len(xs) > 1 else str(xs[0])


def cmd_calibrate(args: argparse.Namespace) -> int:
    from drivelab.agv import perception as P
    from drivelab.errors import ConfigError
    from drivelab.sim.scenario import NAMED_SCENARIOS

    net, card = P.load(args.model)
    used = set(args.val_tracks) & set(card.train_tracks)
    if used:
        raise ConfigError(f"{args.model}: --val-tracks {sorted(used)} were used to train it; choose other training tracks")
    threshold, info = P.calibrate(
        net, args.val_tracks, list(NAMED_SCENARIOS), args.val_seeds, _sim_config(args.no_scenery), max_false_per_km=args.max_false_per_km
    )
    P.save(net, P.with_calibration(card, threshold, info), args.model)
    for r in info["table"]:
        print(
            f"threshold {r['threshold']:.2f}: missed {r['missed']}, lead min {r['lead_time_min_s'] or float('nan'):.2f} s, "
            f"{r['false_warnings_per_km']:.2f} false warnings/km"
        )
    print(f"chose {threshold} (was {card.threshold}); wrote {args.model}/model.json")
    return 0


def cmd_train_pilot(args: argparse.Namespace) -> int:
    import shutil
    from dataclasses import replace

    from drivelab.agv import perception as P
    from drivelab.agv.pilot import LANE_DIR, PERCEPTION_DIR, STEERING_DIR, write_pilot_card
    from drivelab.cloning.train import TrainConfig, train
    from drivelab.data.augment import AugmentConfig

    P.load(args.perception)  # a broken perception model fails before hours of training
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    cfg = TrainConfig(
        **training_fields(args),  # type: ignore[arg-type]
        threads=args.threads,
        augment=AugmentConfig() if args.flip else AugmentConfig(flip_prob=0.0),
    )
    if args.oversample_passing < 0:
        raise ValueError(f"--oversample-passing must be >= 0, got {args.oversample_passing}")
    if args.lane_epochs < 0:
        raise ValueError(f"--lane-epochs must be >= 0, got {args.lane_epochs}")
    given = args.exclude_scenarios
    if given is None:
        given = "slow_vehicle" if args.oversample_passing else ""
    exclude = _scenarios(given) if given else []
    if exclude and not args.oversample_passing:
        raise ValueError("--exclude-scenarios works on the split of --oversample-passing K > 0; with K = 0 leave it out")
    if args.lane_epochs and (out / LANE_DIR).exists() and not args.resume:
        raise FileExistsError(f"{out / LANE_DIR} exists: give --resume to continue it, or another --out")
    data, rests = list(args.data), []
    if args.oversample_passing or args.lane_epochs:
        from drivelab.agv.record import split_passing, split_returning

        data = [] if args.oversample_passing else data
        for i, rec in enumerate(args.data):
            passing, rest, n_pass, n_rest = split_passing(rec, out / "data" / str(i), lane_every=args.lane_every, exclude_scenarios=exclude)
            rests += [rest] if n_rest else []
            if args.lane_returns and args.lane_epochs:
                back, n_back = split_returning(rec, out / "data" / str(i), exclude_scenarios=exclude)
                rests += [back] if n_back else []
                print(f"{rec}: {n_back} rows coming back to the lane after a pass, for the lane network")
            if args.oversample_passing:
                print(f"{rec}: {n_pass} passing rows (x{args.oversample_passing}), {n_rest} others (every {args.lane_every}th)")
                data += ([rest] if n_rest else []) + ([passing] * args.oversample_passing if n_pass else [])
    if not data:
        raise ValueError(f"no rows left to train on in {', '.join(map(str, args.data))} (scenarios excluded: {exclude or 'none'})")
    if args.lane_epochs and not rests:
        print(f"no lane-following rows in {', '.join(map(str, args.data))}: no lane network; the avoiding network steers throughout")
    res = train(data, out / STEERING_DIR, cfg, resume=args.resume)
    lane = None
    if args.lane_epochs and rests:
        lane = train(rests, out / LANE_DIR, replace(cfg, epochs=args.lane_epochs), resume=args.resume)
    _install_perception(args.perception, out)
    if lane is None:
        shutil.rmtree(out / LANE_DIR, ignore_errors=True)  # a card without a lane network: no stale one beside it
    write_pilot_card(
        out,
        lane=lane is not None,
        extra={
            "data": [str(p) for p in args.data],
            "oversample_passing": args.oversample_passing,
            "lane_every": args.lane_every,
            "exclude_scenarios": exclude,
            "lane_epochs": args.lane_epochs if lane is not None else 0,
            "lane_returns": bool(args.lane_returns and lane is not None),
            "flip": args.flip,
            "perception_source": str(args.perception),
        },
    )
    lane_note = "" if lane is None else f", the lane network {lane.epochs_done} epochs (val mse {min(lane.val_mse):.5f})"
    print(
        f"trained the steering {res.epochs_done} epochs (best {res.best_epoch}, val mse {min(res.val_mse):.5f}){lane_note}; "
        f"wrote {out}/agv_pilot.json, {STEERING_DIR}/, {'lane/, ' if lane else ''}{PERCEPTION_DIR}/ — grade it with "
        f"drivelab evaluate {out} --scenario all"
    )
    return 0


def _install_perception(src: Path, pilot: Path, sub: str = "perception") -> None:
    """Copy a perception model folder into ``pilot/sub`` (the old one is replaced only once the copy is whole)."""
    import shutil

    dst, tmp, old = pilot / sub, pilot / f".{sub}.tmp", pilot / f".{sub}.old"
    for d in (tmp, old):
        shutil.rmtree(d, ignore_errors=True)
    shutil.copytree(src, tmp)
    if dst.exists() or dst.is_symlink():
        dst.rename(old)
    tmp.rename(dst)
    shutil.rmtree(old, ignore_errors=True)


def cmd_set_perception(args: argparse.Namespace) -> int:
    import json
    from dataclasses import asdict

    from drivelab._io import atomic_write_text
    from drivelab.agv import perception as P
    from drivelab.agv.pilot import PASS_PERCEPTION_DIR, PERCEPTION_DIR, PILOT_CARD, PILOT_FORMAT_VERSION, PilotCard

    card = PilotCard.read(args.pilot / PILOT_CARD)  # a clear error for a folder that is not a pilot
    _, pc = P.load(args.perception)  # ... or a perception folder that does not load
    if args.passing:
        key, sub, current = "pass_perception", PASS_PERCEPTION_DIR, card.pass_perception
    else:
        key, sub, current = "perception", PERCEPTION_DIR, card.perception
    if current not in (None, sub):
        raise ValueError(f"{args.pilot / PILOT_CARD}: its {key} is in {current!r}, not {sub!r}")
    _install_perception(args.perception, args.pilot, sub)
    raw = {**card.raw, f"{key}_source": str(args.perception)}
    if args.passing:
        # the card is rewritten as this version reads it: an older card's settings keep their measured meaning
        raw.update(format_version=PILOT_FORMAT_VERSION, pass_perception=sub, arbitration=asdict(card.arbitration), speed=asdict(card.speed))
    atomic_write_text(args.pilot / PILOT_CARD, json.dumps(raw, indent=2))
    what = "the pass perception" if args.passing else "perception"
    print(f"{args.pilot}: {what} from {args.perception} (threshold {pc.threshold}, {pc.samples} training frames)")
    if args.passing and P.ARCHITECTURES[pc.architecture] == 4 and card.arbitration.lane_wait_m == 0:
        print(
            f"note: it reads the car's own lane, but {args.pilot / PILOT_CARD} has arbitration.lane_wait_m 0 (a card from before "
            "version 7 keeps what it was measured with); set it (default 4.5) to hold a pass while that lane reads taken"
        )
    return 0


def cmd_trace(args: argparse.Namespace) -> int:
    import math

    from drivelab.agv.pilot import CameraAvoidingPilot
    from drivelab.agv.trace import PilotTracePart
    from drivelab.driving.scenario_metrics import run_scenario
    from drivelab.sim.scenario import check_scenario_seeds
    from drivelab.sim.simulator import Simulator
    from drivelab.types import MPH_TO_MPS

    if len(_scenarios(args.scenario)) != 1:  # an unknown name lists the valid ones; all is seven
        raise ValueError(f"--scenario takes one scenario name, got {args.scenario!r}")
    check_scenario_seeds([args.scenario_seed])
    until = math.inf if args.until_s is None else args.until_s
    if until < args.from_s:
        raise ValueError(f"--until-s ({until}) must not be before --from-s ({args.from_s})")
    pilot = CameraAvoidingPilot.load(args.pilot, speed_mph=args.speed)
    trace = PilotTracePart(pilot, args.out, args.from_s, until)
    sim = Simulator(args.track, _sim_config(args.no_scenery))
    run, _ = run_scenario(sim, pilot, args.scenario, args.scenario_seed, args.speed * MPH_TO_MPS, parts=[trace])
    backs = ", ".join("never" if math.isinf(r.time_s) else f"{r.time_s:.1f} s" for r in run.returns) or "no pass"
    clear = f"clearance {run.min_clearance_m:.2f} m" if math.isfinite(run.min_clearance_m) else "nothing passed beside"
    print(
        f"{args.pilot} on track {args.track}, {args.scenario} seed {args.scenario_seed}: route {run.route_completion_pct:.1f} %, "
        f"driving score {run.driving_score:.1f}, collisions {sum(run.collisions.values())}, "
        f"back in the lane after passing: {backs}; {clear}"
    )
    print(f"wrote {len(trace.rows)} steps to {args.out}")
    return 0


def cmd_build_pilot(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from drivelab.cli.agv_build import build

    if args.jobs < 1:
        raise ValueError(f"--jobs must be >= 1, got {args.jobs}")
    cfg = BuildConfig(
        tracks=args.tracks,
        perception_tracks=args.perception_tracks,
        val_tracks=args.val_tracks,
        drive_seconds=args.drive_seconds,
        perception_bend_tracks=args.bend_tracks,
    )
    if args.epochs is not None:
        n = args.epochs
        cfg = replace(
            cfg,
            perception_epochs=min(n, cfg.perception_epochs),
            pilot_epochs=tuple(min(n, e) for e in cfg.pilot_epochs),
            lane_epochs=min(n, cfg.lane_epochs),
        )
    build(args.out, cfg, jobs=args.jobs, dry_run=args.dry_run)
    return 0
