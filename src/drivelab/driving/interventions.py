"""The safety driver of NVIDIA's evaluation protocol, and the autonomy metric.

An intervention is counted whenever the car is more than 1 m from its lane center, leaves the
road or collides; the car is then put back on the lane center, aligned with the lane, and the
drive goes on. Each intervention is charged 6 s: autonomy = (1 − n · 6 s / elapsed s) · 100.

A car that makes no progress is stalled, and a safety driver would take over there too: less than
``stall_progress_m`` of progress along the route in ``stall_s`` counts one intervention (again
after each further ``stall_s``) unless an obstacle stands in the car's path close ahead, where
waiting is right. Without this rule a pilot that never moves would score 100 % autonomy.
"""

from __future__ import annotations

from dataclasses import dataclass

from drivelab import _validate as v
from drivelab.sim.simulator import GroundTruth


@dataclass(frozen=True)
class InterventionRule:
    offset_m: float = 1.0  #: farther than this from the lane center is an intervention
    off_road: bool = True  #: a wheel beyond the road edge is one
    collision: bool = True  #: touching an object is one
    penalty_s: float = 6.0  #: what each costs in the autonomy metric
    stall_s: float | None = 10.0  #: a window this long (s) with too little progress is one intervention; None: never
    stall_progress_m: float = 1.0  #: the least progress along the route (m) in ``stall_s`` that is not a stall
    stall_blocked_m: float = 25.0  #: no stall while an obstacle stands in the car's path this close ahead (m)

    def __post_init__(self) -> None:
        v.positive("InterventionRule", "offset_m", self.offset_m)
        v.non_negative("InterventionRule", "penalty_s", self.penalty_s)
        if self.stall_s is not None:
            v.positive("InterventionRule", "stall_s", self.stall_s)
        v.positive("InterventionRule", "stall_progress_m", self.stall_progress_m)
        v.non_negative("InterventionRule", "stall_blocked_m", self.stall_blocked_m)

    def triggered(self, gt: GroundTruth) -> bool:
        return abs(gt.lateral_offset_m) > self.offset_m or (self.off_road and gt.off_road) or (self.collision and gt.collision)


def autonomy(interventions: int, elapsed_s: float, penalty_s: float = 6.0) -> float:
    """NVIDIA's autonomy metric: (1 − interventions · 6 s / elapsed s) · 100, floored at 0."""
    if elapsed_s <= 0:
        raise ValueError(f"elapsed time must be positive, got {elapsed_s}")
    return max(0.0, (1.0 - interventions * penalty_s / elapsed_s) * 100.0)
