"""The camera-only avoiding pilot: cloned steering that passes obstacles, and the camera warning as the speed's input.

A pilot folder (kind ``agv-camera``) holds

- ``agv_pilot.json`` — the card: format, the parts' sub-folders, the speed policy, the arbitration;
- ``steering/`` — a PilotNet model folder (``drivelab train``) cloned from the avoiding expert's
  recordings with obstacles (:func:`drivelab.agv.record.record_scenarios`): it steers around
  what blocks the lane (and, without ``lane/``, back);
- ``lane/`` (optional) — a PilotNet cloned from the same recordings' lane-following rows (and, with ``train-pilot
  --lane-returns``, their returns to the lane after a pass: :func:`drivelab.agv.record.split_returning`):
  it drives whenever no obstacle is being passed and brings the car back to its lane center
  after a pass (see :class:`Arbitration`); on the mirrored frame, where the other lane looks like
  its own, it holds the other lane while the pass goes on (``pass_steering``), nearer the car's own lane once only the
  lane wait keeps the pass on (``hold_inward_m``: the mirrored frame seen from a viewpoint moved away from that lane);
- ``pass_perception/`` (optional) — a second perception model, looked through from a pass's start until the
  return is over (:attr:`Arbitration.returning`): one trained on the pilot's own drives off its lane
  (``drivelab agv train-perception --recordings``), where the first one, trained on the expert's poses, sees obstacles
  that are not there; the first stays in charge in the lane, where it misses less; one that also reads the car's own
  lane (``obstacle-net-v2``) holds a pass on while that lane is taken (``lane_wait_m``: the next group of a blocked
  lane is passed in the same go), lets a pass that stood half-way round creep on while it reads the other lane
  free (``unstick_s``), and keeps one that stood before a blocked road, the other lane read taken, waiting
  (``wait_when_blocked``);
- ``perception/`` — an obstacle perception model (:mod:`drivelab.agv.perception`) whose
  in-path estimate and distance drive the speed: :class:`SpeedPolicy` caps the speed so the car
  can always stop ``gap_m`` before an obstacle that stays in its path (a blocked road: it
  stops and waits; a slower car: it follows, the cap settling where the gap holds), and brakes
  in the protective field of :class:`~drivelab.driving.warning.WarningLogic`. An obstacle the
  steering has moved away from leaves the path, and the cap lifts.

Why two steering networks: one frame cannot tell the plateau of a pass (the obstacle beside the
car, already out of the camera's view: hold the other lane) from the start of the return (the
obstacle behind: steer back) — both show the other lane and no obstacle, with labels 0 and
"steer back". A network trained on both learns their average and returns slowly (19 s median
after a pass, measured). The lane network has never seen the other lane as a place to stay, so
it steers back; the pilot switches to it once the obstacle it saw is dead-reckoned behind the car.
The avoiding network has the same trouble on the plateau (it began to steer back beside a stopped
car: a side-swipe), so by default it only swerves; from when the obstacle has left the camera's
path the lane network holds the other lane on the mirrored frame, and the perception looks at that
frame too (in the unmirrored other lane it saw obstacles that were not there).
Why a slower car is followed, not passed: one frame cannot tell it from a stopped car either, so
the avoiding network is trained without ``slow_vehicle`` rows (it swerves for any car in the
lane), and the arbitration hands it the steering only for an obstacle whose sighted positions
stand still; a moving one is followed by the lane network under the speed cap, as the expert does.

All parts look at the center frame only: :meth:`CameraAvoidingPilot.act` hands its parts an
observation holding just that frame, the speed and the time, so none can read the
simulator's ground truth. Every file is JSON or safetensors; loading executes nothing.
"""

from __future__ import annotations

import functools
import json
import math
import os
from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields
from pathlib import Path

import numpy as np

from drivelab import _validate as v
from drivelab.agv.perception import PerceptionEstimator
from drivelab.cloning.pilot import ModelPilot, SteeringModel
from drivelab.data.augment import shift_viewpoint
from drivelab.driving.pilots import PilotKind, PilotOptions
from drivelab.driving.speed import split_throttle
from drivelab.driving.warning import ObstacleEstimate, WarningLogic
from drivelab.errors import FileFormatError, MissingFileError
from drivelab.sim.camera import Camera, CameraConfig
from drivelab.types import MPH_TO_MPS, Controls, Observation

PILOT_FORMAT = "drivelab-agv-camera-pilot"
#: 2 added the optional lane network and the arbitration, 3 the arbitration's pass_steering, 4 the speed's pass_gap_m,
#: 5 the arbitration's stopped_lead_mps, 6 the optional pass perception and the arbitration's return_m, pass_perception_from,
#: 7 the arbitration's lane_wait_m, 8 the speed's follow_gap_m and follow_time_gap_s, 9 the arbitration's unstick_s (and
#: avoid_from_m 17 m, was 20) and the speed's creep_gap_m and creep_mps, 10 the arbitration's wait_when_blocked (and
#: min_lead_mps 0.3, was 0.8) and the speed's stand_at_zero_cap, 11 the arbitration's creep_until_passed and the speed's
#: reset_integral_standing, 12 the arbitration's hold_inward_m and hold_inward_confirm; older folders still load, as they were measured
PILOT_FORMAT_VERSION = 12
PILOT_CARD = "agv_pilot.json"
STEERING_DIR, PERCEPTION_DIR, LANE_DIR, PASS_PERCEPTION_DIR = "steering", "perception", "lane", "pass_perception"


