"""One cockpit session: a car on a track that a person or a pilot drives, step by step, while viewers watch.

It owns the simulator and the drive loop (:class:`~drivelab.driving.loop.DriveLoop`, the same loop
every pilot drives in), the modes of :mod:`.modes`, the recording (today's Udacity
:class:`~drivelab.data.record.Recorder` as a drive-loop part) and the figures the page shows. It
knows nothing of websockets or of real time: the server calls :meth:`CockpitSession.handle` with
each command and :meth:`CockpitSession.tick` once per simulator step, always from one thread.
"""

from __future__ import annotations

import logging
import math
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from drivelab.cockpit import protocol as p
from drivelab.cockpit.manual import NEUTRAL, ManualConfig, ManualPilot
from drivelab.cockpit.modes import Event, Mode, transition
from drivelab.data.record import Recorder
from drivelab.driving.interventions import InterventionRule, autonomy
from drivelab.driving.loop import BasePart, DriveLoop, Step
from drivelab.driving.parts import RecorderPart
from drivelab.driving.pilots import BUILTIN_PILOTS, PilotOptions, PilotSpec, pilot_spec
from drivelab.driving.warning import WarningPart, draw_fields
from drivelab.errors import ConfigError
from drivelab.sim.render import track_minimap
from drivelab.sim.scenario import SCENARIO_INFO, ScenarioConfig
from drivelab.sim.simulator import SimConfig, Simulator
from drivelab.sim.world import WorldConfig
from drivelab.types import MPH_TO_MPS, Controls, Observation, Pilot

log = logging.getLogger("drivelab.cockpit")

TOPDOWN = "topdown"  #: the name of the top-down view among the frames a viewer may ask for
SCENARIOS = tuple(n for n in SCENARIO_INFO if n not in ("none", "random"))  #: the named scenarios a page offers (besides none)


@dataclass(frozen=True)
class CockpitConfig:
    world: p.ChooseWorld = field(default_factory=lambda: p.ChooseWorld(track=0, scenario=None))  #: the first track and world
    pilots: tuple[str, ...] = ()  #: pilot folders offered besides ``expert`` and ``expert-avoid``
    pilot: str = "expert"  #: the one chosen at the start (a name of the offer, or a folder of ``pilots``)
    pilot_options: PilotOptions = field(default_factory=PilotOptions)
    record_dir: Path = Path("cockpit_recording")  #: where the record button writes its Udacity log (appending)
    manual: ManualConfig = field(default_factory=ManualConfig)
    intervention: InterventionRule = field(default_factory=InterventionRule)  #: the safety driver of autonomous mode
    topdown_px: int = 240
    topdown_span_m: float = 50.0
    trail_s: float = 20.0  #: how much of the car's path the top-down view draws
    hands_timeout_s: float = 1.5  #: the person's input lets go after this long without a message (the page repeats it)


class _Views(BasePart):
    """Asks the drive loop for the cameras the viewers show (rendered with the pilot's, once per step)."""

    def __init__(self) -> None:
        self.names: tuple[str, ...] = ()

    def cameras(self, index: int, time_s: float) -> tuple[str, ...]:
        return self.names


class _Wheel:
    """The drive loop's pilot: the person's hands or the chosen pilot, as the session's mode says."""

    name = "cockpit"

    def __init__(self, session: CockpitSession) -> None:
        self.session = session

    @property
    def _driver(self) -> Pilot:
        s = self.session
        return s.manual if s.mode.person_drives else s.autopilot

    @property
    def cameras(self) -> tuple[str, ...]:
        return tuple(self._driver.cameras)

    @property
    def last_label(self) -> Controls | None:  # the expert's clean command is the log's label, a person's is what they steer
        return getattr(self._driver, "last_label", None)

    def reset(self) -> None:
        self._driver.reset()

    def act(self, observation: Observation) -> Controls:
        return self._driver.act(observation)


