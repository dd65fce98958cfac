"""Parts of the drive loop: the dashboard video, the Udacity-format recorder and the expert labellers; and the recipes
of the recorder and the avoiding labeller that episodes carry (:mod:`drivelab.driving.episodes`)."""

from __future__ import annotations

import math
import os
import shutil
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any

import cv2
import numpy as np

from drivelab.data.record import Recorder
from drivelab.driving.loop import BasePart, Step
from drivelab.driving.video import VideoWriter, dashboard
from drivelab.sim.avoidance import AvoidanceConfig, AvoidingDriver
from drivelab.sim.expert import ExpertConfig, ExpertDriver
from drivelab.sim.render import track_minimap
from drivelab.sim.simulator import Simulator
from drivelab.types import MPH_TO_MPS

if TYPE_CHECKING:
    from drivelab.driving.episodes import EpisodeContext


class ExpertLabelPart(BasePart):
    """Puts the expert's command for the current state into ``step.label`` (shown beside a pilot's own in the video).

    Put it before the parts that show or record labels. It leaves a label the pilot gave (the
    expert pilot's own, which knows its speed controller's state) as it is.
    """

    def __init__(self, config: ExpertConfig | None = None) -> None:
        self.config = config or ExpertConfig()
        self._driver: ExpertDriver | None = None

    def start(self, sim: Simulator) -> None:
        self._driver = ExpertDriver(sim.track, self.config, vehicle=sim.config.vehicle, dt_s=sim.config.dt_s)

    def on_step(self, step: Step) -> None:
        if step.label is None and self._driver is not None:
            step.label = self._driver.label(step.gt)


class AvoidingExpertLabelPart(BasePart):
    """Puts the avoiding expert's command for the current state into ``step.label``: what ``expert-avoid``, which knows
    the scenario's obstacles, would do from where the driving pilot has brought the car (DAgger's labels).

    Its plan is the one ``expert-avoid`` drives (built once per drive from the scenario), so from a late or weak swerve
    the label steers harder toward the planned offset. Only the steering is a clean label: the speed controller's state
    is the labeller's own, not the car's. It replaces any label the pilot gave (the lane expert's knows no obstacles).
    """

    def __init__(self, config: ExpertConfig | None = None, avoidance: AvoidanceConfig | None = None) -> None:
        self.config, self.avoidance = config or ExpertConfig(), avoidance or AvoidanceConfig()
        self._avoiding: AvoidingDriver | None = None

    def start(self, sim: Simulator) -> None:
        self._avoiding = AvoidingDriver(sim.track, self.config, vehicle=sim.config.vehicle, dt_s=sim.config.dt_s, avoidance=self.avoidance)

    def on_step(self, step: Step) -> None:
        if self._avoiding is not None:
            _, step.label = self._avoiding.act(step.gt, step.observation.scenario)


@dataclass(frozen=True)
class VideoRecipe:
    """A :class:`VideoPart` as an episode's part recipe (:mod:`drivelab.driving.episodes`); it gives back the video's path."""

    path: str
    cameras: tuple[str, ...] | None = None
    fps: float = 30.0

    def build(self, context: object) -> VideoPart:
        return VideoPart(self.path, list(self.cameras) if self.cameras else None, self.fps)

    def collect(self, part: object, context: object) -> str:
        return self.path