@dataclass(frozen=True)
class SpeedPolicyConfig:
    """How the camera's obstacle estimate limits the speed."""

    gap_m: float = 3.0  #: stand this far (front bumper to obstacle) before an obstacle that stays in the path
    #: ... or this far while a standing obstacle is being passed (the avoiding network swerving, or the other lane held).
    #: Swerving, the camera sees it at an angle and reads it nearer than it is (2.2-3.3 m for 4.9-5.0 m, traced), and a
    #: car the cap stops half-way out can no longer steer; a smaller gap lets it creep on and round. But a blocked road
    #: is judged standing too: at 1 m the held-out runs hit it in 3 of 10 (tuning runs: 0 of 10), so the default is the gap
    pass_gap_m: float = 3.0
    decel_mps2: float = 2.0  #: the cap lets the car stop within the distance left at this deceleration ...
    time_gap_s: float = 1.0  #: ... and keeps this time gap to it
    #: behind a car the arbitration has fitted moving, the gap and time gap are these, the expert's: following 3 m + 1 s
    #: behind (4.5-5 m at 1.8 m/s), closer than the expert's drives the perception learned from, the camera lost the car
    #: at 4.8 m and the cap lifted into it (held-out track 10033)
    follow_gap_m: float = 5.0
    follow_time_gap_s: float = 1.5
    #: a pass that has stood with the other lane read free (:attr:`Arbitration.creeping`) goes on to this gap, no faster
    #: than ``creep_mps``: the car stood yawed half-way out, 0.1-0.2 m short of clear, and only moving on steers it round
    creep_gap_m: float = 1.0
    creep_mps: float = 1.0
    hold_s: float = 0.6  #: an in-path estimate that drops out is kept this long, its distance dead-reckoned
    max_opening_mps: float = 3.0  #: the estimated distance may grow at most this fast (a lead driving away)
    kp: float = 0.1  #: throttle per mph of speed error (drive.py's)
    ki: float = 0.002  #: per frame (drive.py's); the integral is held while the cap brakes
    brake_gain: float = 0.5  #: brake per m/s above the cap
    #: below a cap of 0.05 m/s the car stands, brakes held. False (before card version 10): the PI took it as a target of
    #: 0, and its integral, held while the cap brakes, gave a standing car 0.45 of throttle: it rocked forward at up to
    #: 0.1-0.4 m/s, and crept into obstacles that the camera, that close, read 3 m away when they were 0-1 m (held out)
    stand_at_zero_cap: bool = True
    #: the integral is cleared while the brakes are held full on a car standing (below 0.1 m/s: the protective field, a
    #: wait, a cap of 0); a full brake at speed keeps it (following needs it). False (before card version 11): it was
    #: held, and a creep that raised the cap to 1 m/s got 0.68 of throttle at once (an integral of 233 after 7 s at
    #: 3.5 m/s), lurching forward from where the car stood close before an obstacle
    reset_integral_standing: bool = True

    def __post_init__(self) -> None:
        o = "SpeedPolicyConfig"
        positive = ("gap_m", "pass_gap_m", "decel_mps2", "time_gap_s", "follow_gap_m", "follow_time_gap_s", "creep_gap_m", "creep_mps")
        for f in (*positive, "max_opening_mps", "brake_gain"):
            v.positive(o, f, getattr(self, f))
        if self.creep_gap_m > self.pass_gap_m:  # a creep that backs off
            raise ValueError(f"{o}.creep_gap_m ({self.creep_gap_m}) must not exceed pass_gap_m ({self.pass_gap_m})")
        for f in ("hold_s", "kp", "ki"):
            v.non_negative(o, f, getattr(self, f))


def _settings(cls: type, raw: object, key: str, path: str | os.PathLike[str]):  # noqa: ANN202 - a dataclass of cls
    if not isinstance(raw, dict):
        raise FileFormatError(path, f"field {key!r} must be an object, got {type(raw).__name__}")
    known = {f.name for f in fields(cls)}
    unknown = sorted(set(raw) - known)
    if unknown:
        raise FileFormatError(path, f"field {key!r} has unknown settings {unknown}; known: {sorted(known)}")
    try:
        return cls(**raw)
    except (TypeError, ValueError) as e:
        raise FileFormatError(path, f"field {key!r}: {e}") from None


PASS_STEERING = ("avoid", "avoid-hold", "hold")
PASS_PERCEPTION_FROM = ("pass", "hold")


