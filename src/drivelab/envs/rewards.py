"""The reward as named terms: ``info["reward_terms"]`` holds each term, and they sum to the reward.

Every term is a weight from :class:`RewardConfig` times a feature of one simulator step
(``prev`` → ``gt``). A user changes the reward by changing weights, and sees in
``info["reward_terms"]`` what each term paid. Terms with weight 0 are left out of the dict.

============  =========================================================================  ==========================
term          feature (per simulator step; summed over the steps of an action repeat)     LaneFollow-v0 / Drive-v0
============  =========================================================================  ==========================
progress      Δs / (v_top · dt): arc length gained along the lane, 1.0 at top speed        +1.0 / 0
center        |d| / (w/2): distance from the lane center, in half lane widths             −0.2 / 0
heading       1 − cos φ: misalignment with the lane                                        −0.5 / 0
overspeed     max(0, v − v_limit) / v_top, v_limit = ``speed_limit_mps`` (0: none)          −2.0, 10 mph / 0
lane_speed    (v / v_top)(cos φ − |sin φ| − |d| / (w/2)): Pérez-Gil et al.'s reward        0 / +1.0
clearance     intrusion into an obstacle's 0.5 m lateral clearance, 0..1 (passing zone only)   0 / 0 (dqn-avoid −0.5)
crash         1 on the step the episode ends off the lane or road, in a collision or       −20 / −10
              stalled (no metre of progress in 10 s, LaneFollow-v0 only)
lap           1 per lap completed in this step                                             +10 / 0
============  =========================================================================  ==========================

On the crash step only the crash term is paid (as Drive-v0 always did). Progress is signed,
so driving backwards costs; standing still earns nothing and, in LaneFollow-v0, ends the episode
after 10 s with the crash penalty (as the evaluator counts a stall as an intervention); weaving drives a longer path for the
same Δs and pays the center and heading terms — so lane driving earns the most (tested).
With ``overspeed`` = −2 and a speed limit, each m/s above the limit costs twice what progress
pays for it: the reward per step peaks at the limit (lane driving at 20 mph earns less than at
the 10 mph limit, tested), so the agent has no reason to drive faster than it can steer.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

from drivelab.errors import ConfigError
from drivelab.sim.simulator import GroundTruth

CRASH_REASONS = ("collision", "off_road", "off_lane", "stalled")


@dataclass(frozen=True)
class RewardConfig:
    """One weight per reward term (see the module docstring for the features)."""

    progress: float = 1.0  #: per unit of Δs / (v_top · dt)
    center: float = -0.2  #: per half lane width of |d|
    heading: float = -0.5  #: per unit of 1 − cos φ
    overspeed: float = 0.0  #: per unit of max(0, v − speed_limit_mps) / v_top (needs ``speed_limit_mps`` > 0)
    speed_limit_mps: float = 0.0  #: the speed above which ``overspeed`` is paid; 0: no limit (the term is left out)
    lane_speed: float = 0.0  #: per unit of the Pérez-Gil lane reward
    clearance: float = 0.0  #: per unit of intrusion into an obstacle's 0.5 m clearance (0..1), beside or just ahead of it
    crash: float = -20.0  #: once, when the episode ends off the lane/road or in a collision
    lap: float = 10.0  #: per completed lap

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ConfigError(f"RewardConfig.{f.name} must be a finite number, got {value!r}")
        if self.speed_limit_mps < 0:
            raise ConfigError(f"RewardConfig.speed_limit_mps must be >= 0 (0: no limit), got {self.speed_limit_mps!r}")

    @classmethod
    def drive_v0(cls) -> RewardConfig:
        """Drive-v0's reward: the lane reward per step and −10 on leaving the road or colliding."""
        return cls(progress=0.0, center=0.0, heading=0.0, lane_speed=1.0, crash=-10.0, lap=0.0)


def reward_terms(
    config: RewardConfig,
    prev: GroundTruth,
    gt: GroundTruth,
    end_reason: str | None,
    top_speed_mps: float,
    half_lane_m: float,
    dt_s: float,
    pay_center: bool = True,
    clearance_intrusion: float = 0.0,
) -> dict[str, float]:
    """The named terms of one simulator step ``prev`` → ``gt`` (weights applied, zero weights left out).

    ``pay_center`` False: the car is passing an obstacle in its lane (the env's passing zone), where leaving
    the lane center is right, so the center term is not paid; once it is behind, the term pulls the car back.
    ``clearance_intrusion``: how far the car is inside an obstacle's 0.5 m clearance (0..1), for ``clearance``."""
    if end_reason in CRASH_REASONS:
        return {"crash": float(config.crash)} if config.crash else {}
    terms: dict[str, float] = {}
    phi, d = gt.heading_error_rad, abs(gt.lateral_offset_m)
    if config.progress:
        terms["progress"] = float(config.progress * (gt.progress_m - prev.progress_m) / (top_speed_mps * dt_s))
    if config.center and pay_center:
        terms["center"] = config.center * d / half_lane_m
    if config.heading:
        terms["heading"] = config.heading * (1.0 - math.cos(phi))
    if config.overspeed and config.speed_limit_mps > 0:
        terms["overspeed"] = config.overspeed * max(gt.speed_mps - config.speed_limit_mps, 0.0) / top_speed_mps
    if config.lane_speed:
        terms["lane_speed"] = config.lane_speed * gt.speed_mps / top_speed_mps * (math.cos(phi) - abs(math.sin(phi)) - d / half_lane_m)
    if config.clearance and clearance_intrusion > 0:
        terms["clearance"] = config.clearance * clearance_intrusion
    if config.lap and gt.lap > prev.lap:
        terms["lap"] = config.lap * (gt.lap - prev.lap)
    return terms
