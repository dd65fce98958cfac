"""Pilots the evaluator knows, by name or folder: the expert, and every kind registered as a plugin.

``pilot_spec("expert")`` or ``pilot_spec("runs/model")`` gives a :class:`PilotSpec`, a small
picklable recipe (so drives can run in worker processes) whose ``build()`` makes the pilot.
Folder kinds — a cloned PilotNet, an RL run — register through the ``drivelab.pilots`` entry
point group (see ``pyproject.toml``), each as a :class:`PilotKind` that recognises its folders;
so this stage never imports the learning stages above it, and other packages can add kinds.
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from importlib.metadata import entry_points
from pathlib import Path
from typing import ClassVar

from drivelab import _validate as v
from drivelab.errors import FileFormatError, MissingFileError, UnknownNameError
from drivelab.sim.avoidance import AvoidanceConfig, AvoidingDriver
from drivelab.sim.expert import ExpertConfig, ExpertDriver
from drivelab.types import Controls, Observation, Pilot

ENTRY_POINT_GROUP = "drivelab.pilots"


class ExpertPilot:
    """The ground-truth expert; ``last_label`` is its clean command (the recording label, without steering noise)."""

    cameras: tuple[str, ...] = ()

    def __init__(self, config: ExpertConfig | None = None, seed: int = 0, name: str = "expert") -> None:
        self.config, self.seed, self.name = config or ExpertConfig(), seed, name
        self.driver: ExpertDriver | None = None
        self.last_label: Controls | None = None

    def reset(self) -> None:
        self.driver = None  # rebuilt for the track of the first observation, with a fresh noise generator
        self.last_label = None

    def act(self, observation: Observation) -> Controls:
        gt = observation.require_ground_truth("the expert")
        if self.driver is None or self.driver.track is not observation.track:
            self.driver = ExpertDriver(observation.track, self.config, self.seed, vehicle=observation.vehicle, dt_s=observation.dt_s)  # type: ignore[arg-type]
        executed, self.last_label = self.driver.act(gt)
        return executed


class AvoidingExpertPilot(ExpertPilot):
    """The expert that knows the obstacles (ground truth): passes them with clearance and comes back, stops before a
    blocked road, follows a slower car (:class:`~drivelab.sim.avoidance.AvoidingDriver`). Without obstacles it drives
    exactly as ``expert``."""

    def __init__(
        self, config: ExpertConfig | None = None, seed: int = 0, name: str = "expert-avoid", avoidance: AvoidanceConfig | None = None
    ) -> None:
        super().__init__(config, seed, name)
        self.avoidance = avoidance or AvoidanceConfig()
        self.driver: AvoidingDriver | None = None  # type: ignore[assignment]

    def act(self, observation: Observation) -> Controls:
        gt = observation.require_ground_truth("the avoiding expert")
        if self.driver is None or self.driver.track is not observation.track:
            self.driver = AvoidingDriver(
                observation.track,
                self.config,
                self.seed,
                vehicle=observation.vehicle,
                dt_s=observation.dt_s,
                avoidance=self.avoidance,  # type: ignore[arg-type]
            )
        executed, self.last_label = self.driver.act(gt, observation.scenario)
        return executed


@dataclass(frozen=True)
class ExpertSpec:
    """The expert (or, ``avoiding``, the avoiding expert) with its own settings and noise seed, as an episode's pilot
    recipe: the seeded noisy experts of recordings."""

    config: ExpertConfig = field(default_factory=ExpertConfig)
    seed: int = 0
    avoiding: bool = False
    kept: ClassVar[bool] = False  #: built for every episode, not kept by the runner (a recording has one seed a drive)

    def build(self) -> ExpertPilot:
        return (AvoidingExpertPilot if self.avoiding else ExpertPilot)(self.config, seed=self.seed)

    @property
    def label(self) -> str:
        return "expert-avoid" if self.avoiding else "expert"


BUILTIN_PILOTS: dict[str, type[ExpertPilot]] = {"expert": ExpertPilot, "expert-avoid": AvoidingExpertPilot}  #: pilots named, not folders


@dataclass(frozen=True)
class PilotOptions:
    """Settings every pilot kind accepts."""

    speed_mph: float = 9.0  #: set speed: the expert's, and that of pilots that only steer (drive.py's PI controller)
    backend: str = "auto"  #: inference engine where a kind has several ("auto", "onnx", "torch")

    def __post_init__(self) -> None:
        v.in_range("PilotOptions", "speed_mph", self.speed_mph, 0.5, 30.0)
        v.one_of("PilotOptions", "backend", self.backend, ("auto", "onnx", "torch"))


@dataclass(frozen=True)
class PilotKind:
    """A kind of pilot folder: how to recognise one, and how to load it (``load`` must be a module-level function)."""

    name: str
    description: str
    recognizes: Callable[[Path], bool]
    load: Callable[[Path, PilotOptions], Pilot]
    #: what to ship of a folder to another machine (:mod:`drivelab.driving.shipping`): the folder to pack — it may hold
    #: the pilot's (an RL run for its ``best/``) — and file names to leave out; None: the folder itself, whole
    bundle: Callable[[Path], tuple[Path, tuple[str, ...]]] | None = None


_KINDS: dict[str, PilotKind] = {}
_loaded_entry_points = False


def register_pilot_kind(kind: PilotKind) -> None:
    _KINDS[kind.name] = kind


def pilot_kinds() -> dict[str, PilotKind]:
    """Every registered folder kind (entry points are loaded on first use)."""
    global _loaded_entry_points
    if not _loaded_entry_points:
        for ep in entry_points(group=ENTRY_POINT_GROUP):
            try:  # one broken plugin must not hide the others
                kind = ep.load()
            except Exception as e:  # noqa: BLE001 - any import failure of a plugin
                warnings.warn(f"pilot kind {ep.name} ({ep.value}) could not be loaded: {type(e).__name__}: {e}", stacklevel=2)
                continue
            if not isinstance(kind, PilotKind):
                warnings.warn(f"entry point {ep.name} = {ep.value} in {ENTRY_POINT_GROUP} is not a PilotKind; ignored", stacklevel=2)
                continue
            _KINDS.setdefault(kind.name, kind)
        _loaded_entry_points = True
    return _KINDS


@dataclass(frozen=True)
class PilotSpec:
    """A recipe for a pilot: its kind, its folder (None for the expert) and the options."""

    kind: str
    path: str | None = None
    options: PilotOptions = field(default_factory=PilotOptions)

    def build(self) -> Pilot:
        if self.kind in BUILTIN_PILOTS:
            return BUILTIN_PILOTS[self.kind](ExpertConfig(speed_mph=self.options.speed_mph))
        kinds = pilot_kinds()
        if self.kind not in kinds or self.path is None:
            raise UnknownNameError("pilot kind", self.kind, [*BUILTIN_PILOTS, *kinds])
        return kinds[self.kind].load(Path(self.path), self.options)

    @property
    def label(self) -> str:
        """The name in tables: the folder's, with its parent's for an RL run's ``checkpoint`` or ``best`` (``runs/cnn/best``)."""
        if self.path is None:
            return self.kind
        p = Path(os.path.abspath(self.path))  # "checkpoint" given from inside the run folder still names the run
        return f"{p.parent.name}/{p.name}" if p.name in GENERIC_FOLDER_NAMES else p.name


#: folder names that say nothing without their parent's (an RL run's last and best checkpoints)
GENERIC_FOLDER_NAMES = frozenset({"checkpoint", "best"})


def pilot_spec(text: str | os.PathLike[str], options: PilotOptions | None = None) -> PilotSpec:
    """``"expert"`` or a folder of a registered kind (a trained model, an RL run) -> its recipe; errors say what was expected."""
    options = options or PilotOptions()
    if os.fspath(text) in BUILTIN_PILOTS:
        return PilotSpec(os.fspath(text), None, options)
    p = Path(text)
    kinds = pilot_kinds()
    known = "; ".join(f"{k.name}: {k.description}" for k in kinds.values())
    if not p.exists():
        raise MissingFileError(p, f"no such pilot: give 'expert' or a pilot folder ({known}; 'expert-avoid' also avoids obstacles)")
    if not p.is_dir():
        raise FileFormatError(p, f"a pilot is 'expert' or a folder, not a file ({known})")
    for kind in kinds.values():
        if kind.recognizes(p):
            return PilotSpec(kind.name, str(p), options)
    raise FileFormatError(p, f"not a pilot folder drivelab knows ({known})")