@dataclass(frozen=True)
class ArbitrationConfig:
    """When the avoiding network steers and when the lane network does."""

    #: in-path sightings this close are fitted ... (20 m until card version 9: from 19-20 m the camera's distances to a
    #: car moving at 2 m/s fell by 0.4 m/s, and the first fit judged it standing; passed, it was hit on the way back in 4
    #: of 20 held-out runs once the lane network had learned to come back quickly)
    avoid_from_m: float = 17.0
    judge_s: float = 1.0  #: ... for this long; a standing obstacle then hands the steering to the avoiding network ...
    #: ... (slower than this, by the fit: standing; faster: a car to follow, the lane network keeps steering). 0.8 until
    #: card version 10: fitted over 1 s, standing obstacles spread +-1.3 m/s (sd, 86 tuning runs), and 2 of 17 slower cars
    #: (1.5 m/s) fitted 0.55-0.65 and were passed as standing (on held-out tracks, one fitted 0.57 was hit on the way back).
    #: A standing obstacle fitted faster is followed until a fit over the longer window drops below ``stopped_lead_mps``:
    #: 0.2-2.9 s later, 5-13 m before it (tuning runs). Slower cars fitted below 0.3 are still passed (held out: 0.26)
    min_lead_mps: float = 0.3
    #: a car once fitted faster than ``min_lead_mps`` is judged standing (to be passed) only when the fit drops below this:
    #: the fit is noisy, and over a long follow one low fit (0.79 m/s for a 1.6 m/s car, traced) started a pass round a
    #: car that kept moving, which then ended beside it
    stopped_lead_mps: float = 0.3
    pass_length_m: float = 9.0  #: ... until the car is this far beyond where it was last seen (its length + the car's)
    blend_s: float = 0.5  #: the hand-over, either way, is a linear blend over this long
    lead_window_s: float = 2.0  #: the fit's window
    new_obstacle_m: float = 2.0  #: a sighting this far from the last one's position is another obstacle (the next cone)
    #: what steers a pass: ``avoid`` (the avoiding network throughout), ``avoid-hold`` (the avoiding network while the
    #: obstacle is in the camera's path, then the lane network on the mirrored frame, which keeps the other lane), or
    #: ``hold`` (the mirrored lane network throughout the pass)
    pass_steering: str = "avoid-hold"
    #: ``avoid-hold`` holds once the obstacle is out of the path *and* its last sighting is this close ahead: the car
    #: has swerved, not lost sight of it for a few frames farther out
    hold_within_m: float = 9.0
    #: with a pass perception: it looks from the pass's start (``pass``) or from when the other lane is held (``hold``) ...
    #: ``pass``: swerving, the car stands yawed ~20 deg half-way out, laterally clear, where the first perception still saw
    #: the obstacle in its path at 1-3 m and the car stood until the time limit (tuning runs: 3 such runs against 6 of ``hold``)
    pass_perception_from: str = "pass"
    return_m: float = 15.0  #: ... until the car is this far beyond the pass's end (odometer): the way back and a little more
    #: with a perception that reads the car's own lane (obstacle-net-v2): a pass does not end while that perception, looking
    #: at the unmirrored frame, reads the lane the car would return to as taken (an obstacle ahead or beside), and lasts
    #: this far (odometer) beyond the last such reading — about the car's length: the reading clears once the rear reaches
    #: the last obstacle's near edge. Returning into the next group of a blocked lane 5-25 m ahead, the car met it yawed
    #: 20-30 deg and stood before it (7 of the 8 runs that stood, held out). Only whether, not where: read from the other
    #: lane, its distance was 3-5 m for cones 9-18 m ahead (traced). 0: off
    lane_wait_m: float = 4.5
    #: with a perception that reads lanes: a pass whose car has stood this long (below :data:`STAND_MPS`) while that
    #: perception read the *other* lane free (its lane head on the mirrored frame) on every frame creeps on
    #: (:attr:`Arbitration.creeping`, the speed's ``creep_gap_m``) until the other lane reads taken, the obstacle is no
    #: longer sighted in the path (the car is round it; with ``creep_until_passed``, and reached) or the pass ends.
    #: Swerving late round a box set toward the other lane, the car stood yawed ~20 deg, 0.1-0.2 m short of clear, the
    #: pass gap holding it 3.7 m before the box until the time limit (held out: 3 of the 4 runs that stood); the other
    #: lane read 0.04 there, and 0.94-1.00 before a blocked road, where the car must stay. 0: off
    unstick_s: float = 1.0
    #: a creep whose obstacle the camera no longer sights goes on until the car has reached where it was last sighted
    #: (dead-reckoned): it began standing close before it, where the camera sees little. False (before card version 11):
    #: it ended 0.3 s after the last sighting (:attr:`Arbitration.sighted`); found in review: after a wait the camera had
    #: often lost the obstacle already, so the creep ended at once and the cap lifted to the set speed 2.5 m before it
    creep_until_passed: bool = True
    #: with a perception that reads lanes and ``unstick_s`` > 0: a pass that stood and read the other lane taken too (a
    #: blocked road) waits (:attr:`Arbitration.blocked`: the car stands, brakes held, and ``avoid-hold`` does not begin
    #: to hold the other lane) until that lane has read free for ``unstick_s`` and the car creeps on. Standing 2.5 m
    #: before a blocked road, the camera, which sees little that close, lost the obstacles (p 0.2-0.5 for 7 s): the cap
    #: lifted after 0.6 s unseen, the hold began, and the car drove into them (tuning track 10013, held-out 10030); the
    #: other lane read taken all along
    wait_when_blocked: bool = True
    #: a held pass that goes on only for the lane wait (:attr:`Arbitration.lane_waiting`: the car is ``pass_length_m``
    #: beyond its last sighting, the obstacle behind) holds the other lane this much nearer its own lane: the mirrored
    #: lane network steers from a viewpoint moved this far away from the car's lane (a flat-ground viewpoint shift,
    #: :func:`drivelab.data.augment.shift_viewpoint`), so the car ends up that much nearer it; the lane wait then reads
    #: the car's lane on the unmirrored frame from that viewpoint too, where the hold had kept the car (from 2.7 m out,
    #: traced, the lane head read it taken 0 m ahead on every frame and the pass never ended). Without it the hold keeps
    #: the other lane's center (3.7 m out; 3.77 traced) where the expert keeps 2.3 m, and the way back from there was the
    #: slowest (10034, 5.5 s). Obstacles reach at most 1.42 m from the lane's center toward the other lane (a stopped car 0.3 m
    #: off and yawed 0.1 rad; a box: 1.26; a taper's inner cone: 1.2), so 1.0 m nearer leaves the body (0.9 m half
    #: width) at least 0.38 m clear of the next group's. 0 (before card version 12): off
    hold_inward_m: float = 1.0
    #: from that moved viewpoint a reading of the car's lane taken counts for the lane wait only as the ``n``-th in a row:
    #: after the last group had passed, it read that lane taken 0-6 m ahead in runs of 1-2 frames every ~0.5 s, and the
    #: pass went on 6 s (10034, seed 20001, traced); a group truly there reads taken for many frames in a row
    hold_inward_confirm: int = 3

    def __post_init__(self) -> None:
        o = "ArbitrationConfig"
        for f in ("avoid_from_m", "judge_s", "pass_length_m", "lead_window_s", "new_obstacle_m", "hold_within_m"):
            v.positive(o, f, getattr(self, f))
        for f in ("blend_s", "min_lead_mps", "stopped_lead_mps", "return_m", "lane_wait_m", "unstick_s", "hold_inward_m"):
            v.non_negative(o, f, getattr(self, f))
        if self.stopped_lead_mps > self.min_lead_mps:
            raise ValueError(f"{o}.stopped_lead_mps ({self.stopped_lead_mps}) must not exceed min_lead_mps ({self.min_lead_mps})")
        if self.pass_steering not in PASS_STEERING:
            raise ValueError(f"ArbitrationConfig.pass_steering must be one of {PASS_STEERING}, got {self.pass_steering!r}")
        if self.pass_perception_from not in PASS_PERCEPTION_FROM:
            raise ValueError(
                f"ArbitrationConfig.pass_perception_from must be one of {PASS_PERCEPTION_FROM}, got {self.pass_perception_from!r}"
            )
        if isinstance(self.hold_inward_confirm, bool) or not isinstance(self.hold_inward_confirm, int) or self.hold_inward_confirm < 1:
            raise ValueError(f"{o}.hold_inward_confirm must be an integer >= 1, got {self.hold_inward_confirm!r}")
        if self.judge_s > self.lead_window_s:
            raise ValueError(f"ArbitrationConfig.judge_s ({self.judge_s}) must not exceed lead_window_s ({self.lead_window_s})")


