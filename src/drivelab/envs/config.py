"""The environments' configuration: one frozen dataclass, checked when it is made."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields

from drivelab.envs.actions import ACTION_TYPES, PAPER_STEERING, PAPER_THROTTLE, ContinuousAction, CruiseAction, DiscreteAction
from drivelab.envs.observations import (
    CameraObservation,
    CurvatureObservation,
    DictObservation,
    FlattenObservation,
    ObstaclesObservation,
    StateObservation,
    WaypointsObservation,
)
from drivelab.envs.rewards import RewardConfig
from drivelab.errors import ConfigError, UnknownNameError
from drivelab.sim.camera import CameraConfig, select_cameras, udacity_rig
from drivelab.sim.scenario import SCENARIOS, ScenarioConfig
from drivelab.sim.simulator import SimConfig
from drivelab.sim.track import TrackConfig
from drivelab.sim.vehicle import VehicleConfig
from drivelab.sim.world import WorldConfig


def _size(owner: str, name: str, value: object) -> tuple[int, int] | None:
    if value is None:
        return None
    if (
        not isinstance(value, (tuple, list))
        or len(value) != 2
        or not all(isinstance(x, int) and not isinstance(x, bool) and 2 <= x <= 4096 for x in value)
    ):
        raise ConfigError(f"{owner}.{name} must be (width, height) in pixels, two integers in [2, 4096], got {value!r}")
    return (int(value[0]), int(value[1]))


@dataclass(frozen=True)
class EnvConfig:
    """Everything an environment needs; errors name the field and the valid values."""

    track: int | None = None  #: a fixed track seed; None: ``reset`` picks one (see ``seed_picks_track``)
    seed_picks_track: bool = True  #: ``reset(seed=N)`` drives track N (Drive-v0); False: the seed seeds the track draw only
    cameras: tuple[str, ...] = ("center",)  #: cameras whose RGB images are in the observation
    camera_size: tuple[int, int] | None = None  #: (width, height) of those images; None: the rig's size
    resize_from_rig: bool = False  #: render at the rig's size and shrink with INTER_AREA (what an RL pilot in the drive loop does)
    image_key: str | None = None  #: the observation key of a single camera (LaneFollow: "image"); None: the camera names
    state: bool = False  #: add ``state`` = (v m/s, d m, φ rad)
    waypoints: int = 0  #: add ``waypoints``: the next N lane-center points in the car frame
    waypoint_spacing_m: float = 4.0
    flatten: tuple[int, int] | None = None  #: add ``flatten``: the center camera as a (cols, rows) grayscale grid
    curvature_ahead_m: tuple[float, ...] = ()  #: add ``curvature``: the lane's curvature (1/m, left +) this far ahead (m)
    action: str = "continuous"  #: a key of :data:`drivelab.envs.actions.ACTION_TYPES`
    steering_values: tuple[float, ...] = PAPER_STEERING  #: discrete action table: steering values (+ = right)
    throttle_values: tuple[float, ...] = PAPER_THROTTLE  #: discrete action table: throttle values
    speed_values_mps: tuple[float, ...] = (4.4704,)  #: ``action="cruise"``: the target speeds (m/s) beside the steering values
    frame_skip: int = 1  #: simulator steps per action (the action is repeated, rewards summed)
    laps: int = 1  #: terminate after this many laps
    random_start: bool = False  #: start at a random arc length instead of 0
    terminate_off_road: bool = True  #: end the episode when a wheel leaves the road
    max_lateral_offset_m: float | None = None  #: end the episode ("off_lane") beyond this |d|; None: never
    time_limit_s: float | None = None  #: truncate after this much simulated time; None: only the registration's limit
    stall_s: float | None = None  #: end the episode ("stalled", a crash) after this long (s) without 1 m of progress; None: never
    track_pool: int = 4  #: prebuilt simulators of random training tracks (each ~170 MB); reset draws from them
    pool_refresh_episodes: int = 25  #: replace one pooled track by a new random one every this many episodes
    reward: RewardConfig = field(default_factory=RewardConfig.drive_v0)
    scenario: ScenarioConfig | None = None  #: obstacles placed at every reset (``reset(options={"scenario": ...})`` overrides)
    scenarios: tuple[
        str, ...
    ] = ()  #: a named scenario drawn per episode with a training seed (0-9999): start at s = 0, end at its route's end
    #: a named scenario that asks for a stop (``road_blocked``: its route ends before the obstacles, and the stop is the
    #: test) has no route end: it ends, truncated ("stood_before_obstacle"), once the car has stood (below 0.2 m/s) this
    #: long with an obstacle in its path within 25 m — as long as the evaluator needs to count a correct stop, and more
    stop_wait_s: float = 3.0
    obstacles_ahead: int = 0  #: add ``obstacles``: the N nearest obstacles ahead from ground truth (:class:`ObstaclesObservation`)
    passing_zone_m: tuple[float, float] | None = (
        None  #: (ahead, behind) m: near an obstacle in the lane, no center term and no off-lane end
    )
    world: WorldConfig = field(default_factory=WorldConfig)
    track_config: TrackConfig = field(default_factory=TrackConfig)
    vehicle: VehicleConfig = field(default_factory=VehicleConfig)
    rig: tuple[CameraConfig, ...] = field(default_factory=udacity_rig)

    def __post_init__(self) -> None:
        o = "EnvConfig"
        if self.track is not None and (isinstance(self.track, bool) or not isinstance(self.track, int) or self.track < 0):
            raise ConfigError(f"{o}.track must be a track seed >= 0 or None, got {self.track!r}")
        object.__setattr__(self, "cameras", tuple(self.cameras))
        object.__setattr__(self, "rig", tuple(self.rig))
        object.__setattr__(self, "camera_size", _size(o, "camera_size", self.camera_size))
        object.__setattr__(self, "flatten", _size(o, "flatten", self.flatten))
        object.__setattr__(self, "curvature_ahead_m", tuple(self.curvature_ahead_m))
        if self.curvature_ahead_m:
            CurvatureObservation(self.curvature_ahead_m)  # raises on bad distances
        select_cameras(self.rig, self.cameras)  # raises with the valid names
        if self.flatten is not None:
            select_cameras(self.rig, ("center",))
        if self.image_key is not None and len(self.cameras) != 1:
            raise ConfigError(f"{o}.image_key needs exactly one camera, got cameras={self.cameras!r}")
        if self.action not in ACTION_TYPES:
            raise UnknownNameError("action type", self.action, sorted(ACTION_TYPES))
        for name in ("waypoints", "frame_skip", "laps", "track_pool", "pool_refresh_episodes"):
            value, low = getattr(self, name), (0 if name in ("waypoints", "track_pool") else 1)
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise ConfigError(f"{o}.{name} must be an integer >= {low}, got {value!r}")
        for name in ("max_lateral_offset_m", "time_limit_s", "stall_s", "stop_wait_s"):
            value = getattr(self, name)
            if value is not None and not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ConfigError(f"{o}.{name} must be a positive number or None, got {value!r}")
        for name in self.scenarios:
            if name not in SCENARIOS:
                raise UnknownNameError(f"{o}.scenarios: scenario", name, list(SCENARIOS))
        if isinstance(self.obstacles_ahead, bool) or not isinstance(self.obstacles_ahead, int) or not 0 <= self.obstacles_ahead <= 32:
            raise ConfigError(f"{o}.obstacles_ahead must be an integer in [0, 32], got {self.obstacles_ahead!r}")
        z = self.passing_zone_m
        if z is not None and not (isinstance(z, tuple) and len(z) == 2 and all(isinstance(x, (int, float)) and 0 <= x <= 200 for x in z)):
            raise ConfigError(f"{o}.passing_zone_m must be None or (ahead, behind) in metres within [0, 200], got {z!r}")
        if not isinstance(self.reward, RewardConfig):
            raise ConfigError(f"{o}.reward must be a RewardConfig, got {type(self.reward).__name__}")
        if self.scenario is not None and not isinstance(self.scenario, ScenarioConfig):
            raise ConfigError(f"{o}.scenario must be a ScenarioConfig or None, got {type(self.scenario).__name__}")
        if not self.cameras and not self.state and not self.waypoints and self.flatten is None and not self.curvature_ahead_m:
            raise ConfigError("the observation is empty: give at least one camera, state=True, waypoints > 0, flatten or curvature_ahead_m")
        self.action_type()  # checks the discrete table

    @classmethod
    def field_names(cls) -> list[str]:
        return [f.name for f in fields(cls)]

    # --- what the config builds ----------------------------------------------------------------
    def action_type(self) -> ContinuousAction | DiscreteAction | CruiseAction:
        if self.action == "discrete":
            return DiscreteAction(tuple(self.steering_values), tuple(self.throttle_values))
        if self.action == "cruise":
            return CruiseAction(tuple(self.steering_values), tuple(self.speed_values_mps))
        return ContinuousAction()

    def image_size(self, camera: CameraConfig) -> tuple[int, int]:
        return self.camera_size or (camera.width_px, camera.height_px)

    def observation_type(self) -> CameraObservation | DictObservation:
        """The observation: a single camera's image alone (Drive-v0 with one camera), else a Dict."""
        parts: list[tuple[str, object]] = []
        for cam in select_cameras(self.rig, self.cameras):
            w, h = self.image_size(cam)
            parts.append((self.image_key or cam.name, CameraObservation(cam.name, w, h)))
        if (
            len(parts) == 1
            and not self.state
            and not self.waypoints
            and self.flatten is None
            and not self.curvature_ahead_m
            and not self.obstacles_ahead
            and self.image_key is None
        ):
            return parts[0][1]  # type: ignore[return-value]
        if self.flatten is not None:
            parts.append(("flatten", FlattenObservation("center", *self.flatten)))
        if self.waypoints:
            parts.append(("waypoints", WaypointsObservation(self.waypoints, self.waypoint_spacing_m)))
        if self.curvature_ahead_m:
            parts.append(("curvature", CurvatureObservation(self.curvature_ahead_m)))
        if self.obstacles_ahead:
            parts.append(("obstacles", ObstaclesObservation(self.obstacles_ahead)))
        if self.state:
            parts.append(("state", StateObservation()))
        return DictObservation(tuple(parts))

    def sim_config(self) -> SimConfig:
        """The simulator renders the cameras the observation needs: at the image size, or at the rig's with ``resize_from_rig``."""
        needed = self.observation_type().cameras
        rendered = []
        for cam in select_cameras(self.rig, needed):
            if self.camera_size is not None and not self.resize_from_rig and cam.name in self.cameras:
                cam = cam.resized(*self.camera_size)
            rendered.append(cam)
        return SimConfig(
            track=self.track_config,
            vehicle=self.vehicle,
            world=self.world,
            cameras=tuple(rendered) or self.rig[:1],
            scenario=self.scenario or ScenarioConfig(),
        )
