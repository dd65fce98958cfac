"""``drivelab/LaneFollow-v0``: the source paper's MDP (§6.1) for lane following."""

from __future__ import annotations

from dataclasses import replace
from typing import Any, Literal

from drivelab.envs.config import EnvConfig
from drivelab.envs.drive import DriveEnv
from drivelab.envs.rewards import RewardConfig
from drivelab.errors import UnknownNameError
from drivelab.types import MPH_TO_MPS

#: the visual part vf_t of the state s_t = (vf_t, df_t); ``pretrained`` is provided by :func:`drivelab.rl.envs.make_lane_follow`
VISUAL_FEATURES = ("waypoints", "flatten", "image")
#: LaneFollow-v0's speed limit: progress above it is taken back twice by the ``overspeed`` term (10 mph; the cloned model drives at 9)
SPEED_LIMIT_MPS = 10.0 * MPH_TO_MPS


def lane_follow_reward() -> RewardConfig:
    """LaneFollow-v0's reward: progress, center, heading, crash, lap, and overspeed above 10 mph."""
    return RewardConfig(overspeed=-2.0, speed_limit_mps=SPEED_LIMIT_MPS)


def lane_follow_config(
    vf: str = "waypoints",
    image_size: tuple[int, int] = (84, 84),
    waypoints: int = 10,
    flatten: tuple[int, int] = (11, 11),
    **overrides: Any,
) -> EnvConfig:
    """The LaneFollow-v0 configuration with visual features ``vf`` (``overrides``: any :class:`EnvConfig` field)."""
    if vf not in VISUAL_FEATURES:
        raise UnknownNameError("visual features (vf)", vf, VISUAL_FEATURES + ("pretrained (drivelab.rl.envs.make_lane_follow)",))
    base = EnvConfig(
        seed_picks_track=False,
        cameras=(),
        state=True,
        action="discrete",
        frame_skip=2,
        laps=1,
        random_start=True,
        max_lateral_offset_m=1.0,
        time_limit_s=120.0,
        stall_s=10.0,
        track_pool=4,
        pool_refresh_episodes=25,
        reward=lane_follow_reward(),
    )
    if vf == "waypoints":
        base = replace(base, waypoints=waypoints)
    elif vf == "flatten":
        base = replace(base, flatten=flatten)
    else:
        base = replace(base, cameras=("center",), camera_size=image_size, resize_from_rig=True, image_key="image")
    return replace(base, **overrides)


class LaneFollowEnv(DriveEnv):
    """Follow the lane on a random training track: the paper's MDP with s_t = (vf_t, df_t).

    ## Description
    The source paper's lane-following MDP (its §6.1, after Pérez-Gil et al. 2022) on drivelab's
    procedural tracks: each episode a random training track (seeds 0–9989, from a pool of
    prebuilt simulators), a random start on the right lane, at rest.

    ## Action Space
    ``Discrete(27)`` by default: 9 steering values {-1, -0.75, ..., 1} × 3 throttle values
    {0, 0.5, 1} (table in :class:`drivelab.envs.actions.DiscreteAction`; ``steering_values``,
    ``throttle_values`` change it); ``action="continuous"``: ``Box(-1, 1, (3,))`` (acc, steer, brake).
    Each action is repeated for ``frame_skip`` = 2 simulator steps (15 decisions per second).

    ## Observation Space
    ``Dict``: ``state`` = df_t = (v m/s, d m, φ rad) float32, and vf_t by ``vf``:
    ``waypoints`` (the next 10 lane-center points, 4 m apart, in the car frame, (x, y) flattened),
    ``flatten`` (the center image as an 11×11 grayscale grid in [0, 1], as the paper's code),
    ``image`` (the center camera, 84×84 RGB uint8 by default, any size up to 640×480: rendered
    at the rig's 320×160 and shrunk with INTER_AREA, as an RL pilot in the drive loop does).

    ## Rewards
    Terms in ``info["reward_terms"]`` (:mod:`drivelab.envs.rewards`): ``progress`` Δs/(v_top·dt)
    along the lane, ``center`` −0.2·|d|/(w/2), ``heading`` −0.5·(1 − cos φ), ``crash`` −20 when
    the episode ends off the lane, off the road or in a collision, ``lap`` +10 per lap, ``overspeed``
    −2·max(0, v − 10 mph)/v_top: the reward per step peaks at the 10 mph speed limit.

    ## Starting State
    At rest on the lane center at a random arc length of the episode's track.

    ## Episode End
    Terminated beyond 1.0 m from the lane center (``off_lane``, the evaluator's intervention
    rule), off the road, on a collision, or after one lap (``laps_completed``); truncated after
    120 s of simulated time (``time_limit``). ``info["end_reason"]`` says which.

    ## Arguments
    ``vf`` ("waypoints", "flatten", "image"), ``image_size``, ``waypoints`` (count), ``flatten``
    (grid), and any :class:`EnvConfig` field as a keyword (``frame_skip``, ``action``, ``reward``, ...).
    ``reset(options={"track": N})`` drives track N (held-out tracks ≥ 10000 for evaluation only).

    ## Version History
    - v0: initial version; the ``overspeed`` term (10 mph limit) and the optional ``curvature`` observation
      (``curvature_ahead_m``) added before any agent was published.
    """

    def __init__(
        self,
        vf: str = "waypoints",
        image_size: tuple[int, int] = (84, 84),
        waypoints: int = 10,
        flatten: tuple[int, int] = (11, 11),
        config: EnvConfig | None = None,
        render_mode: Literal["rgb_array"] | None = None,
        **kwargs: Any,
    ) -> None:
        self.vf = vf
        if config is None:
            config = lane_follow_config(vf, tuple(image_size), waypoints, tuple(flatten))  # type: ignore[arg-type]
        super().__init__(config=config, render_mode=render_mode, **kwargs)
