"""A step-by-step trace of the camera-only avoiding pilot beside the ground truth: what it read, what it decided, where
the car was.

Every finding of docs/agv_notebook.md's "What the camera pilot needed" came from such a trace: a pass that never ended, a free
lane read taken, a pass held on by the next group of cones. :class:`PilotTracePart` writes one CSV row per step of a drive — the
simulator's ground truth (the car's pose, the nearest obstacle in its path and in its lane), the pilot's readings (the in-path
estimate, its own and the other lane's) and its decisions (the avoiding network's share, pass, hold, mirror, the inward hold,
creep, wait, the speed cap); ``drivelab agv trace`` drives one scenario run with it.
"""

from __future__ import annotations

import csv
import io
import math
import os

from drivelab._io import atomic_write_text
from drivelab.agv.pilot import CameraAvoidingPilot
from drivelab.driving.loop import BasePart, Step
from drivelab.driving.warning import ObstacleEstimate
from drivelab.sim.avoidance import nearest_in_lane, nearest_in_path
from drivelab.sim.simulator import Simulator

#: the CSV's columns; a reading the pilot did not make this step, or an obstacle that is not there, is an empty cell
TRACE_COLUMNS = (
    # ground truth
    "time_s", "progress_m", "lateral_offset_m", "heading_error_deg", "speed_mps", "lane_curvature_inv_m",
    "steering", "throttle", "brake", "collision_index",
    "gt_in_path_index", "gt_in_path_distance_m", "gt_in_lane_index", "gt_in_lane_distance_m",
    # what the pilot read (its perception in charge: "lane" or "pass")
    "perception", "in_path", "in_path_distance_m", "lane_taken", "lane_distance_m", "other_lane_taken", "other_lane_distance_m",
    # what it decided
    "warning", "avoid_weight", "passing", "holding", "mirrored", "holding_inward", "creeping", "blocked", "pass_end_ahead_m",
    "sighted", "last_sighting_ahead_m", "lead_mps", "tracked_distance_m", "speed_cap_mps",
)  # fmt: skip


def _num(x: float | None, digits: int = 3) -> str:
    return "" if x is None or not math.isfinite(x) else f"{x:.{digits}f}"


def _reading(e: ObstacleEstimate | None) -> tuple[str, str]:
    if e is None:
        return "", ""
    return str(int(e.in_path)), _num(e.distance_m) if e.in_path else ""


class PilotTracePart(BasePart):
    """Writes ``path`` (CSV, :data:`TRACE_COLUMNS`) at the drive's end: one row per step of ``pilot`` from ``from_s`` to
    ``until_s`` of simulated time. Written atomically; an interrupted drive writes the steps traced until then."""

    def __init__(self, pilot: CameraAvoidingPilot, path: str | os.PathLike[str], from_s: float = 0.0, until_s: float = math.inf) -> None:
        self.pilot, self.path, self.from_s, self.until_s = pilot, path, from_s, until_s
        self.rows: list[list[str]] = []

    def start(self, sim: Simulator) -> None:
        self.sim, self.rows = sim, []

    def on_step(self, step: Step) -> None:
        gt, sim, p = step.gt, self.sim, self.pilot
        if not self.from_s - 1e-6 <= gt.time_s <= self.until_s + 1e-6:  # the step at from_s is in (0.5 s is 15 steps of 1/30 s)
            return
        arb, c = p.arbitration, step.controls
        sc, car = sim.scenario, sim.config.vehicle
        in_path, in_lane = nearest_in_path(sim.track, sc, gt, car), nearest_in_lane(sim.track, sc, gt, car)
        looking = "pass" if p.pass_perception is not None and p.looking_through() is p.pass_perception else "lane"
        self.rows.append([
            _num(gt.time_s), _num(gt.progress_m), _num(gt.lateral_offset_m), _num(math.degrees(gt.heading_error_rad), 2),
            _num(gt.speed_mps), _num(gt.lane_curvature_inv_m, 4), _num(c.steering), _num(c.throttle), _num(c.brake),
            str(gt.collision_index),
            "" if in_path is None else str(in_path.index), "" if in_path is None else _num(in_path.distance_m),
            "" if in_lane is None else str(in_lane.index), "" if in_lane is None else _num(in_lane.distance_m),
            looking, *_reading(p.estimate), *_reading(p.lane_reading), *_reading(p.other_lane_reading),
            p.state, _num(arb.weight), str(int(arb.passing)), str(int(p.holding)), str(int(p.mirrored)),
            str(int(p.holding_inward)), str(int(arb.creeping)), str(int(arb.blocked)), _num(arb.pass_end_m - arb.odometer_m),
            str(int(arb.sighted)), _num(arb.last_sighting_ahead_m), _num(arb.lead_mps), _num(p.policy.distance_m), _num(p.policy.cap_mps),
        ])  # fmt: skip

    def close(self) -> None:
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(TRACE_COLUMNS)
        w.writerows(self.rows)
        atomic_write_text(self.path, buf.getvalue())
