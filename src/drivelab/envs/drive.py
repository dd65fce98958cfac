"""``drivelab/Drive-v0``: lane following on procedural tracks, seen through the car's cameras."""

from __future__ import annotations

from dataclasses import replace
from typing import Any, Literal

import gymnasium as gym
import numpy as np

from drivelab.envs.config import EnvConfig
from drivelab.envs.observations import STATE_HIGH, observe
from drivelab.envs.pool import SimulatorPool
from drivelab.envs.rewards import CRASH_REASONS, reward_terms
from drivelab.errors import ConfigError, UnknownNameError
from drivelab.sim.avoidance import footprint_half, nearest_in_path, obstacles_ahead
from drivelab.sim.scenario import HELDOUT_SCENARIO_SEED_START, SCENARIO_INFO, Scenario, ScenarioConfig
from drivelab.sim.simulator import GroundTruth, Simulator

__all__ = ["DriveEnv", "STATE_HIGH"]


#: the stall rule's least progress (m) and the obstacle distance (m) within which waiting is right — the evaluator's
#: defaults (:class:`drivelab.driving.InterventionRule`), so training and grading agree on what a stall is
STALL_PROGRESS_M = 1.0
STALL_BLOCKED_M = 25.0
STOP_SPEED_MPS = 0.2  #: standing, for ``stop_wait_s`` (the scenario metrics' stop speed)
#: the ``clearance`` reward term: the lateral clearance (m) an obstacle is owed, as the avoiding expert keeps it,
#: watched from CLEARANCE_AHEAD_M before the obstacle until the car has passed it (its near edge CLEARANCE_ALONG_M behind)
CLEARANCE_M = 0.5
CLEARANCE_AHEAD_M = 8.0
CLEARANCE_ALONG_M = 8.0