#: a car slower than this stands (for :attr:`ArbitrationConfig.unstick_s`)
STAND_MPS = 0.1


class Arbitration:
    """The avoiding network's share of the steering, in [0, 1], from the camera's in-path sightings and odometry.

    Each sighting places the obstacle on the road (odometer + estimated distance). Once sightings
    span ``judge_s``, a straight-line fit of those positions says whether it stands: a standing
    obstacle engages the avoiding network until the car is ``pass_length_m`` beyond it (later
    sightings while passing — the next cone of a taper — only extend the pass: the fit is not
    trusted once the car swerves, when farther obstacles come into the path and the nearest seems
    to run away). A car moving faster than ``min_lead_mps`` is followed, as the expert does: the
    lane network steers and the speed cap keeps the gap; it is passed only once the fit says it
    has stopped (below ``stopped_lead_mps``). A perception that reads the car's own lane holds a pass
    on while the lane the car would return to is taken ahead (the next group of a blocked lane):
    the expert plans one pass round both, and so does the pilot. A pass that stands while the other lane reads free
    creeps on (``unstick_s``); one that stands while it reads taken waits (``wait_when_blocked``: a blocked road).
    """

    def __init__(self, config: ArbitrationConfig) -> None:
        self.config = config
        self.reset()

    def reset(self) -> None:
        self.odometer_m = 0.0
        self.weight = 0.0
        self.lead_mps: float | None = None  #: the fitted speed of the obstacle being approached (None: not judged yet)
        self.pass_end_m = -math.inf  #: the odometer reading at which the pass is over
        self._sighted_end_m = -math.inf  # ... by the sightings alone (the lane wait may extend it)
        self._seen: list[tuple[float, float]] = []  # (time s, position in odometer m) of the current obstacle
        self._moving = False  # the current obstacle has been fitted faster than min_lead_mps
        self._time_s: float | None = None
        self._stood_free_s = 0.0  # how long the car has stood in this pass with the other lane read free
        self.creeping = False  #: the pass stood with the other lane read free, and creeps on (the speed's creep gap)
        #: the pass stood and read the other lane taken, and has not crept on since: the road is blocked, the car waits
        #: (``wait_when_blocked``)
        self.blocked = False

    @property
    def passing(self) -> bool:
        return self.odometer_m < self.pass_end_m

    @property
    def following(self) -> bool:
        """The obstacle being approached has been fitted moving (a car to follow) and no pass is on."""
        return self._moving and not self.passing

    @property
    def lane_waiting(self) -> bool:
        """The pass goes on only for the lane wait: the car is beyond where its sightings alone would have ended it."""
        return self.passing and self.odometer_m >= self._sighted_end_m

    @property
    def returning(self) -> bool:
        """A pass is on or ended less than ``return_m`` ago (odometer): the car may still be off its lane, yawed."""
        return self.odometer_m < self.pass_end_m + self.config.return_m

    @property
    def last_sighting_ahead_m(self) -> float:
        """How far ahead of the car the current obstacle was when last sighted, dead-reckoned (inf: none)."""
        return self._seen[-1][1] - self.odometer_m if self._seen else math.inf

    @property
    def sighted(self) -> bool:
        """An obstacle within ``avoid_from_m`` was in the camera's path in the last 0.3 s."""
        return bool(self._seen) and self._time_s is not None and self._time_s - self._seen[-1][0] <= 0.3

    def _fit_lead(self) -> float | None:
        seen = self._seen
        if len(seen) < 3 or seen[-1][0] - seen[0][0] < self.config.judge_s:
            return None
        t, pos = np.asarray(seen).T
        t = t - t.mean()
        return float((t * (pos - pos.mean())).sum() / (t * t).sum())

    def update(
        self,
        estimate: ObstacleEstimate,
        speed_mps: float,
        time_s: float,
        lane: ObstacleEstimate | None = None,
        other_lane: ObstacleEstimate | None = None,
    ) -> float:
        """One step: the in-path ``estimate`` and, from a perception that reads them, the car's own ``lane`` (read taken,
        it keeps a pass on until ``lane_wait_m`` beyond) and the ``other_lane`` (read free while the pass stands, the car
        creeps on; read taken, it waits: :attr:`blocked`; None: not read this step)."""
        cfg = self.config
        dt = 0.0 if self._time_s is None else max(time_s - self._time_s, 0.0)
        self._time_s = time_s
        self.odometer_m += max(speed_mps, 0.0) * dt
        if estimate.in_path and estimate.distance_m <= cfg.avoid_from_m:
            pos = self.odometer_m + estimate.distance_m
            if self._seen and abs(pos - self._seen[-1][1]) > cfg.new_obstacle_m:  # another obstacle
                self._seen, self._moving = [], False
            self._seen.append((time_s, pos))
            while time_s - self._seen[0][0] > cfg.lead_window_s:
                self._seen.pop(0)
            if self.passing:
                self._sighted_end_m = max(self._sighted_end_m, pos + cfg.pass_length_m)
                self.pass_end_m = max(self.pass_end_m, self._sighted_end_m)
            else:
                self.lead_mps = self._fit_lead()
                if self.lead_mps is not None:
                    if self.lead_mps < (cfg.stopped_lead_mps if self._moving else cfg.min_lead_mps):
                        self.pass_end_m = self._sighted_end_m = pos + cfg.pass_length_m
                    self._moving = self._moving or self.lead_mps >= cfg.min_lead_mps
        if lane is not None and lane.in_path and self.passing and cfg.lane_wait_m > 0:
            self.pass_end_m = max(self.pass_end_m, self.odometer_m + cfg.lane_wait_m)
        self._unstick(speed_mps, dt, other_lane)
        goal = 1.0 if self.passing else 0.0
        step = 1.0 if cfg.blend_s == 0 else dt / cfg.blend_s
        self.weight = min(goal, self.weight + step) if goal > self.weight else max(goal, self.weight - step)
        return self.weight

    def _unstick(self, speed_mps: float, dt: float, other_lane: ObstacleEstimate | None) -> None:
        cfg = self.config
        taken = other_lane is not None and other_lane.in_path
        # the wait ends with the creep: without one (unstick_s 0) it would never end
        self.blocked = self.passing and cfg.wait_when_blocked and cfg.unstick_s > 0 and (self.blocked or taken)
        round_it = self.creeping and not self.sighted and (not cfg.creep_until_passed or self.last_sighting_ahead_m <= 0.0)
        if not self.passing or cfg.unstick_s == 0 or taken or round_it:
            # the other lane taken, or the obstacle out of the path (the car is round it): the pass gap holds again
            self._stood_free_s, self.creeping = 0.0, False
        elif not self.creeping:
            standing_free = other_lane is not None and speed_mps < STAND_MPS
            self._stood_free_s = self._stood_free_s + dt if standing_free else 0.0
            self.creeping = self._stood_free_s >= cfg.unstick_s
            self.blocked = self.blocked and not self.creeping  # read free for unstick_s: the way is open after all