class VideoPart(BasePart):
    """Writes the dashboard (cameras, top-down view, track map, telemetry) to an H.264 MP4, every ``every``-th step."""

    def __init__(
        self,
        path: str | os.PathLike[str],
        cameras: list[str] | None = None,
        fps: float = 30.0,
        every: int = 1,
        warning: object | None = None,
        from_s: float = 0.0,
        until_s: float = math.inf,
    ) -> None:
        """``warning``: a :class:`drivelab.driving.warning.WarningPart` (put it before this part): its fields and state are drawn.
        ``from_s``, ``until_s``: the window of simulated time that is filmed (nothing is rendered for the video outside it;
        the drive itself goes on)."""
        self.path = path
        self.warning = warning
        self.from_s, self.until_s = from_s, until_s
        self.writer = VideoWriter(path, fps / every)
        self.every = every
        self._wanted = cameras
        self._names: tuple[str, ...] = ()
        self._minimap: tuple[np.ndarray, np.ndarray] | None = None
        self._trail: list[tuple[float, float]] = []

    def start(self, sim: Simulator) -> None:
        # left to right as seen from the car
        self._names = tuple(self._wanted or [n for n in ("left", "center", "right") if n in sim.cameras] or sim.camera_names)
        self._minimap = track_minimap(sim.world, 240, route_xy=_route_xy(sim))
        self._trail = []

    def cameras(self, index: int, time_s: float) -> tuple[str, ...]:
        return () if index % self.every or not self.from_s <= time_s <= self.until_s else self._names

    def on_step(self, step: Step) -> None:
        sim, gt = step.sim, step.gt
        self._trail.append((gt.x_m, gt.y_m))
        if step.index % self.every or not self.from_s <= gt.time_s <= self.until_s:
            return
        assert self._minimap is not None, "start() the part first"
        base, a = self._minimap
        mm = base.copy()
        p = a @ np.array([gt.x_m, gt.y_m, 1.0])
        cv2.circle(mm, (int(p[0]), int(p[1])), 5, (250, 210, 30), -1, cv2.LINE_AA)
        cams = [step.observation.frame(n) for n in self._names]
        h = cams[0].shape[0]
        topdown = sim.render_topdown(240, 50.0, np.array(self._trail[-600:]))
        if self.warning is not None:
            from drivelab.driving.warning import draw_fields

            topdown = draw_fields(topdown, 50.0, sim.config.vehicle, gt.speed_mps, self.warning)
        where = f"town {sim.track_seed}  to goal {sim.route_remaining_m:5.0f} m" if sim.route is not None else f"track {sim.track_seed}"
        lines = [
            f"{where}  t {gt.time_s:6.1f} s" + ("" if sim.route is not None else f"  lap {gt.lap}"),
            f"speed {gt.speed_mps / MPH_TO_MPS:5.1f} mph",
            f"offset d {gt.lateral_offset_m:+.2f} m",
            f"heading err {math.degrees(gt.heading_error_rad):+.1f} deg",
        ]
        if sim.route is not None:
            lines.append(f"command {gt.command.upper()}" + (f"  wrong turns {gt.wrong_turns}" if gt.wrong_turns else ""))
        if step.intervention:
            lines.append("INTERVENTION")
        if self.warning is not None:
            est = self.warning.estimate  # type: ignore[attr-defined]
            state = self.warning.state.upper()  # type: ignore[attr-defined]
            lines.append(f"{state}  obstacle {est.distance_m:.1f} m" if est.in_path else state)
        steer = {"command": (step.controls.steering, (250, 210, 30))}
        if step.label is not None:
            steer["expert"] = (step.label.steering, (90, 200, 255))
        frame = dashboard(
            [c if c.shape[0] == h else cv2.resize(c, (c.shape[1] * h // c.shape[0], h)) for c in cams], topdown, mm, lines, steer
        )
        self.writer.write(frame)

    def close(self) -> None:
        self.writer.close()


def _route_xy(sim: Simulator) -> np.ndarray | None:
    """The lane center of the simulator's route from its start to its goal (None: a loop)."""
    route = sim.route
    if route is None:
        return None
    s = np.append(np.arange(route.start_s_m, route.goal_s_m, 2.0), route.goal_s_m)
    return route.track.point_at(s, route.track.lane_offset_m)


class RecorderPart(BasePart):
    """Feeds a :class:`~drivelab.data.record.Recorder` (one per recording folder) from a drive; several drives may share one.

    The log's command is the expert's clean label when there is one (the pilot's command otherwise),
    as the paper's recordings with steering noise need: the car drifts, the label recovers.
    With ``max_standing_s``, a car that has stood still (below 0.1 m/s) for longer than that is not
    recorded until it moves again: a pilot stuck before an obstacle would fill the log with one frame.
    """

    def __init__(
        self, recorder: Recorder, settings: dict | None = None, max_standing_s: float | None = None, owns_recorder: bool = False
    ) -> None:
        """``owns_recorder``: the part closes the recorder when the drive ends, however it ends (a recorder of its own)."""
        self.recorder, self.settings, self.max_standing_s = recorder, settings or {}, max_standing_s
        self.owns_recorder = owns_recorder
        self.standing_s = 0.0

    def start(self, sim: Simulator) -> None:
        self.recorder.start_track(sim, self.settings)
        self.standing_s = 0.0

    def _paused(self) -> bool:
        return self.max_standing_s is not None and self.standing_s > self.max_standing_s

    def cameras(self, index: int, time_s: float) -> tuple[str, ...]:
        return self.recorder.cameras if self.recorder.due(time_s) and not self._paused() else ()

    def on_step(self, step: Step) -> None:
        paused = self._paused()  # as when cameras() was asked for this step's frames
        self.standing_s = self.standing_s + step.sim.config.dt_s if step.gt.speed_mps < 0.1 else 0.0
        if self.recorder.due(step.gt.time_s) and not paused:
            self.recorder.write(step.sim, step.gt, dict(step.observation.frames), step.label or step.controls, step.controls)

    def close(self) -> None:
        if self.owns_recorder:
            self.recorder.close()  # the frames still queued are written (a Ctrl-C keeps them)


# --- parts as recipes (picklable: built where an episode runs, see drivelab.driving.episodes) ---------------------


@dataclass(frozen=True)
class AvoidingExpertLabelRecipe:
    """An :class:`AvoidingExpertLabelPart` as an episode's part recipe (DAgger's labels); it gives nothing back."""

    config: ExpertConfig = field(default_factory=ExpertConfig)

    def build(self, context: EpisodeContext) -> AvoidingExpertLabelPart:
        return AvoidingExpertLabelPart(self.config)

    def collect(self, part: AvoidingExpertLabelPart, context: EpisodeContext) -> None:
        return None


@dataclass(frozen=True)
class Recorded:
    """What an episode's :class:`RecordingRecipe` gives back: its rows, and the recording to append to the destination —
    a folder here (``folder``) or, from a worker elsewhere, that folder packed (``packed``, of
    :func:`~drivelab.driving.backends.pack_folder`); neither where the episode recorded straight into the destination."""

    rows: int
    folder: str | None = None
    packed: bytes | None = field(default=None, repr=False)


@dataclass(frozen=True)
class RecordingRecipe:
    """A :class:`RecorderPart` with a :class:`~drivelab.data.record.Recorder` of its own, as an episode's part recipe.

    By default it records into a folder of the episode's (the episode's workdir, or ``scratch/<its name>`` where
    ``scratch`` is given and the episode runs on this machine: beside the destination, so that appending it renames
    the images), on :data:`~drivelab.data.merge.EPISODE_CLOCK` with relative paths, and gives that folder back for
    :func:`~drivelab.data.merge.append_recording`. With ``out``, it records straight into ``out`` with the caller's
    ``clock_start``, ``header`` and ``relative_paths`` (episodes driven in the caller's process, one after the other:
    a Ctrl-C keeps the drive's rows so far).
    """

    cameras: tuple[str, ...] = ("center", "left", "right")
    fps: float = 30.0
    settings: tuple[tuple[str, Any], ...] = ()  #: the drive's entry in drivelab.json (``recordings``), in order
    max_standing_s: float | None = None  #: of :class:`RecorderPart`
    scratch: str | None = None
    out: str | None = None
    clock_start: datetime | None = None
    header: bool = False
    relative_paths: bool = False

    def build(self, context: EpisodeContext) -> RecorderPart:
        if self.out is not None:
            if context.portable:
                raise ValueError("a recording straight into its folder runs in the caller's process; leave out= for workers")
            rec = Recorder(
                self.out, self.cameras, self.fps, header=self.header, clock_start=self.clock_start, relative_paths=self.relative_paths
            )
        else:
            from drivelab.data.merge import EPISODE_CLOCK

            folder = Path(self.scratch) / context.workdir.name if self.scratch is not None and not context.portable else context.workdir
            shutil.rmtree(folder, ignore_errors=True)  # what a killed run left there
            rec = Recorder(folder, self.cameras, self.fps, clock_start=EPISODE_CLOCK, relative_paths=True)
        return RecorderPart(rec, dict(self.settings), self.max_standing_s, owns_recorder=True)

    def collect(self, part: RecorderPart, context: EpisodeContext) -> Recorded:
        rec = part.recorder
        rec.close()
        if self.out is not None:
            return Recorded(rec.rows)
        if context.portable:
            from drivelab._bundle import pack_folder

            packed = pack_folder(rec.out)
            shutil.rmtree(rec.out, ignore_errors=True)
            return Recorded(rec.rows, packed=packed)
        return Recorded(rec.rows, folder=str(rec.out))
