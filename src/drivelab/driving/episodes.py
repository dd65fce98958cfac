"""The episode engine: every drive in drivelab is an :class:`Episode`, and a run maps a list of them over a backend.

An episode is a pilot, a track, a scenario with its seed, the world options and the parts —
all recipes (small, picklable), so an episode runs the same wherever it lands: in this process,
in a local process pool (``--jobs N``) or on a Ray cluster (:mod:`drivelab.driving.backends`).
Where it runs, an :class:`EpisodeRunner` builds what the recipes describe, keeping the last
simulator and every pilot it built (a model loads once per worker, a track's world is built
once for the episodes that follow on it), and returns an :class:`EpisodeResult`.

A drive depends only on its episode: the simulator is reset for every drive and the pilot too,
so a seeded run gives the same results on every backend, in any order (tested).
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

from drivelab.driving.interventions import InterventionRule
from drivelab.driving.loop import DriveResult, Part, drive
from drivelab.driving.scenario_metrics import ScenarioRun, run_scenario
from drivelab.driving.warning import ObstacleEstimator, WarningConfig
from drivelab.sim.route import sample_route, scenario_on_route
from drivelab.sim.scenario import ScenarioConfig
from drivelab.sim.simulator import SimConfig, Simulator, load_world
from drivelab.sim.track import Track
from drivelab.types import MPH_TO_MPS, Pilot


class PilotRecipe(Protocol):
    """What an episode's pilot is: anything picklable that builds one (:class:`~drivelab.driving.pilots.PilotSpec`).

    A runner keeps the pilots it built for the next episodes, but those of a recipe whose ``kept`` is False (cheap to
    build, one per episode: :class:`~drivelab.driving.pilots.ExpertSpec`)."""

    def build(self) -> Pilot: ...


class BuiltPilot:
    """A pilot object as a recipe: episodes in this process may drive an object a caller built (a cockpit's, a test's)."""

    def __init__(self, pilot: Pilot) -> None:
        self.pilot = pilot
        self.cache_key = ("object", id(pilot))  # alive as long as this recipe, which holds it
        self.label = pilot.name

    def build(self) -> Pilot:
        return self.pilot

    def __reduce__(self) -> Any:
        raise TypeError(f"pilot {self.label!r} is an object of this process: drive it in-process, or give its folder's recipe")


class EstimatorRecipe(Protocol):
    """A picklable recipe of the warning's obstacle estimator (the camera perception of ``drivelab.agv``)."""

    def build(self) -> ObstacleEstimator: ...


@dataclass(frozen=True)
class EpisodeContext:
    """Where an episode runs: a scratch folder of its own (made when a part first asks for it), and whether outputs must
    travel (a Ray worker's do)."""

    index: int
    portable: bool
    scratch: Callable[[], Path] = field(repr=False, compare=False)  #: the runner's scratch folder, made on first use

    @property
    def workdir(self) -> Path:
        return self.scratch() / f"episode_{self.index:06d}"


class PartRecipe(Protocol):
    """A drive-loop part as a recipe: built where the episode runs, its output collected after the drive.

    ``collect`` returns what comes back to the caller (with ``context.portable``, bytes rather than paths: the caller's
    files are not where the episode ran)."""

    def build(self, context: EpisodeContext) -> Part: ...

    def collect(self, part: Part, context: EpisodeContext) -> Any: ...


