"""Observation types: what an agent sees, built from camera frames and the simulator's ground truth.

Each type has ``space()``, ``cameras`` (the frames it needs) and
``observe(frames, gt, track)``. The same call builds the observation inside an env and inside
an RL pilot driving in the evaluator (:func:`observe_from`, from a
:class:`drivelab.types.Observation`), so a trained agent sees in evaluation exactly what it saw
in training — provided the frames come from the same camera: an image type with
``resize_from_rig`` takes the rig's frame (320×160 by default, what the drive loop renders)
and shrinks it with ``cv2.INTER_AREA``, in the env and in the pilot alike.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Protocol

import cv2
import numpy as np
from gymnasium import spaces

from drivelab.errors import ConfigError
from drivelab.sim.avoidance import footprint_half, obstacles_ahead
from drivelab.sim.scenario import Scenario
from drivelab.sim.simulator import GroundTruth
from drivelab.sim.track import Track
from drivelab.types import Observation

STATE_HIGH = np.array([20.0, 20.0, math.pi], np.float32)  #: |v| m/s, |d| m, |φ| rad bounds of the state vector
_STATE_LOW = -STATE_HIGH
WAYPOINT_LIMIT_M = 100.0


class ObservationType(Protocol):
    cameras: tuple[str, ...]

    def space(self) -> spaces.Space: ...

    def observe(self, frames: Mapping[str, np.ndarray], gt: GroundTruth, track: Track) -> Any: ...


@dataclass(frozen=True)
class CameraObservation:
    """One camera's RGB image, ``Box(0, 255, (height, width, 3), uint8)``.

    A frame of another size (the rig's) is shrunk to (width, height) with ``cv2.INTER_AREA``.
    """

    camera: str = "center"
    width_px: int = 84
    height_px: int = 84

    def __post_init__(self) -> None:
        for f in ("width_px", "height_px"):
            value = getattr(self, f)
            if not isinstance(value, int) or not 8 <= value <= 4096:
                raise ConfigError(f"CameraObservation.{f} must be an integer in [8, 4096], got {value!r}")

    @property
    def cameras(self) -> tuple[str, ...]:
        return (self.camera,)

    def space(self) -> spaces.Box:
        return spaces.Box(0, 255, (self.height_px, self.width_px, 3), np.uint8)

    def observe(self, frames: Mapping[str, np.ndarray], gt: GroundTruth, track: Track) -> np.ndarray:
        img = frames[self.camera]
        if img.shape[:2] != (self.height_px, self.width_px):
            img = cv2.resize(img, (self.width_px, self.height_px), interpolation=cv2.INTER_AREA)
        return img


@dataclass(frozen=True)
class FlattenObservation:
    """The camera image reduced to a small grayscale grid, flattened: ``Box(0, 1, (rows · cols,), float32)``.

    As the source paper's code (11×11 = 121 values): RGB → gray, ``cv2.INTER_AREA`` to the grid, / 255.
    """

    camera: str = "center"
    cols: int = 11
    rows: int = 11

    def __post_init__(self) -> None:
        for f in ("cols", "rows"):
            value = getattr(self, f)
            if not isinstance(value, int) or not 2 <= value <= 256:
                raise ConfigError(f"FlattenObservation.{f} must be an integer in [2, 256], got {value!r}")

    @property
    def cameras(self) -> tuple[str, ...]:
        return (self.camera,)

    def space(self) -> spaces.Box:
        return spaces.Box(0.0, 1.0, (self.rows * self.cols,), np.float32)

    def observe(self, frames: Mapping[str, np.ndarray], gt: GroundTruth, track: Track) -> np.ndarray:
        gray = cv2.cvtColor(frames[self.camera], cv2.COLOR_RGB2GRAY)
        small = cv2.resize(gray, (self.cols, self.rows), interpolation=cv2.INTER_AREA)
        return small.reshape(-1).astype(np.float32) / 255.0


@dataclass(frozen=True)
class StateObservation:
    """The paper's driving features df = (v m/s, d m, φ rad), float32, clipped to ±(20, 20, π)."""

    cameras: tuple[str, ...] = ()

    def space(self) -> spaces.Box:
        return spaces.Box(-STATE_HIGH, STATE_HIGH, (3,), np.float32)

    def observe(self, frames: Mapping[str, np.ndarray], gt: GroundTruth, track: Track) -> np.ndarray:
        s = np.array([gt.speed_mps, gt.lateral_offset_m, gt.heading_error_rad], np.float32)
        return np.minimum(np.maximum(s, _STATE_LOW), STATE_HIGH)  # np.clip's values (NaN too), without its wrapper's cost


@dataclass(frozen=True)
class WaypointsObservation:
    """The next ``count`` lane-center points ahead, ``spacing_m`` apart, in the car frame (x forward, y left), metres,
    flattened (x0, y0, x1, y1, ...): ``Box(-100, 100, (2 · count,), float32)``."""

    count: int = 10
    spacing_m: float = 4.0
    cameras: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if not isinstance(self.count, int) or not 1 <= self.count <= 200:
            raise ConfigError(f"WaypointsObservation.count must be an integer in [1, 200], got {self.count!r}")
        if not isinstance(self.spacing_m, (int, float)) or not 0.1 <= self.spacing_m <= 50:
            raise ConfigError(f"WaypointsObservation.spacing_m must be in [0.1, 50] m, got {self.spacing_m!r}")

    def space(self) -> spaces.Box:
        return spaces.Box(-WAYPOINT_LIMIT_M, WAYPOINT_LIMIT_M, (2 * self.count,), np.float32)

    def observe(self, frames: Mapping[str, np.ndarray], gt: GroundTruth, track: Track) -> np.ndarray:
        wp = track.waypoints(gt.x_m, gt.y_m, gt.yaw_rad, gt.s_m, self.count, self.spacing_m)
        return np.minimum(np.maximum(wp.reshape(-1), -WAYPOINT_LIMIT_M), WAYPOINT_LIMIT_M).astype(np.float32)


#: bound of the curvature observation (1/m); drivelab's tracks have curve radii >= 15 m (|κ| <= 0.067)
CURVATURE_LIMIT_INV_M = 0.5


@dataclass(frozen=True)
class CurvatureObservation:
    """The lane's curvature at ``distances_m`` ahead of the car along the lane, 1/m, positive = bends left
    (the sign of d and φ): ``Box(-0.5, 0.5, (len(distances_m),), float32)``.

    What a planner or a map gives a driver about the road ahead, as one number per distance; the
    waypoints hold the same information implicitly. Tabular Q-learning bins it (it cannot read waypoints).
    """

    distances_m: tuple[float, ...] = (3.0,)
    cameras: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        d = self.distances_m
        if not isinstance(d, tuple) or not d or any(isinstance(x, bool) or not isinstance(x, (int, float)) or not 0 <= x <= 200 for x in d):
            raise ConfigError(f"CurvatureObservation.distances_m must be a non-empty tuple of distances in [0, 200] m, got {d!r}")

    def space(self) -> spaces.Box:
        n = len(self.distances_m)
        return spaces.Box(-CURVATURE_LIMIT_INV_M, CURVATURE_LIMIT_INV_M, (n,), np.float32)

    def observe(self, frames: Mapping[str, np.ndarray], gt: GroundTruth, track: Track) -> np.ndarray:
        k = track.lane_curvature_inv_m(gt.s_m + np.asarray(self.distances_m, np.float64))
        return np.clip(np.asarray(k, np.float32), -CURVATURE_LIMIT_INV_M, CURVATURE_LIMIT_INV_M)


#: the per-obstacle values of :class:`ObstaclesObservation`
OBSTACLE_FEATURES = ("present", "ahead_m", "lateral_m", "half_width_m", "speed_mps")


@dataclass(frozen=True)
class ObstaclesObservation:
    """The ``count`` nearest obstacles from ``behind_m`` behind to ``range_m`` ahead, nearest first, from the
    simulator's ground truth (what the obstacle-avoiding expert knows), flattened:
    ``Box(-100, 100, (5 · count,), float32)``.

    Per obstacle: present (1; an empty slot is (0, range_m, 0, 0, 0)), ahead_m (front bumper to the
    obstacle's near edge along the road; negative beside or behind), lateral_m (the obstacle's center
    relative to the car, left +), half_width_m (of its footprint across the road), speed_mps.
    """

    count: int = 4
    range_m: float = 40.0
    behind_m: float = 8.0
    cameras: tuple[str, ...] = ()
    needs_scenario: bool = True

    def __post_init__(self) -> None:
        if not isinstance(self.count, int) or not 1 <= self.count <= 32:
            raise ConfigError(f"ObstaclesObservation.count must be an integer in [1, 32], got {self.count!r}")
        if not 1.0 <= self.range_m <= 100.0 or not 0.0 <= self.behind_m <= 50.0:
            raise ConfigError(
                f"ObstaclesObservation: range_m must be in [1, 100] m and behind_m in [0, 50] m, got {self.range_m!r}, {self.behind_m!r}"
            )

    def space(self) -> spaces.Box:
        n = len(OBSTACLE_FEATURES) * self.count
        return spaces.Box(-WAYPOINT_LIMIT_M, WAYPOINT_LIMIT_M, (n,), np.float32)

    def observe(self, frames: Mapping[str, np.ndarray], gt: GroundTruth, track: Track, scenario: Scenario | None = None) -> np.ndarray:
        out = np.zeros((self.count, len(OBSTACLE_FEATURES)), np.float32)
        out[:, 1] = self.range_m
        if scenario is not None and scenario.obstacles:
            near = [o for o in obstacles_ahead(track, scenario, gt) if -self.behind_m <= o.distance_m <= self.range_m]
            for slot, o in enumerate(near[: self.count]):
                half_w = footprint_half(scenario.obstacles[o.index])[1]  # as at any time: it moves along the road only
                out[slot] = (1.0, o.distance_m, o.lateral_m - gt.lateral_offset_m, half_w, o.speed_mps)
        return np.clip(out.reshape(-1), -WAYPOINT_LIMIT_M, WAYPOINT_LIMIT_M)


@dataclass(frozen=True)
class DictObservation:
    """Several named parts: ``Dict({key: part.space()})``."""

    parts: tuple[tuple[str, Any], ...]

    @property
    def cameras(self) -> tuple[str, ...]:
        names: list[str] = []
        for _, p in self.parts:
            names += [c for c in p.cameras if c not in names]
        return tuple(names)

    def space(self) -> spaces.Dict:
        return spaces.Dict({k: p.space() for k, p in self.parts})

    @property
    def needs_scenario(self) -> bool:
        return any(getattr(p, "needs_scenario", False) for _, p in self.parts)

    def observe(self, frames: Mapping[str, np.ndarray], gt: GroundTruth, track: Track, scenario: Scenario | None = None) -> dict[str, Any]:
        return {
            k: p.observe(frames, gt, track, scenario) if getattr(p, "needs_scenario", False) else p.observe(frames, gt, track)
            for k, p in self.parts
        }


def observe(obs_type: ObservationType, frames: Mapping[str, np.ndarray], gt: GroundTruth, track: Track, scenario: Scenario | None) -> Any:
    """``obs_type.observe``, handing the scenario to the types that see obstacles."""
    if getattr(obs_type, "needs_scenario", False):
        return obs_type.observe(frames, gt, track, scenario)  # type: ignore[call-arg]
    return obs_type.observe(frames, gt, track)


def observe_from(obs_type: ObservationType, observation: Observation, who: str = "an RL pilot") -> Any:
    """The observation ``obs_type`` builds from a drive loop's :class:`Observation` (frames + ground truth + track + scenario)."""
    gt = observation.require_ground_truth(who)
    frames = {name: observation.frame(name) for name in obs_type.cameras}
    return observe(obs_type, frames, gt, observation.track, observation.scenario)  # type: ignore[arg-type]