class SpeedPolicy:
    """Set speed, capped by the distance to the obstacle in the path: ``min(√(2·a·(d − gap)), (d − gap)/τ)``."""

    def __init__(self, config: SpeedPolicyConfig, set_mps: float) -> None:
        self.config, self.set_mps = config, set_mps
        self.reset()

    def reset(self) -> None:
        self.distance_m = math.inf  #: the tracked distance to the obstacle in the path (inf: none)
        self._seen_s: float | None = None
        self._time_s: float | None = None
        self.integral = 0.0
        self.cap_mps = math.inf

    def track(self, estimate: ObstacleEstimate, speed_mps: float, time_s: float) -> float:
        """The tracked distance: the estimate, no faster-growing than a lead could drive away; dead-reckoned when it drops out."""
        cfg = self.config
        dt = 0.0 if self._time_s is None else max(time_s - self._time_s, 0.0)
        self._time_s = time_s
        prev = self.distance_m - speed_mps * dt if math.isfinite(self.distance_m) else math.inf
        if estimate.in_path and math.isfinite(estimate.distance_m):
            d = estimate.distance_m
            if math.isfinite(prev):
                d = min(d, prev + (speed_mps + cfg.max_opening_mps) * dt)
            self.distance_m, self._seen_s = max(d, 0.0), time_s
        elif self._seen_s is not None and time_s - self._seen_s <= cfg.hold_s and math.isfinite(prev):
            self.distance_m = max(prev, 0.0)
        else:
            self.distance_m, self._seen_s = math.inf, None
        return self.distance_m

    def controls(
        self,
        speed_mps: float,
        stop: bool,
        passing: bool = False,
        following: bool = False,
        creeping: bool = False,
        blocked: bool = False,
    ) -> tuple[float, float]:
        """(throttle, brake) toward the capped set speed; ``stop`` (the protective field) and ``blocked`` (the road, the
        car waits before it) brake fully; ``passing``: a standing obstacle is being passed (the gap is ``pass_gap_m``;
        ``creeping`` too: ``creep_gap_m``, at most ``creep_mps``); ``following``: a moving car (``follow_gap_m``,
        ``follow_time_gap_s``)."""
        cfg = self.config
        creeping = creeping and passing
        if following and not passing:
            gap, tau = cfg.follow_gap_m, cfg.follow_time_gap_s
        else:
            gap, tau = (cfg.creep_gap_m if creeping else cfg.pass_gap_m if passing else cfg.gap_m), cfg.time_gap_s
        room = self.distance_m - gap
        cap = math.inf if not math.isfinite(room) else max(0.0, min(math.sqrt(2 * cfg.decel_mps2 * max(room, 0.0)), room / tau))
        if creeping:
            cap = min(cap, cfg.creep_mps)
        self.cap_mps = 0.0 if blocked else cap
        target = min(self.set_mps, cap)
        if stop or blocked or (cfg.stand_at_zero_cap and target < 0.05):
            return self._stand(speed_mps)
        err_mph = (target - speed_mps) / MPH_TO_MPS
        if target < self.set_mps and speed_mps > target + 0.1:  # the cap brakes: hold the integral
            if target < 0.05:
                return self._stand(speed_mps)
            return 0.0, min(1.0, cfg.brake_gain * (speed_mps - target))
        integral = max(self.integral + err_mph, 0.0)
        # the integral does not grow while the throttle is saturated (it always unwinds); it still grows while the cap
        # holds the car below the set speed, which following a slower car needs
        if err_mph < 0 or cfg.kp * err_mph + cfg.ki * integral <= 1.0:
            self.integral = integral
        return split_throttle(cfg.kp * err_mph + cfg.ki * self.integral)

    def _stand(self, speed_mps: float) -> tuple[float, float]:
        if self.config.reset_integral_standing and speed_mps < STAND_MPS:
            self.integral = 0.0
        return 0.0, 1.0


