"""The project's core types: what every pilot sees and what it returns.

A pilot — the expert, a cloned network, an RL agent, a remote drive.py over a socket — is
anything with ``reset()`` and ``act(observation) -> Controls``. The drive loop renders each
camera that anyone needs once per step and hands the same :class:`Observation` to the pilot
and to every part. Signs and units follow the Udacity simulator: steering in [-1, 1],
positive = right; throttle and brake in [0, 1]; speed in m/s (logs write mph).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Protocol, runtime_checkable

import numpy as np

if TYPE_CHECKING:  # the simulator's types, for annotations only: this module imports nothing of drivelab
    from drivelab.sim.scenario import Scenario
    from drivelab.sim.simulator import GroundTruth
    from drivelab.sim.track import Track
    from drivelab.sim.vehicle import VehicleConfig

MPH_TO_MPS = 0.44704  #: 1 mph in m/s (Udacity logs and telemetry are in mph)
CAMERA_NAMES = ("center", "left", "right")  #: the Udacity rig's cameras, in log-column order


@dataclass(frozen=True)
class Controls:
    """One command to the car. ``steering`` in [-1, 1] (+ = right, 1.0 = full lock); ``throttle`` and ``brake`` in [0, 1]."""

    throttle: float
    steering: float
    brake: float = 0.0

    def __post_init__(self) -> None:
        try:  # one cheap check on the hot path (three Controls per step); the slow one only to name the bad field
            if math.isfinite(self.throttle + self.steering + self.brake):
                return
        except TypeError:
            pass
        for name in ("throttle", "steering", "brake"):
            value = getattr(self, name)
            if not isinstance(value, (int, float, np.floating)) or not math.isfinite(value):
                raise ValueError(f"Controls.{name} must be a finite number, got {value!r}")
        raise ValueError(f"Controls must be finite numbers, got {self!r}")


@dataclass(frozen=True)
class Observation:
    """What a pilot sees at one step.

    ``frames``: camera images by name, uint8 (H, W, 3) RGB — the same arrays every part sees,
    so treat them as read-only. ``speed_mps`` and ``time_s`` are what a real car reports too.
    ``command`` is what a navigation system tells a driver on a route (CARLA's high-level command; "follow" on a loop).
    ``ground_truth`` (the simulator's state), ``track`` (the route it refers to), ``scenario``
    (what stands on the road) and ``vehicle`` (the car) are there for experts and labellers; a pilot that
    should drive from its cameras alone must not use them (and over a socket they are None).
    """

    frames: Mapping[str, np.ndarray]
    speed_mps: float
    time_s: float
    dt_s: float = 1.0 / 30.0  #: time to the next observation (the control period)
    ground_truth: GroundTruth | None = None
    track: Track | None = None
    scenario: Scenario | None = None
    vehicle: VehicleConfig | None = None  #: the car's geometry and limits (for experts that plan with them)
    command: str = "follow"  #: on a route, the navigation's command for the next junction: follow, left, right, straight
    extras: Mapping[str, object] = field(default_factory=dict)  #: anything else a source reports (e.g. Udacity's steering angle)

    def frame(self, name: str) -> np.ndarray:
        """The named camera's frame; an error lists the cameras this observation has."""
        try:
            return self.frames[name]
        except KeyError:
            raise KeyError(f"this observation has no {name!r} camera frame; it has {sorted(self.frames)}") from None

    def require_ground_truth(self, who: str) -> GroundTruth:
        if self.ground_truth is None or self.track is None:
            raise ValueError(
                f"{who} drives from the simulator's ground truth, which this observation does not carry "
                "(a remote simulator sends only camera frames and speed)"
            )
        return self.ground_truth


@runtime_checkable
class Pilot(Protocol):
    """Anything that drives: ``reset()`` before each drive, then ``act`` once per step.

    ``name`` labels the pilot in tables; ``cameras`` names the frames it needs (the drive loop
    renders those, and no others, for it).
    """

    name: str
    cameras: tuple[str, ...]

    def reset(self) -> None: ...

    def act(self, observation: Observation) -> Controls: ...