class CockpitSession:
    def __init__(self, config: CockpitConfig | None = None) -> None:
        self.config = c = config or CockpitConfig()
        self.offer: dict[str, PilotSpec] = {name: pilot_spec(name, c.pilot_options) for name in BUILTIN_PILOTS}
        for folder in c.pilots:
            spec = pilot_spec(folder, c.pilot_options)  # a folder drivelab does not know fails here, with its reason
            self.offer[spec.label] = spec
        self.mode, self.paused = Mode.TRAINING, False
        self.manual = ManualPilot(c.manual)
        self._built: dict[str, Pilot] = {}
        self.pilot_name = self._pilot_name(c.pilot)
        self.autopilot = self._build(self.pilot_name)
        self.views, self.warning = _Views(), WarningPart()
        self.show_topdown = False
        self.recording: tuple[Recorder, RecorderPart] | None = None
        self.ack = 0  #: the last input message applied (its ``seq``): the page times key -> frame with it
        self.takeovers = 0  #: the person took the wheel from the pilot (or reset the car under it)
        self.autonomous_s = 0.0  #: time the pilot drove
        self.notices: list[str] = []  #: problems to show on the page (the server takes them)
        self.world_version = 0  #: counts the tracks loaded (the page fetches the new map)
        self._earlier_interventions = 0  # the safety driver's, on tracks driven before this one
        self._trail: deque[tuple[float, float]] = deque()
        self.last_step: Step | None = None
        self.loop = self._new_loop(c.world, None)
        self._input_s = 0.0  # simulated time of the last input message

    # --- pilots and worlds ------------------------------------------------------------------------
    def _pilot_name(self, name: str) -> str:
        if name in self.offer:
            return name
        for label, spec in self.offer.items():  # a folder as given on the command line
            if spec.path is not None and Path(spec.path) == Path(name):
                return label
        raise ConfigError(f"pilot {name!r} is not offered; offered: {', '.join(self.offer)}")

    def _build(self, name: str) -> Pilot:
        if name not in self._built:
            self._built[name] = self.offer[name].build()
        return self._built[name]

    def _new_loop(self, world: p.ChooseWorld, previous: DriveLoop | None) -> DriveLoop:
        """The drive on ``world``'s track; ``previous`` (the drive before) is closed once the new one stands, so a world
        that cannot be built leaves the session as it was."""
        if world.scenario is not None and world.scenario not in SCENARIOS:
            raise ConfigError(f"unknown scenario {world.scenario!r}; known: none, {', '.join(SCENARIOS)}")
        scenario = ScenarioConfig(world.scenario, seed=world.scenario_seed) if world.scenario else ScenarioConfig()
        wc = WorldConfig(scenery=world.scenery, shadows=world.shadows, vary_lighting=world.vary_lighting, vary_palette=world.vary_palette)
        sim = Simulator(world.track, SimConfig(world=wc, scenario=scenario))
        self._check_rig(self.autopilot, sim)
        parts: list = [self.warning, self.views]
        if self.recording is not None:
            parts.append(self.recording[1])  # the recording goes on, on the new track (drivelab.json lists both)
        loop = DriveLoop(sim, _Wheel(self), parts, self.config.intervention if self.mode is Mode.AUTONOMOUS else None)
        minimap, affine = track_minimap(sim.world, 240)
        if previous is not None:
            self._earlier_interventions += previous.interventions
            previous.parts.clear()  # its parts go on in the new drive: closing it must not close them
            previous.close()
        self.world, self.minimap, self.minimap_affine = world, minimap, affine
        self.world_version += 1
        self._trail = deque(maxlen=max(1, round(self.config.trail_s / sim.config.dt_s)))
        self.last_step = None
        return loop

    @staticmethod
    def _check_rig(pilot: Pilot, sim: Simulator) -> None:
        check_rig = getattr(pilot, "check_rig", None)  # a model trained on another camera refuses this one
        if check_rig is not None:
            check_rig({name: cam.config for name, cam in sim.cameras.items()})

    @property
    def sim(self) -> Simulator:
        return self.loop.sim

    @property
    def cameras(self) -> tuple[str, ...]:
        """The simulator's cameras, left to right as seen from the car."""
        names = self.sim.camera_names
        return tuple([n for n in ("left", "center", "right") if n in names] + [n for n in names if n not in ("left", "center", "right")])

    # --- commands ---------------------------------------------------------------------------------
    def handle(self, command: p.Command) -> None:
        """Apply one command of the driving tab; one that cannot be carried out leaves a notice and changes nothing."""
        try:
            self._handle(command)
        except Exception as e:  # noqa: BLE001 - a pilot folder that fails to load, a full disk: the session goes on
            log.debug("command %s failed", command, exc_info=e)
            self.notify(f"{type(command).__name__}: {type(e).__name__}: {e}")

    def _handle(self, command: p.Command) -> None:
        if isinstance(command, p.SetInput):
            self.manual.input, self.ack = command.input, command.seq
            self._input_s = self.loop.gt.time_s
        elif isinstance(command, p.ModeEvent):
            self._on_event(command.event)
        elif isinstance(command, p.Pause):
            self.paused = command.paused
        elif isinstance(command, p.ResetToLane):
            self.loop.place_on_lane_center()
            if self.mode is Mode.AUTONOMOUS:
                self.takeovers += 1  # a person put the pilot's car back: an intervention like any other
                self.autopilot.reset()
                self.loop.set_intervention(self.config.intervention)  # and the stall window starts again, as after one
            self._trail.clear()
        elif isinstance(command, p.Record):
            self._start_recording() if command.on else self.stop_recording()
        elif isinstance(command, p.ChoosePilot):
            self._choose_pilot(command.name)
        elif isinstance(command, p.ChooseWorld):
            self.loop = self._new_loop(command, self.loop)

    def set_views(self, names: tuple[str, ...] | list[str]) -> None:
        """The frames the viewers show, together (cameras and ``topdown``); unknown names are refused."""
        unknown = sorted(set(names) - set(self.cameras) - {TOPDOWN})
        if unknown:
            raise ConfigError(f"no such view {', '.join(unknown)}; views: {', '.join(self.cameras)}, {TOPDOWN}")
        self.views.names = tuple(n for n in self.cameras if n in names)
        self.show_topdown = TOPDOWN in names

    def _on_event(self, event: Event) -> None:
        new = transition(self.mode, event)
        if new is None:
            return  # e.g. hand_back while nobody took over: nothing to do
        if new is Mode.AUTONOMOUS:
            self.autopilot.reset()  # its memory (frame stacks, a pass in progress) is of another drive
            self.loop.set_intervention(self.config.intervention)
        else:
            if self.mode is Mode.AUTONOMOUS and new is Mode.TAKEN_OVER:
                self.takeovers += 1
            self.manual.take(self.last_step.controls if self.last_step is not None else None)
            self.loop.set_intervention(None)
        self.mode = new

    def _choose_pilot(self, name: str) -> None:
        if name not in self.offer:
            raise ConfigError(f"pilot {name!r} is not offered; offered: {', '.join(self.offer)}")
        pilot = self._build(name)
        self._check_rig(pilot, self.sim)
        self.pilot_name, self.autopilot = name, pilot
        if self.mode is Mode.AUTONOMOUS:
            pilot.reset()

    def _start_recording(self) -> None:
        if self.recording is not None:
            return
        recorder = Recorder(self.config.record_dir)
        part = RecorderPart(recorder, {"source": "cockpit"})
        self.loop.add_part(part)
        self.recording = (recorder, part)
        log.info("recording to %s", self.config.record_dir)

    def stop_recording(self) -> None:
        """Finish the log (every row written with its images); nothing happens when not recording. A recorder that had
        failed (a full disk) is said so on the page: its log holds the rows written before."""
        if self.recording is None:
            return
        recorder, part = self.recording
        self.recording = None
        if part in self.loop.parts:
            self.loop.remove_part(part)
        try:
            recorder.close()
        except Exception as e:  # noqa: BLE001 - the recorder's own failure, reported, not raised
            self.notify(f"the recording to {self.config.record_dir} failed: {e.__cause__ or e}; its log holds the rows before")
            return
        log.info("recorded %d frames to %s", recorder.rows, self.config.record_dir)

    def notify(self, message: str) -> None:
        log.warning("%s", message)
        self.notices.append(message)

    # --- stepping ---------------------------------------------------------------------------------
    def tick(self) -> Step | None:
        """One simulator step, unless paused. Nothing that fails in a step ends the session: see :meth:`_failed`."""
        if self.paused:
            return None
        if self.manual.input != NEUTRAL and self.loop.gt.time_s - self._input_s > self.config.hands_timeout_s:
            # a dead man's switch: a tab that froze with a key down (the page repeats what is held) lets go
            self.manual.input = NEUTRAL
            self.notify(f"no input for {self.config.hands_timeout_s:g} s: the person's hands let go")
        try:
            step = self.loop.step()
        except Exception as e:  # noqa: BLE001 - a pilot or a part that fails on one step must not end the session
            self._failed(e)
            return None
        if self.mode is Mode.AUTONOMOUS:
            self.autonomous_s += self.sim.config.dt_s
        self._trail.append((step.gt.x_m, step.gt.y_m))
        self.last_step = step
        return step

    def _failed(self, error: Exception) -> None:
        """A step failed (a pilot on a frame, the recorder on a full disk): the log is finished with the rows it has, the
        person gets the car, the clock stops, and the page says what happened."""
        log.error("the drive stopped", exc_info=error)
        self.stop_recording()
        if self.mode is not Mode.TRAINING:
            self._on_event(Event.TRAIN)
        self.paused = True
        self.notify(f"the drive stopped: {type(error).__name__}: {error}; paused in training mode (P resumes)")

    def frames(self) -> dict[str, np.ndarray]:
        """The views the viewers asked for, of the car as it is now (after the last step)."""
        obs = self.loop.observation
        out = {name: obs.frame(name) for name in self.views.names}
        if self.show_topdown:
            c = self.config
            td = self.sim.render_topdown(c.topdown_px, c.topdown_span_m, np.array(self._trail, np.float32).reshape(-1, 2))
            out[TOPDOWN] = draw_fields(td, c.topdown_span_m, self.sim.config.vehicle, obs.speed_mps, self.warning)
        return out

    @property
    def interventions(self) -> int:
        """The safety driver's interventions in autonomous mode, on every track of the session."""
        return self._earlier_interventions + self.loop.interventions

    @property
    def autonomy_pct(self) -> float | None:
        """NVIDIA's autonomy over the time the pilot drove, take-overs counted as interventions; None before it drove."""
        if self.autonomous_s <= 0:
            return None
        return autonomy(self.interventions + self.takeovers, self.autonomous_s, self.config.intervention.penalty_s)

    def telemetry(self) -> dict:
        gt, step, loop = self.loop.gt, self.last_step, self.loop
        controls = step.controls if step is not None else Controls(0.0, 0.0, 0.0)
        est = self.warning.estimate
        recorder = self.recording[0] if self.recording is not None else None
        return {
            "t": round(gt.time_s, 3),
            "mode": self.mode.value,
            "paused": self.paused,
            "pilot": self.pilot_name,
            "track": self.world.track,
            "scenario": self.world.scenario or "none",
            "speed_mph": round(gt.speed_mps / MPH_TO_MPS, 2),
            "steering": round(controls.steering, 4),
            "throttle": round(controls.throttle, 4),
            "brake": round(controls.brake, 4),
            "lap": gt.lap,
            "lap_time_s": round(gt.time_s - sum(loop.lap_times_s), 2),
            "last_lap_s": round(loop.lap_times_s[-1], 2) if loop.lap_times_s else None,
            "progress_m": round(gt.progress_m, 2),
            "lateral_offset_m": round(gt.lateral_offset_m, 3),
            "heading_error_deg": round(math.degrees(gt.heading_error_rad), 2),
            "off_road": bool(gt.off_road),
            "collision": bool(gt.collision),
            "intervention": bool(step is not None and step.intervention),
            "warning": self.warning.state,
            "obstacle_m": round(est.distance_m, 1) if est.in_path else None,
            "recording": recorder is not None,
            "recorded_frames": recorder.rows if recorder is not None else 0,
            "record_dir": str(self.config.record_dir),
            "interventions": self.interventions,
            "takeovers": self.takeovers,
            "autonomous_s": round(self.autonomous_s, 2),
            "autonomy_pct": None if self.autonomy_pct is None else round(self.autonomy_pct, 1),
            "x_m": round(gt.x_m, 2),
            "y_m": round(gt.y_m, 2),
            "ack": self.ack,
        }

    def hello(self) -> dict:
        """What a page needs before the first frame: the choices and the current world."""
        w = self.world
        return {
            "pilots": list(self.offer),
            "scenarios": ["none", *SCENARIOS],
            "cameras": list(self.cameras),
            "views": [*self.cameras, TOPDOWN],
            "dt_s": self.sim.config.dt_s,
            "world": {
                "track": w.track,
                "scenario": w.scenario or "none",
                "scenario_seed": w.scenario_seed,
                "scenery": w.scenery,
                "shadows": w.shadows,
                "vary_lighting": w.vary_lighting,
                "vary_palette": w.vary_palette,
                "version": self.world_version,
                "track_length_m": round(self.sim.track.length_m, 1),
            },
            "map_affine": np.asarray(self.minimap_affine).tolist(),
        }

    def close(self) -> None:
        """Stop recording (the log complete) and close the drive."""
        self.stop_recording()
        self.loop.close()
