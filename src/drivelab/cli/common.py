"""Argument helpers shared by the stage modules of the command line."""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from drivelab.driving.backends import Backend
    from drivelab.sim.simulator import SimConfig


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


def seed_range(text: str) -> list[int]:
    """Scenario seeds, as track seeds: '10000-10004' or '1,2,5-7' (0-9999 training, >= 10000 held out)."""
    try:
        return track_range(text)
    except argparse.ArgumentTypeError:
        raise argparse.ArgumentTypeError(
            f"expected scenario seeds (integers >= 0; 0-9999 training, >= 10000 held out) like '3', '10000-10004' or '1,2,5-7', "
            f"got {text!r}"
        ) from None


#: the PilotNet training options that ``drivelab train`` and ``drivelab agv train-pilot`` share (TrainConfig fields)
TRAINING_ARGS = ("epochs", "batch", "lr", "val", "seed", "patience", "balance", "workers")


def add_backend_args(p: argparse.ArgumentParser, what: str = "drives") -> None:
    """``--jobs N`` (local processes) and ``--ray [ADDRESS]`` (a Ray cluster, or a local Ray instance)."""
    g = p.add_mutually_exclusive_group()
    g.add_argument("--jobs", type=int, default=1, help=f"run the {what} in this many local processes (default 1: in this one)")
    g.add_argument(
        "--ray",
        nargs="?",
        const=True,
        default=None,
        metavar="ADDRESS",
        help=f"run the {what} as Ray tasks: on the cluster at ADDRESS (ray start --head prints it), or without one on a local "
        "Ray instance; needs pip install -e '.[ray]' (docs/scale.md)",
    )


def backend_from_args(args: argparse.Namespace) -> Backend:
    """The episode backend of :func:`add_backend_args`' flags."""
    from drivelab.driving.backends import backend_for

    return backend_for(args.jobs, args.ray)


def training_fields(args: argparse.Namespace) -> dict[str, object]:
    """The shared :class:`~drivelab.cloning.train.TrainConfig` fields from the parsed options."""
    return {name: getattr(args, name) for name in TRAINING_ARGS}


def add_world_args(p: argparse.ArgumentParser, random_obstacles: bool = True, layouts: bool = True) -> None:
    """The world's options; ``random_obstacles``, ``layouts``: also --obstacles N and --layout (commands that take any world)."""
    g = p.add_argument_group("world and scenario")
    g.add_argument("--no-scenery", action="store_true", help="no trees, lamps, parked cars or walls")
    if random_obstacles:
        g.add_argument("--obstacles", type=int, default=0, help="cones, boxes and stopped cars at random places in the lane (default 0)")
    g.add_argument("--scenario-seed", type=int, default=0, help="seed of the obstacles' placement (with the track seed)")
    g.add_argument(
        "--scenario",
        default=None,
        metavar="NAME",
        help="a named obstacle scenario (lane_box, lane_cones, stopped_car, lane_blocked, road_blocked, shoulder, slow_vehicle; "
        "evaluate also takes 'all')",
    )
    g.add_argument("--shadows", action="store_true", help="objects cast long shadows across the road")
    g.add_argument("--vary-lighting", action="store_true", help="seeded random brightness and sun direction")
    g.add_argument("--vary-palette", action="store_true", help="seeded random road, grass and sky colours")
    if layouts:
        g.add_argument("--layout", choices=("two_way", "single"), default="two_way", help="two-way road (default) or one wide lane")


def sim_config_from_args(args: argparse.Namespace) -> SimConfig:
    from drivelab.sim.scenario import ScenarioConfig
    from drivelab.sim.simulator import SimConfig
    from drivelab.sim.track import TrackConfig
    from drivelab.sim.world import WorldConfig

    track = TrackConfig(layout=args.layout, lane_width_m=7.4 if args.layout == "single" else 3.7)
    world = WorldConfig(scenery=not args.no_scenery, shadows=args.shadows, vary_lighting=args.vary_lighting, vary_palette=args.vary_palette)
    name = getattr(args, "scenario", None)
    if name == "all" and getattr(args, "command", None) != "evaluate":
        from drivelab.errors import ConfigError

        raise ConfigError("--scenario all is for evaluate (every scenario in turn); name one scenario here")
    if name is not None and name != "all":
        scenario = ScenarioConfig(name, seed=args.scenario_seed)
    elif args.obstacles:
        scenario = ScenarioConfig("random", seed=args.scenario_seed, obstacles=args.obstacles)
    else:
        scenario = ScenarioConfig()
    return SimConfig(track=track, world=world, scenario=scenario)


def add_pilot_options(p: argparse.ArgumentParser, speed_help: str = "set speed in mph (default 9, as drive.py)") -> None:
    p.add_argument("--speed", type=float, default=9.0, help=speed_help)
    p.add_argument("--backend", choices=("auto", "onnx", "torch"), default="auto", help="inference engine of model pilots")


class _Stderr(logging.StreamHandler):
    """Writes to whatever sys.stderr is when a record comes (servers log from their own threads)."""

    @property
    def stream(self):  # noqa: ANN201
        return sys.stderr

    @stream.setter
    def stream(self, value: object) -> None:
        pass


@contextmanager
def log_to_stderr(logger_name: str) -> Iterator[None]:
    """A server's one-line reports on stderr while the command runs (and only then: main may run in-process)."""
    logger = logging.getLogger(logger_name)
    handler = _Stderr()
    handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(message)s", "%H:%M:%S"))
    level = logger.level
    logger.addHandler(handler)
    logger.setLevel(logging.INFO)
    try:
        yield
    finally:
        logger.removeHandler(handler)
        logger.setLevel(level)
