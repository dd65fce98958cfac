"""``drivelab/Drive-v0``: lane following on procedural tracks, seen through the car's cameras."""

from __future__ import annotations

import math
from typing import Any, Literal

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from drivelab.sim.camera import CameraConfig, select_cameras, udacity_rig
from drivelab.sim.simulator import GroundTruth, SimConfig, Simulator
from drivelab.sim.track import TRAIN_SEED_LIMIT, TrackConfig
from drivelab.sim.vehicle import VehicleConfig
from drivelab.sim.world import WorldConfig

STATE_HIGH = np.array([20.0, 20.0, math.pi], np.float32)  # |v| m/s, |d| m, |φ| rad bounds of the state vector


class DriveEnv(gym.Env):
    """Drive a car along the right lane of a closed procedural track.

    ## Description
    A kinematic-bicycle car on a flat closed-loop road with scenery, seen through one or
    more pinhole cameras (by default the Udacity simulator's center camera, 320×160).

    ## Action Space
    ``Box(-1, 1, (3,), float32)``: (throttle, steering, brake). Steering positive = right, as in
    the Udacity simulator. Throttle and brake act in [0, 1]; negative values count as 0 (the
    box is symmetric because agents and checkers expect a normalised action space).

    ## Observation Space
    - one camera and nothing else: ``Box(0, 255, (H, W, 3), uint8)``;
    - otherwise a ``Dict`` with one uint8 image per camera, and, when asked for, ``"state"``:
      float32 (v m/s, d m, φ rad) — the paper's driving features — and ``"waypoints"``: the
      next N lane-center points in the car frame, flattened (x0, y0, x1, y1, ...), metres.

    ## Rewards
    Per step ``(v / v_max) · (cos φ − |sin φ| − |d| / (w/2))`` (Pérez-Gil et al.'s lane reward,
    normalised; w the lane width), and ``-10`` on leaving the road or colliding.

    ## Starting State
    On the lane center at arc length 0 (or a random point with ``random_start``), at rest.

    ## Episode End
    Terminated on leaving the road (a wheel beyond the edge), a collision, or after ``laps``
    laps. Truncated by the registration's ``max_episode_steps``. ``info["end_reason"]`` says why.

    ## Arguments
    ``track``: a fixed track seed, or None: ``reset(seed=N)`` drives track N, and a reset
    without a seed draws a training track (0..9999) from the env's generator.
    ``cameras``: camera names from the rig; ``camera_size``: (width, height) for all cameras;
    ``state``/``waypoints``: extra observation parts; ``world``, ``track_config``,
    ``vehicle``, ``rig``: simulator configuration.

    ## Version History
    - v0: initial version.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 30}

    def __init__(
        self,
        track: int | None = None,
        cameras: tuple[str, ...] | list[str] = ("center",),
        camera_size: tuple[int, int] | None = None,
        state: bool = False,
        waypoints: int = 0,
        waypoint_spacing_m: float = 4.0,
        laps: int = 1,
        random_start: bool = False,
        terminate_off_road: bool = True,
        world: WorldConfig | None = None,
        track_config: TrackConfig | None = None,
        vehicle: VehicleConfig | None = None,
        rig: tuple[CameraConfig, ...] | None = None,
        render_mode: Literal["rgb_array"] | None = None,
    ) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}")
        if track is not None and (not isinstance(track, (int, np.integer)) or track < 0):
            raise ValueError(f"track must be a track seed >= 0 or None, got {track!r}")
        if not isinstance(waypoints, int) or waypoints < 0:
            raise ValueError(f"waypoints must be an integer >= 0, got {waypoints!r}")
        if not isinstance(laps, int) or laps < 1:
            raise ValueError(f"laps must be an integer >= 1, got {laps!r}")
        rig = tuple(rig) if rig is not None else udacity_rig()
        chosen = select_cameras(rig, tuple(cameras))
        if camera_size is not None:
            w, h = camera_size
            chosen = tuple(c.resized(int(w), int(h)) for c in chosen)
        if not chosen and not state and not waypoints:
            raise ValueError("the observation is empty: give at least one camera, state=True or waypoints > 0")
        self.sim_config = SimConfig(track=track_config or TrackConfig(), vehicle=vehicle or VehicleConfig(),
                                    world=world or WorldConfig(), cameras=chosen if chosen else rig[:1])
        self.camera_names = [c.name for c in chosen]
        self.fixed_track, self.use_state, self.n_waypoints = track, state, waypoints
        self.waypoint_spacing_m, self.laps, self.random_start = waypoint_spacing_m, laps, random_start
        self.terminate_off_road = terminate_off_road
        self.render_mode = render_mode
        self.action_space = spaces.Box(-1.0, 1.0, (3,), np.float32)
        parts: dict[str, spaces.Space] = {c.name: spaces.Box(0, 255, (c.height_px, c.width_px, 3), np.uint8) for c in chosen}
        if state:
            parts["state"] = spaces.Box(-STATE_HIGH, STATE_HIGH, (3,), np.float32)
        if waypoints:
            parts["waypoints"] = spaces.Box(-100.0, 100.0, (2 * waypoints,), np.float32)
        self._single_image = len(parts) == 1 and bool(chosen)
        self.observation_space = parts[self.camera_names[0]] if self._single_image else spaces.Dict(parts)
        self.sim: Simulator | None = None

    # --- gymnasium API -----------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        super().reset(seed=seed)
        options = options or {}
        if "track" in options:
            track = int(options["track"])
        elif self.fixed_track is not None:
            track = int(self.fixed_track)
        elif seed is not None:
            track = int(seed)
        else:
            track = int(self.np_random.integers(TRAIN_SEED_LIMIT))
        if self.sim is None or self.sim.track_seed != track:
            self.sim = Simulator(track, self.sim_config)
        s0 = float(self.np_random.uniform(0, self.sim.track.length_m)) if self.random_start else 0.0
        gt = self.sim.reset(s_m=s0)
        self._start_progress = gt.progress_m
        return self._observe(gt), self._info(gt, None)

    def step(self, action: np.ndarray) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        if self.sim is None:
            raise RuntimeError("call reset() before step()")
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if a.shape != (3,):
            raise ValueError(f"action must have 3 components (throttle, steering, brake), got shape {np.shape(action)}")
        a = np.clip(a, -1.0, 1.0)
        gt = self.sim.step(max(a[0], 0.0), a[1], max(a[2], 0.0))
        reason = None
        if gt.collision:
            reason = "collision"
        elif gt.off_road and self.terminate_off_road:
            reason = "off_road"
        elif gt.lap >= self.laps:
            reason = "laps_completed"
        if reason in ("collision", "off_road"):
            reward = -10.0
        else:
            v_max = self.sim.vehicle.config.top_speed_mps
            half_lane = self.sim.track.config.lane_width_m / 2
            phi = gt.heading_error_rad
            reward = gt.speed_mps / v_max * (math.cos(phi) - abs(math.sin(phi)) - abs(gt.lateral_offset_m) / half_lane)
        return self._observe(gt), float(reward), reason is not None, False, self._info(gt, reason)

    def render(self) -> np.ndarray | None:
        if self.render_mode != "rgb_array" or self.sim is None:
            return None
        return self.sim.render_topdown(320, 60.0)

    # --- helpers -----------------------------------------------------------------------------
    def _observe(self, gt: GroundTruth) -> Any:
        assert self.sim is not None
        images = {n: self.sim.render_camera(n) for n in self.camera_names}
        if self._single_image:
            return images[self.camera_names[0]]
        obs: dict[str, np.ndarray] = dict(images)
        if self.use_state:
            obs["state"] = np.clip(np.array([gt.speed_mps, gt.lateral_offset_m, gt.heading_error_rad], np.float32), -STATE_HIGH, STATE_HIGH)
        if self.n_waypoints:
            wp = self.sim.track.waypoints(gt.x_m, gt.y_m, gt.yaw_rad, gt.s_m, self.n_waypoints, self.waypoint_spacing_m)
            obs["waypoints"] = np.clip(wp.reshape(-1), -100.0, 100.0).astype(np.float32)
        return obs

    def _info(self, gt: GroundTruth, reason: str | None) -> dict[str, Any]:
        assert self.sim is not None
        info = gt.as_dict()
        info["track"] = self.sim.track_seed
        info["end_reason"] = reason
        return info