@dataclass(frozen=True)
class PilotCard:
    path: str
    steering: str
    perception: str
    speed: SpeedPolicyConfig
    raw: dict
    lane: str | None = None  #: the lane network's sub-folder (None: the avoiding network steers throughout)
    arbitration: ArbitrationConfig = ArbitrationConfig()
    pass_perception: str | None = None  #: the pass perception's sub-folder (None: one perception throughout)

    @classmethod
    def read(cls, path: str | os.PathLike[str]) -> PilotCard:
        p = Path(path)
        try:
            raw = json.loads(p.read_text())
        except FileNotFoundError:
            raise MissingFileError(p, f"missing: an agv-camera pilot folder needs {PILOT_CARD}") from None
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise FileFormatError(p, f"not valid JSON ({e})") from None
        if not isinstance(raw, dict):
            raise FileFormatError(p, "expected a JSON object")
        if raw.get("format") != PILOT_FORMAT:
            raise FileFormatError(p, f"field 'format' is {raw.get('format')!r}, expected {PILOT_FORMAT!r}")
        version = raw.get("format_version")
        if not isinstance(version, int) or not 1 <= version <= PILOT_FORMAT_VERSION:
            raise FileFormatError(p, f"field 'format_version' must be an integer 1-{PILOT_FORMAT_VERSION}, got {version!r}")
        parts: dict[str, str | None] = {}
        for key, default in (("steering", STEERING_DIR), ("perception", PERCEPTION_DIR), ("lane", None), ("pass_perception", None)):
            sub = raw.get(key, default)
            if sub is None and default is None:
                parts[key] = None
                continue
            if not isinstance(sub, str) or Path(sub).is_absolute() or ".." in Path(sub).parts or not sub:
                raise FileFormatError(p, f"field {key!r} must name a sub-folder of the pilot folder, got {sub!r}")
            parts[key] = sub
        spd = raw.get("speed", {})
        if version < 4 and isinstance(spd, dict) and "pass_gap_m" not in spd:  # before pass_gap_m: one gap throughout
            spd = {**spd, "pass_gap_m": spd.get("gap_m", SpeedPolicyConfig.gap_m)}
        if version < 8 and isinstance(spd, dict):  # before the follow gap: one gap throughout (what a card says wins)
            spd = {
                "follow_gap_m": spd.get("gap_m", SpeedPolicyConfig.gap_m),
                "follow_time_gap_s": spd.get("time_gap_s", SpeedPolicyConfig.time_gap_s),
                **spd,
            }
        if version < 10 and isinstance(spd, dict):  # before: a cap of 0 was the PI's target
            spd = {"stand_at_zero_cap": False, **spd}
        if version < 11 and isinstance(spd, dict):  # before: the integral was held while the car stood
            spd = {"reset_integral_standing": False, **spd}
        speed = _settings(SpeedPolicyConfig, spd, "speed", p)
        arb = raw.get("arbitration", {})
        if version < 3 and isinstance(arb, dict) and "pass_steering" not in arb:  # before the hold: the avoiding network passed
            arb = {**arb, "pass_steering": "avoid"}
        if version < 5 and isinstance(arb, dict) and "stopped_lead_mps" not in arb:  # before the hysteresis: one threshold
            arb = {**arb, "stopped_lead_mps": arb.get("min_lead_mps", 0.8)}
        if version < 7 and isinstance(arb, dict) and "lane_wait_m" not in arb:  # before the lane's reading: no such wait
            arb = {**arb, "lane_wait_m": 0.0}
        if version < 9 and isinstance(arb, dict):  # before the creep: a pass that stood, stood; and sightings fitted from 20 m
            arb = {"unstick_s": 0.0, "avoid_from_m": 20.0, **arb}
        if version < 10 and isinstance(arb, dict):  # before the wait: a blocked road was held only by the speed cap;
            arb = {"wait_when_blocked": False, "min_lead_mps": 0.8, **arb}  # and standing below 0.8 m/s
        if version < 11 and isinstance(arb, dict):  # before: a creep ended once the obstacle was no longer sighted
            arb = {"creep_until_passed": False, **arb}
        if version < 12 and isinstance(arb, dict):  # before: the hold kept the other lane's center throughout
            arb = {"hold_inward_m": 0.0, "hold_inward_confirm": 1, **arb}
        arbitration = _settings(ArbitrationConfig, arb, "arbitration", p)
        return cls(os.fspath(p), parts["steering"], parts["perception"], speed, raw, parts["lane"], arbitration, parts["pass_perception"])  # type: ignore[arg-type]