@dataclass(frozen=True)
class Episode:
    """One drive. Without ``scenario`` it drives ``laps`` laps (or ``max_seconds``) under ``rule``; with a named
    ``scenario`` it drives that scenario's route with ``scenario_seed`` under the scenario rule, warned by the
    ``estimator`` (ground truth when None), and is scored by the scenario metrics. With a ``route`` seed, ``track``
    is a town's seed and the drive goes from the route's start to its goal (a route of ``task``: see
    :func:`drivelab.sim.route.sample_route`) under ``rule``; a named ``scenario`` then stands along the route
    (:func:`drivelab.sim.route.scenario_on_route`)."""

    pilot: PilotRecipe
    track: int
    name: str = ""  #: the pilot's name in tables (default: the recipe's label)
    sim_config: SimConfig | None = None
    laps: int | None = 1
    max_seconds: float | None = None
    rule: InterventionRule | None = None
    scenario: str | None = None
    scenario_seed: int = 0
    speed_mph: float | None = None  #: the set speed a scenario's time limit is made for (default: the pilot's option)
    estimator: EstimatorRecipe | None = None
    warning: WarningConfig | None = None
    parts: tuple[PartRecipe, ...] = ()
    obstacles: ScenarioConfig | None = None  #: a drive without ``scenario``: these obstacles (replacing the world's), unscored
    geometry: Track | None = field(default=None, compare=False)  #: a road of its own instead of the seed's (a circle in tests)
    route: int | None = None  #: a route seed in town ``track`` (None: a loop)
    task: str = "navigation"  #: the kind of route (straight, one_turn, navigation)

    def __post_init__(self) -> None:
        if self.scenario is not None and self.obstacles is not None:
            raise ValueError("an episode drives a scored scenario or plain obstacles, not both")
        if self.route is not None and self.geometry is not None:
            raise ValueError("a route episode drives its route through its town, not on a road of its own")

    @property
    def label(self) -> str:
        return self.name or getattr(self.pilot, "label", type(self.pilot).__name__)


@dataclass
class EpisodeResult:
    """What one episode gave: the drive, the scenario figures (scenario episodes), each part's output, and where and
    how long it ran (``worker``: host:pid, for the record only — no figure depends on it)."""

    index: int
    drive: DriveResult
    scenario: ScenarioRun | None = None
    outputs: tuple[Any, ...] = ()
    wall_s: float = 0.0
    worker: str = field(default="", compare=False)


def set_speed_mps(episode: Episode) -> float:
    mph = episode.speed_mph
    if mph is None:
        options = getattr(episode.pilot, "options", None)
        mph = getattr(options, "speed_mph", 9.0)
    return float(mph) * MPH_TO_MPS


