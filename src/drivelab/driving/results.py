"""What an evaluation gives per pilot: its drives and their overall figures (NVIDIA's autonomy metric)."""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from drivelab.driving.interventions import InterventionRule, autonomy
from drivelab.driving.loop import DriveResult
from drivelab.driving.pilots import PilotSpec
from drivelab.types import Pilot


@dataclass
class Evaluation:
    pilot: str
    results: list[DriveResult]
    rule: InterventionRule = field(default_factory=InterventionRule)

    def overall(self) -> dict[str, float]:
        r = self.results
        elapsed = sum(x.elapsed_s for x in r)
        n = sum(x.interventions for x in r)
        steps = sum(x.steps for x in r)
        return {
            "tracks": len(r),
            "elapsed_s": elapsed,
            "interventions": n,
            "stalls": sum(x.stalls for x in r),
            "autonomy_pct": autonomy(n, elapsed, self.rule.penalty_s) if elapsed > 0 else 0.0,
            "mean_track_autonomy_pct": float(np.mean([x.autonomy_pct for x in r])) if r else 0.0,
            "clean_laps": sum(x.clean_laps for x in r),
            "laps_completed": sum(x.laps_completed for x in r),
            "lateral_rmse_m": float(np.sqrt(sum(x.rmse_offset_m**2 * x.steps for x in r) / max(steps, 1))),
            "max_abs_offset_m": max((x.max_abs_offset_m for x in r), default=0.0),
            "mean_speed_mph": float(sum(x.mean_speed_mph * x.steps for x in r) / max(steps, 1)),
        }

    def to_json(self) -> dict:
        return {"pilot": self.pilot, "overall": self.overall(), "per_track": [x.summary() for x in self.results]}


def unique_names(specs: Sequence[PilotSpec | Pilot]) -> list[str]:
    """Table names of the pilots: the folder's name, with its parent's when two folders share a name."""
    names = [s.label if isinstance(s, PilotSpec) else s.name for s in specs]
    labels = list(names)
    for i, s in enumerate(specs):
        if labels.count(labels[i]) > 1 and isinstance(s, PilotSpec) and s.path is not None:
            parts = Path(os.path.abspath(s.path)).parts
            names[i] = "/".join(parts[-(labels[i].count("/") + 2) :])  # one folder more than the label shows
    return names