class DriveEnv(gym.Env):
    """Drive a car along the right lane of a closed procedural track.

    ## Description
    A kinematic-bicycle car on a flat closed-loop road with scenery, seen through one or
    more pinhole cameras (by default the Udacity simulator's center camera, 320×160).

    ## Action Space
    ``action="continuous"`` (default): ``Box(-1, 1, (3,), float32)``: (throttle, steering,
    brake), steering positive = right; negative throttle/brake count as 0.
    ``action="discrete"``: ``Discrete(27)``, the source paper's 9 steering × 3 throttle grid
    (table in :class:`drivelab.envs.actions.DiscreteAction`); ``action="cruise"``: steering × target
    speed (:class:`drivelab.envs.actions.CruiseAction`). ``frame_skip`` repeats each action.

    ## Observation Space
    - one camera and nothing else: ``Box(0, 255, (H, W, 3), uint8)``;
    - otherwise a ``Dict`` with one uint8 image per camera, and, when asked for, ``"state"``:
      float32 (v m/s, d m, φ rad) — the paper's driving features — ``"waypoints"``: the next N
      lane-center points in the car frame, flattened (x0, y0, x1, y1, ...), metres, and
      ``"flatten"``: the center image as a small grayscale grid. Types in :mod:`drivelab.envs.observations`.

    ## Rewards
    Named terms in ``info["reward_terms"]`` (they sum to the reward), weights in ``reward``
    (:class:`drivelab.envs.rewards.RewardConfig`). Drive-v0's default: per step
    ``(v / v_max) · (cos φ − |sin φ| − |d| / (w/2))`` (Pérez-Gil et al.'s lane reward,
    normalised; w the lane width), and ``-10`` on leaving the road or colliding.

    ## Starting State
    On the lane center at arc length 0 (or a random point with ``random_start``), at rest.

    ## Episode End
    Terminated on leaving the road (a wheel beyond the edge), a collision, beyond
    ``max_lateral_offset_m`` from the lane center, or after ``laps`` laps; truncated after
    ``time_limit_s`` or by the registration's ``max_episode_steps``. ``info["end_reason"]``
    says why (``collision``, ``off_road``, ``off_lane``, ``laps_completed``, ``time_limit``).

    ## Arguments
    ``config``: an :class:`EnvConfig`, or its fields as keywords (``track``, ``cameras``,
    ``camera_size``, ``state``, ``waypoints``, ``world``, ...). ``track``: a fixed track seed, or
    None: ``reset(seed=N)`` drives track N, and a reset without a seed draws a training track
    (0..9989; 9990–9999 are reserved for RL validation) from a pool of prebuilt ones. ``reset(options={"track": N, "scenario": S})``
    picks a track and places a :class:`Scenario` or :class:`ScenarioConfig` on it.

    ## Version History
    - v0: initial version; reward terms, action and observation types, scenarios added without changing the defaults.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 30}

    @classmethod
    def default_config(cls) -> EnvConfig:
        return EnvConfig()

    def __init__(self, config: EnvConfig | None = None, render_mode: Literal["rgb_array"] | None = None, **kwargs: Any) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ConfigError(f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}")
        unknown = [k for k in kwargs if k not in EnvConfig.field_names()]
        if unknown:
            raise UnknownNameError(f"{type(self).__name__} argument", unknown[0], EnvConfig.field_names())
        if kwargs.get("rig") is None:
            kwargs.pop("rig", None)
        for key in ("world", "track_config", "vehicle"):  # the old keywords took None for the default
            if key in kwargs and kwargs[key] is None:
                del kwargs[key]
        self.config = replace(config or self.default_config(), **kwargs)
        cfg = self.config
        self.render_mode = render_mode
        self.action_type = cfg.action_type()
        self.observation_type = cfg.observation_type()
        self.action_space = self.action_type.space()
        self.observation_space = self.observation_type.space()
        self.sim_config = cfg.sim_config()
        self.camera_names = list(self.observation_type.cameras)
        self._pool = SimulatorPool(self.sim_config, cfg.track_pool, cfg.pool_refresh_episodes)
        self._dt_s = self.sim_config.dt_s
        self.sim: Simulator | None = None
        self._route_m: float | None = None
        self._stop_scenario, self._stood_since_s = False, None

    # --- gymnasium API -----------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        super().reset(seed=seed)
        cfg, options = self.config, dict(options or {})
        unknown = [k for k in options if k not in ("track", "scenario")]
        if unknown:
            raise UnknownNameError("reset option", unknown[0], ["track", "scenario"])
        if "track" in options:
            self.sim = self._pool.track(int(options["track"]))
        elif cfg.track is not None:
            self.sim = self._pool.track(cfg.track)
        elif seed is not None and cfg.seed_picks_track:
            self.sim = self._pool.track(int(seed))
        else:
            self.sim = self._pool.random_training(self.np_random)
        scenario = options.get("scenario")
        if scenario is None and cfg.scenarios:  # a named scenario with a training seed: its route starts at s = 0
            name = cfg.scenarios[int(self.np_random.integers(len(cfg.scenarios)))]
            scenario = ScenarioConfig(name, int(self.np_random.integers(HELDOUT_SCENARIO_SEED_START)))
        if scenario is None:  # a pooled simulator keeps the last episode's obstacles unless told otherwise
            scenario = self.sim_config.scenario
        if not isinstance(scenario, (Scenario, ScenarioConfig)):
            raise ConfigError(f"reset option 'scenario' must be a Scenario or a ScenarioConfig, got {type(scenario).__name__}")
        s0 = float(self.np_random.uniform(0, self.sim.track.length_m)) if cfg.random_start and not cfg.scenarios else 0.0
        gt = self.sim.reset(s_m=s0, scenario=scenario)
        stop = self.sim.scenario.name in SCENARIO_INFO and SCENARIO_INFO[self.sim.scenario.name].action == "stop"
        self._route_m = self.sim.scenario.route_m if cfg.scenarios and not stop else None
        self._stop_scenario = bool(cfg.scenarios) and stop
        self._stood_since_s: float | None = None
        self._stall_anchor = (gt.time_s, gt.progress_m)
        self._half_lane_m = self.sim.track.config.lane_width_m / 2
        self._top_speed_mps = self.sim.vehicle.config.top_speed_mps
        return self._observe(gt), self._info(gt, None, {})

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        if self.sim is None:
            raise RuntimeError("call reset() before step()")
        c = self.action_type.to_controls(action, self.sim.ground_truth.speed_mps)
        cruise = self.action_type.name == "cruise"  # its pedals follow the speed on every step of the repeat
        terms: dict[str, float] = {}
        terminated = truncated = False
        reason = None
        gt = self.sim.ground_truth
        for k in range(self.config.frame_skip):
            prev = gt
            if cruise and k:
                c = self.action_type.to_controls(action, gt.speed_mps)
            gt = self.sim.step(c.throttle, c.steering, c.brake)
            passing, intrusion = self._near_obstacles(gt)
            terminated, truncated, reason = self._episode_end(gt, passing)
            r = reward_terms(
                self.config.reward,
                prev,
                gt,
                reason,
                self._top_speed_mps,
                self._half_lane_m,
                self._dt_s,
                pay_center=not passing,
                clearance_intrusion=intrusion,
            )
            for k, val in r.items():
                terms[k] = terms.get(k, 0.0) + val
            if terminated or truncated:
                break
        return self._observe(gt), float(sum(terms.values())), terminated, truncated, self._info(gt, reason, terms)

    def _episode_end(self, gt: GroundTruth, passing: bool = False) -> tuple[bool, bool, str | None]:
        """(terminated, truncated, reason): the one place that decides when an episode ends."""
        cfg = self.config
        if gt.collision:
            return True, False, "collision"
        if gt.off_road and cfg.terminate_off_road:
            return True, False, "off_road"
        if cfg.max_lateral_offset_m is not None and abs(gt.lateral_offset_m) > cfg.max_lateral_offset_m and not passing:
            return True, False, "off_lane"
        if gt.lap >= cfg.laps:
            return True, False, "laps_completed"
        if self._route_m is not None and gt.progress_m >= self._route_m:
            return True, False, "route_completed"
        if cfg.stall_s is not None and self._stalled(gt, cfg.stall_s):
            return True, False, "stalled"
        if self._stop_scenario and self._stood_before_obstacle(gt, cfg.stop_wait_s):
            return False, True, "stood_before_obstacle"
        if cfg.time_limit_s is not None and gt.time_s >= cfg.time_limit_s - 1e-9:
            return False, True, "time_limit"
        return False, False, None

    def _near_obstacles(self, gt: GroundTruth) -> tuple[bool, float]:
        """(passing, intrusion): an obstacle in the car's lane within the passing zone, where leaving the lane
        center is allowed; and how far the car is inside the clearance of an obstacle beside or just ahead of
        it, as a share of ``CLEARANCE_M`` (0: clear, 1: touching), for the ``clearance`` reward term."""
        zone = self.config.passing_zone_m
        assert self.sim is not None
        if zone is None or not self.sim.scenario.obstacles:
            return False, 0.0
        ahead_m, behind_m = zone
        passing, intrusion = False, 0.0
        half_car_m = self.sim.config.vehicle.width_m / 2
        for o in obstacles_ahead(self.sim.track, self.sim.scenario, gt):
            if o.in_lane and -behind_m <= o.distance_m <= ahead_m:
                passing = True
            if -CLEARANCE_ALONG_M <= o.distance_m <= CLEARANCE_AHEAD_M:
                half_w = footprint_half(self.sim.scenario.obstacles[o.index])[1]  # as at any time: it moves along the road only
                gap = abs(o.lateral_m - gt.lateral_offset_m) - half_w - half_car_m
                intrusion = max(intrusion, min(1.0, max(0.0, (CLEARANCE_M - gap) / CLEARANCE_M)))
        return passing, intrusion

    def _stalled(self, gt: GroundTruth, stall_s: float) -> bool:
        """No metre of progress for ``stall_s`` (the evaluator's stall rule) while nothing blocks the path.

        Without it, standing still (reward 0) is a trap an agent whose first drives crash falls into."""
        t0, s0 = self._stall_anchor
        if gt.progress_m - s0 >= STALL_PROGRESS_M:
            self._stall_anchor = (gt.time_s, gt.progress_m)
            return False
        if gt.time_s - t0 < stall_s - 1e-9:
            return False
        assert self.sim is not None
        if nearest_in_path(self.sim.track, self.sim.scenario, gt, self.sim.config.vehicle, max_distance_m=STALL_BLOCKED_M) is not None:
            return False  # waiting before an obstacle in the path is right
        return True

    def _stood_before_obstacle(self, gt: GroundTruth, wait_s: float) -> bool:
        """The car has stood ``wait_s`` with an obstacle in its path within ``STALL_BLOCKED_M``: the stop a scenario asks for."""
        if gt.speed_mps >= STOP_SPEED_MPS:
            self._stood_since_s = None
            return False
        if self._stood_since_s is None:
            assert self.sim is not None
            if nearest_in_path(self.sim.track, self.sim.scenario, gt, self.sim.config.vehicle, max_distance_m=STALL_BLOCKED_M) is None:
                return False
            self._stood_since_s = gt.time_s
        return gt.time_s - self._stood_since_s >= wait_s - 1e-9

    def render(self) -> np.ndarray | None:
        if self.render_mode != "rgb_array" or self.sim is None:
            return None
        return self.sim.render_topdown(320, 60.0)

    # --- helpers -----------------------------------------------------------------------------
    def _observe(self, gt: GroundTruth) -> Any:
        assert self.sim is not None
        frames = {n: self.sim.render_camera(n) for n in self.camera_names}
        return observe(self.observation_type, frames, gt, self.sim.track, self.sim.scenario)

    def _info(self, gt: GroundTruth, reason: str | None, terms: dict[str, float]) -> dict[str, Any]:
        assert self.sim is not None
        info = gt.as_dict()
        info["track"] = self.sim.track_seed
        info["track_length_m"] = self.sim.track.length_m
        info["end_reason"] = reason
        info["crashed"] = reason in CRASH_REASONS
        info["reward_terms"] = terms
        return info