def write_pilot_card(
    folder: str | os.PathLike[str],
    speed: SpeedPolicyConfig | None = None,
    extra: dict | None = None,
    lane: bool = False,
    arbitration: ArbitrationConfig | None = None,
    pass_perception: bool = False,
) -> Path:
    """``agv_pilot.json``; ``lane``: the folder has a lane network in ``lane/``; ``pass_perception``: a pass perception in
    ``pass_perception/``."""
    from drivelab._io import atomic_write_text

    doc = {
        "format": PILOT_FORMAT,
        "format_version": PILOT_FORMAT_VERSION,
        "steering": STEERING_DIR,
        "perception": PERCEPTION_DIR,
        "lane": LANE_DIR if lane else None,
        "pass_perception": PASS_PERCEPTION_DIR if pass_perception else None,
        "speed": asdict(speed or SpeedPolicyConfig()),
        "arbitration": asdict(arbitration or ArbitrationConfig()),
        **(extra or {}),
    }
    path = Path(folder) / PILOT_CARD
    atomic_write_text(path, json.dumps(doc, indent=2))
    return path


def is_pilot_folder(path: Path) -> bool:
    return (path / PILOT_CARD).is_file()


class CameraAvoidingPilot:
    """Cloned steering (PilotNet; with ``lane``, two of them, arbitrated) + the camera warning on the speed; center camera only."""

    cameras = ("center",)

    def __init__(
        self,
        steering: ModelPilot,
        perception: PerceptionEstimator,
        speed_mph: float = 9.0,
        config: SpeedPolicyConfig | None = None,
        name: str = "agv-camera",
        lane: ModelPilot | None = None,
        arbitration: ArbitrationConfig | None = None,
        pass_perception: PerceptionEstimator | None = None,
    ) -> None:
        self.steering, self.perception, self.lane, self.pass_perception = steering, perception, lane, pass_perception
        self.arbitration = Arbitration(arbitration or ArbitrationConfig())
        self.config = config or SpeedPolicyConfig()
        self.speed_mph, self.name = speed_mph, name
        self.policy = SpeedPolicy(self.config, speed_mph * MPH_TO_MPS)
        self.logic = WarningLogic()
        self.state = "clear"
        self.estimate = ObstacleEstimate(False)
        self.lane_reading: ObstacleEstimate | None = None  #: the car's own lane, as read this step (None: not read)
        self.other_lane_reading: ObstacleEstimate | None = None  #: the other lane, as read this step (None: not read)
        self._holding = self._mirror_view = self._inward = False
        self._lane_run = 0  # the inward hold's lane readings taken in a row
        self._rig_center: CameraConfig | None = None  # the drive's center camera (check_rig), for the inward hold's view
        self._camera: Camera | None = None

    @classmethod
    def load(cls, folder: str | os.PathLike[str], speed_mph: float = 9.0, backend: str = "auto") -> CameraAvoidingPilot:
        d = Path(folder)
        card = PilotCard.read(d / PILOT_CARD)
        steering_dir, perception_dir = d / card.steering, d / card.perception
        lane_dir = None if card.lane is None else d / card.lane
        pass_dir = None if card.pass_perception is None else d / card.pass_perception
        subs = [(steering_dir, "a PilotNet model folder"), (perception_dir, "an obstacle perception model folder")]
        subs += [] if lane_dir is None else [(lane_dir, "the lane PilotNet model folder")]
        subs += [] if pass_dir is None else [(pass_dir, "the pass perception model folder")]
        for sub, what in subs:
            if not sub.is_dir():
                raise MissingFileError(sub, f"missing: {d / PILOT_CARD} names it as {what}")
        steering = ModelPilot(SteeringModel(steering_dir, backend), speed_mph)
        lane = None if lane_dir is None else ModelPilot(SteeringModel(lane_dir, backend), speed_mph)
        pass_perception = None if pass_dir is None else PerceptionEstimator(pass_dir)
        return cls(steering, PerceptionEstimator(perception_dir), speed_mph, card.speed, d.name, lane, card.arbitration, pass_perception)

    def check_rig(self, rig: Mapping[str, CameraConfig]) -> None:
        self.steering.check_rig(rig)
        if self.lane is not None:
            self.lane.check_rig(rig)
        self._rig_center, self._camera = rig.get("center"), None

    def _center_camera(self, frame: np.ndarray) -> Camera:
        """The camera the frames come from: the drive's (``check_rig``), else the one the lane network was trained on, else
        the Udacity rig's center camera; at the frame's size."""
        h, w = frame.shape[:2]
        if self._camera is None or (self._camera.height, self._camera.width) != (h, w):
            trained = None if self.lane is None else self.lane.card.camera
            conf = self._rig_center or (CameraConfig(**trained) if trained else CameraConfig())
            self._camera = Camera(conf if (conf.width_px, conf.height_px) == (w, h) else conf.resized(w, h))
        return self._camera

    def reset(self) -> None:
        self.steering.reset()
        if self.lane is not None:
            self.lane.reset()
        self.arbitration.reset()
        self.perception.reset()
        if self.pass_perception is not None:
            self.pass_perception.reset()
        self.policy.reset()
        self.logic.reset()
        self.state, self.estimate, self.lane_reading, self.other_lane_reading = "clear", ObstacleEstimate(False), None, None
        self._holding = self._mirror_view = self._inward = False
        self._lane_run = 0

    @property
    def holding(self) -> bool:
        """The pass holds the other lane: the lane network steers on the mirrored frame (``avoid-hold``, ``hold``)."""
        return self._holding

    @property
    def mirrored(self) -> bool:
        """Latched once the other lane is held with the obstacle out of the camera's path: while the pass is on, the
        perception looks at the mirrored frame."""
        return self._mirror_view

    @property
    def holding_inward(self) -> bool:
        """The hold steers from the viewpoint moved away from the car's lane (``hold_inward_m``): latched from when the pass
        first goes on only for the lane wait until the hold ends."""
        return self._inward

    def looking_through(self) -> PerceptionEstimator:
        """The perception in charge: the pass perception (if any) from the pass's start or hold until the return is over."""
        arb = self.arbitration
        if self.pass_perception is None or not arb.returning:
            return self.perception
        if arb.passing and arb.config.pass_perception_from == "hold" and not self._holding:
            return self.perception  # still swerving round what the lane's view shows
        return self.pass_perception

    def act(self, observation: Observation) -> Controls:
        # the parts see the center frame, the speed and the time: nothing of the simulator's ground truth
        frame, v_mps, t_s = observation.frame("center"), observation.speed_mps, observation.time_s
        seen = Observation(frames={"center": frame}, speed_mps=v_mps, time_s=t_s)
        arb = self.arbitration

        @functools.cache
        def mirrored() -> Observation:  # made only when a part looks at it, once a step (a frame copy)
            return Observation(frames={"center": np.ascontiguousarray(frame[:, ::-1])}, speed_mps=v_mps, time_s=t_s)

        # while the other lane is held, the perception looks at the mirrored frame too: there the other lane looks like
        # the car's own, as in the frames it was trained on (unmirrored, it saw obstacles in the empty other lane)
        # (from when the obstacle has left the unmirrored path: mirrored, the car still in its own lane is as unfamiliar)
        looking = self.looking_through()
        mirror = self._mirror_view and arb.passing
        self.estimate = looking.estimate(mirrored() if mirror else seen)
        # the car's own lane, from the unmirrored frame (the mirrored one shows it as the other lane); read while a pass is on
        lane = None
        reads_lane = arb.passing and getattr(looking, "reads_lane", False)  # a v1 model reads no lane
        counted = None  # the reading the lane wait counts
        if reads_lane and arb.config.lane_wait_m > 0:
            if mirror and self._inward:  # held nearer the lane: read it from where the hold had kept the car (traced:
                # from 2.7 m out the lane head read the car's own lane taken 0 m ahead on every frame, and the pass never ended)
                out = shift_viewpoint(frame, self._center_camera(frame), arb.config.hold_inward_m, 0.0)
                lane = looking.lane(Observation(frames={"center": out}, speed_mps=v_mps, time_s=t_s))
                self._lane_run = self._lane_run + 1 if lane.in_path else 0
                confirmed = self._lane_run >= arb.config.hold_inward_confirm
                counted = lane if confirmed or not lane.in_path else ObstacleEstimate(False)
            else:
                lane = counted = looking.lane(seen) if mirror else looking.lane_estimate
        if not (mirror and self._inward):
            self._lane_run = 0
        self.lane_reading = lane
        # the other lane (on the mirrored frame it is the car's own), read while a pass stands or creeps
        other = None
        if reads_lane and arb.config.unstick_s > 0 and (v_mps < STAND_MPS or arb.creeping):
            other = looking.lane_estimate if mirror else looking.lane(mirrored())
        self.other_lane_reading = other
        w = 1.0 if self.lane is None else arb.update(self.estimate, v_mps, t_s, counted, other)
        mode = arb.config.pass_steering if self.lane is not None else "avoid"
        if w == 0.0:
            self._holding = self._mirror_view = False
        elif arb.passing and (
            mode == "hold"
            or (
                mode == "avoid-hold"
                and not arb.sighted
                and not arb.blocked  # lost close ahead, not swerved round: the camera sees little that close
                and arb.last_sighting_ahead_m <= arb.config.hold_within_m
            )
        ):
            self._holding = True  # latched until the pass has blended out: the next cone of a taper does not swerve again
        self._mirror_view = self._mirror_view or (self._holding and arb.passing and not arb.sighted)
        inward_m = arb.config.hold_inward_m
        # latched like the hold: through the blend at the pass's end too, where the unshifted view would steer out again
        self._inward = self._holding and inward_m > 0.0 and (self._inward or arb.lane_waiting)
        steer = 0.0
        if w > 0.0:  # a network with no share is not run
            # held: the lane network on the mirrored frame sees the other lane as its own; its mirrored steering keeps it
            # (the plateau of a pass, which the avoiding network cannot tell from the way back)
            if self._holding:
                held = mirrored()
                if self._inward:  # on the mirrored frame the car's own lane is to the left: move the viewpoint right
                    view = shift_viewpoint(held.frame("center"), self._center_camera(frame), -inward_m, 0.0)
                    held = Observation(frames={"center": view}, speed_mps=v_mps, time_s=t_s)
                steer = -w * self.lane.act(held).steering  # type: ignore[union-attr]
            else:
                steer = w * self.steering.act(seen).steering
        if self.lane is not None and w < 1.0:
            steer += (1.0 - w) * self.lane.act(seen).steering
        self.state = self.logic.update(self.estimate, v_mps, t_s)
        self.policy.track(self.estimate, v_mps, t_s)
        stop = self.state == "stop" and math.isfinite(self.policy.distance_m)
        following = self.lane is not None and arb.following
        passing = arb.passing and w > 0.0
        throttle, brake = self.policy.controls(
            v_mps, stop, passing=passing, following=following, creeping=passing and arb.creeping, blocked=passing and arb.blocked
        )
        return Controls(throttle=throttle, steering=steer, brake=brake)


def load_pilot(path: Path, options: PilotOptions) -> CameraAvoidingPilot:
    return CameraAvoidingPilot.load(path, speed_mph=options.speed_mph, backend=options.backend)


PILOT_KIND = PilotKind(
    name="agv-camera",
    description="a camera-only avoiding pilot from drivelab agv train-pilot "
    "(agv_pilot.json + steering/ [+ lane/] + perception/ [+ pass_perception/])",
    recognizes=is_pilot_folder,
    load=load_pilot,
)