class EpisodeRunner:
    """Runs episodes in one process, keeping the last simulator and every pilot it built for the next episodes."""

    def __init__(self, scratch: str | os.PathLike[str] | None = None, portable: bool = False) -> None:
        self.scratch = Path(scratch) if scratch is not None else None
        self.portable = portable
        self._made_scratch = False
        self._sim: Simulator | None = None
        self._sim_key: tuple[int, SimConfig | None, int] | None = None
        self._pilots: dict[Any, Pilot] = {}
        self._estimators: dict[Any, ObstacleEstimator] = {}

    def simulator(self, track: int, sim_config: SimConfig | None, geometry: Track | None = None) -> Simulator:
        key = (track, sim_config, id(geometry))
        if self._sim is None or self._sim_key != key:
            self._sim, self._sim_key = Simulator(track, sim_config, track=geometry), key
        return self._sim

    def route_simulator(self, town: int, route_seed: int, task: str, sim_config: SimConfig | None) -> Simulator:
        """The simulator of a town, driving the route of ``route_seed`` (one simulator per town, its route switched)."""
        config = sim_config or SimConfig()
        route = sample_route(load_world(town, config.town, config.world).town, route_seed, task)  # type: ignore[arg-type]
        key = ("town", town, sim_config)
        if self._sim is None or self._sim_key != key:
            self._sim, self._sim_key = Simulator(town, sim_config, route=route), key
        else:
            self._sim.set_route(route)
        return self._sim

    def pilot(self, recipe: PilotRecipe) -> Pilot:
        if not getattr(recipe, "kept", True):  # cheap to build and one per episode (a seeded expert): not kept
            return recipe.build()
        key = pilot_key(recipe)
        if key is None:
            return recipe.build()
        if key not in self._pilots:
            self._pilots[key] = recipe.build()
        return self._pilots[key]

    def estimator(self, recipe: EstimatorRecipe) -> ObstacleEstimator:
        """The warning's estimator of ``recipe``, built once (the warning resets it at the start of every drive)."""
        key = ("estimator", pilot_key(recipe))
        if key[1] is None:
            return recipe.build()
        if key not in self._estimators:
            self._estimators[key] = recipe.build()
        return self._estimators[key]

    def run(self, episode: Episode, index: int = 0, progress: bool = False) -> EpisodeResult:
        wall = time.perf_counter()
        if episode.route is not None:
            sim = self.route_simulator(episode.track, episode.route, episode.task, episode.sim_config)
        else:
            sim = self.simulator(episode.track, episode.sim_config, episode.geometry)
        pilot = self.pilot(episode.pilot)
        pilot.name = episode.label
        context = EpisodeContext(index, self.portable, self._scratch_dir)
        parts = [r.build(context) for r in episode.parts]
        scenario_run = None
        if episode.route is not None:
            assert sim.route is not None and sim.world.town is not None
            obstacles = episode.obstacles if episode.obstacles is not None else sim.config.scenario
            if episode.scenario is not None:  # a named scenario along the route
                obstacles = scenario_on_route(sim.route, sim.world.town, episode.scenario, episode.scenario_seed)
            result = drive(
                sim, pilot, max_seconds=episode.max_seconds, parts=parts, intervention=episode.rule, progress=progress, scenario=obstacles
            )
        elif episode.scenario is None:
            result = drive(
                sim,
                pilot,
                laps=episode.laps,
                max_seconds=episode.max_seconds,
                parts=parts,
                intervention=episode.rule,
                progress=progress,
                # no obstacles given: the world's own (a reused simulator keeps the last episode's otherwise)
                scenario=episode.obstacles if episode.obstacles is not None else sim.config.scenario,
            )
        else:
            estimator = self.estimator(episode.estimator) if episode.estimator is not None else None
            scenario_run, result = run_scenario(
                sim,
                pilot,
                episode.scenario,
                episode.scenario_seed,
                set_speed_mps(episode),
                estimator,
                episode.warning,
                parts=parts,
                progress=progress,
                max_seconds=episode.max_seconds,
            )
        outputs = tuple(r.collect(p, context) for r, p in zip(episode.parts, parts, strict=True))
        return EpisodeResult(index, result, scenario_run, outputs, time.perf_counter() - wall, f"{os.uname().nodename}:{os.getpid()}")

    def _scratch_dir(self) -> Path:
        if self.scratch is None:
            import tempfile

            self.scratch = Path(tempfile.mkdtemp(prefix="drivelab-episodes-"))
            self._made_scratch = True
        return self.scratch

    def close(self) -> None:
        """Remove the scratch folder this runner made (a caller's stays)."""
        if self._made_scratch and self.scratch is not None:
            import shutil

            shutil.rmtree(self.scratch, ignore_errors=True)
            self.scratch, self._made_scratch = None, False


def pilot_key(recipe: PilotRecipe) -> Any:
    """What identifies a built pilot: its ``cache_key``, or the recipe itself where it is hashable (a frozen dataclass);
    None: not to be kept (an unhashable recipe has no identity that outlives it)."""
    key = getattr(recipe, "cache_key", None)
    if key is not None:
        return key
    try:
        hash(recipe)
        return recipe
    except TypeError:
        return None


def track_major(episodes: Sequence[Episode]) -> list[int]:
    """An order of the episodes that keeps each track's (and world's) episodes together, so a runner builds each
    simulator once; stable, in order of first appearance."""
    first: dict[tuple[int, SimConfig | None, bool], int] = {}
    for i, e in enumerate(episodes):
        first.setdefault((e.track, e.sim_config, e.route is not None), i)
    return sorted(
        range(len(episodes)), key=lambda i: (first[(episodes[i].track, episodes[i].sim_config, episodes[i].route is not None)], i)
    )
