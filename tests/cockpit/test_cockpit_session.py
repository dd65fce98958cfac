"""The cockpit without a browser: its modes, the person's hands, recording and autonomous driving, step by step."""

from __future__ import annotations

import math

import pytest

from drivelab.cockpit import protocol as p
from drivelab.cockpit.manual import ManualConfig, ManualInput, ManualPilot
from drivelab.cockpit.modes import TRANSITIONS, Event, Mode, transition
from drivelab.cockpit.session import CockpitConfig, CockpitSession
from drivelab.data.reader import read_logs
from drivelab.errors import ConfigError
from drivelab.types import Controls, Observation

PLAIN = p.ChooseWorld(track=4, scenario=None, scenery=False)


def session(tmp_path, **kw) -> CockpitSession:
    return CockpitSession(CockpitConfig(world=kw.pop("world", PLAIN), record_dir=tmp_path / "rec", **kw))


def drive(s: CockpitSession, seconds: float, hands: ManualInput | None = None) -> None:
    if hands is not None:
        s.handle(p.SetInput(hands, 1))
    for _ in range(round(seconds / s.sim.config.dt_s)):
        s.tick()


def obs(speed_mps: float) -> Observation:
    return Observation(frames={}, speed_mps=speed_mps, time_s=0.0, dt_s=1 / 30)


# --- the state machine ------------------------------------------------------------------------
def test_every_mode_is_reachable_and_events_that_mean_nothing_change_nothing():
    assert transition(Mode.TRAINING, Event.ENGAGE) is Mode.AUTONOMOUS
    assert transition(Mode.AUTONOMOUS, Event.TAKE_OVER) is Mode.TAKEN_OVER
    assert transition(Mode.TAKEN_OVER, Event.HAND_BACK) is Mode.AUTONOMOUS
    assert transition(Mode.TAKEN_OVER, Event.TRAIN) is Mode.TRAINING
    assert transition(Mode.TRAINING, Event.TAKE_OVER) is None  # nothing to take over from
    assert transition(Mode.AUTONOMOUS, Event.HAND_BACK) is None
    assert {m for (m, _) in TRANSITIONS} | set(TRANSITIONS.values()) == set(Mode)


# --- the person's hands ------------------------------------------------------------------------
def test_a_held_key_ramps_the_steering_and_a_released_one_lets_it_come_back():
    m = ManualPilot(ManualConfig(steer_rate_per_s=2.0, return_rate_per_s=3.0))
    m.input = ManualInput(steer_keys=-1)
    first = m.act(obs(2.0)).steering
    assert first == pytest.approx(-2.0 / 30)  # one step's worth, not full lock
    for _ in range(29):
        held = m.act(obs(2.0)).steering
    assert held == pytest.approx(-1.0)  # full lock after 0.5 s, and no further
    m.input = ManualInput()
    back = [m.act(obs(2.0)).steering for _ in range(12)]
    assert back[0] == pytest.approx(-1.0 + 3.0 / 30)
    assert back[9] == pytest.approx(0.0, abs=1e-9) and back[-1] == 0.0  # back to center in 1/3 s, and not past it


def test_hands_not_heard_of_let_go(tmp_path):
    s = session(tmp_path)
    drive(s, 1.0, ManualInput(throttle=1.0))
    assert s.manual.input.throttle == 1.0
    drive(s, 0.6)  # 1.6 s since the last input message: a page that froze with the key down
    assert s.manual.input == ManualInput() and any("let go" in n for n in s.notices)
    s.close()


def test_steering_is_limited_with_speed_to_the_lateral_acceleration():
    m = ManualPilot(ManualConfig(max_lateral_accel_mps2=6.0))
    assert m.steering_limit(3.0) == 1.0  # slow: full lock
    fast = m.steering_limit(11.0)
    curvature = m.geometry.curvature(fast)
    assert 0.05 < fast < 0.5 and 11.0**2 * curvature == pytest.approx(6.0, rel=1e-6)
    m.input = ManualInput(steer_keys=1)
    for _ in range(60):
        s = m.act(obs(11.0)).steering
    assert s == pytest.approx(fast)


def test_an_analog_axis_is_followed_through_a_lag_and_wins_over_the_keys():
    m = ManualPilot(ManualConfig(axis_lag_s=0.1))
    m.input = ManualInput(steer_keys=-1, steer_axis=0.5, throttle=1.0)
    first = m.act(obs(1.0))
    assert first.steering == pytest.approx(0.5 * (1 - math.exp(-1 / 3)))  # right, as the axis says
    assert first.throttle == pytest.approx(4.0 / 30)  # the pedal ramps too
    for _ in range(30):
        last = m.act(obs(1.0))
    assert last.steering == pytest.approx(0.5, abs=1e-3)
    with pytest.raises(ValueError, match="steer_keys"):
        ManualInput(steer_keys=2)


# --- messages -------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "message, kind",
    [
        ("not json", "bad_json"),
        ("[1, 2]", "no_type"),
        ('{"type": "fly"}', "unknown_type"),
        ('{"type": "input", "throttle": 2}', "bad_field"),
        ('{"type": "input", "steer_keys": true}', "bad_field"),
        ('{"type": "input", "steer_axis": "left"}', "bad_field"),
        ('{"type": "event", "event": "warp"}', "bad_field"),
        ('{"type": "world"}', "missing_field"),
        ('{"type": "world", "track": -3}', "bad_field"),
        ('{"type": "record", "on": 1}', "bad_field"),
        ('{"type": "view", "cameras": [1]}', "bad_field"),
        (b"\x00\x01", "binary"),
    ],
)
def test_a_malformed_message_is_refused_with_what_is_wrong(message, kind):
    with pytest.raises(p.MessageError) as e:
        p.parse_command(message)
    assert e.value.kind == kind


def test_commands_and_frames_read_back_as_they_were_written():
    cmd = p.parse_command('{"type": "input", "seq": 7, "steer_keys": -1, "steer_axis": null, "throttle": 1, "brake": 0}')
    assert cmd == p.SetInput(ManualInput(steer_keys=-1, throttle=1.0), 7)
    assert p.parse_command('{"type": "world", "track": 12, "scenario": "lane_box"}') == p.ChooseWorld(12, "lane_box")
    header, images = p.decode_frame(p.encode_frame({"ack": 3}, {"center": b"\xff\xd8abc", "topdown": b"xy"}))
    assert header == {"ack": 3} and images == {"center": b"\xff\xd8abc", "topdown": b"xy"}


# --- the session ----------------------------------------------------------------------------------
def test_the_person_drives_in_training_mode_and_nobody_intervenes(tmp_path):
    s = session(tmp_path)
    drive(s, 2.0, ManualInput(throttle=1.0))
    t = s.telemetry()
    assert t["mode"] == "training" and t["speed_mph"] > 8 and t["progress_m"] > 5
    drive(s, 3.0, ManualInput(steer_keys=-1, throttle=1.0))  # off to the left, past the 1 m rule
    assert abs(s.loop.gt.lateral_offset_m) > 1.0 and s.interventions == 0
    s.handle(p.ResetToLane())
    assert abs(s.loop.gt.lateral_offset_m) < 0.01 and s.takeovers == 0  # a reset in training mode is no intervention
    s.handle(p.Pause(True))
    before = s.loop.gt.time_s
    drive(s, 1.0)
    assert s.loop.gt.time_s == before  # paused: the clock stands
    s.close()


def test_a_pilot_drives_in_autonomous_mode_and_a_take_over_is_an_intervention(tmp_path):
    s = session(tmp_path)
    s.handle(p.ModeEvent(Event.ENGAGE))
    drive(s, 6.0)
    assert s.mode is Mode.AUTONOMOUS and s.loop.gt.progress_m > 15 and s.autonomy_pct == 100.0
    s.handle(p.ModeEvent(Event.TAKE_OVER))
    assert s.mode is Mode.TAKEN_OVER and s.takeovers == 1
    drive(s, 1.0, ManualInput(brake=1.0))
    assert s.autonomous_s == pytest.approx(6.0)  # the person's driving is not the pilot's time
    s.handle(p.ModeEvent(Event.HAND_BACK))
    drive(s, 1.0)
    assert s.autonomy_pct == pytest.approx((1 - 6.0 / 7.0) * 100)  # NVIDIA's metric: 1 intervention in 7 s
    s.handle(p.ResetToLane())  # the person put the pilot's car back: one more
    assert s.takeovers == 2 and s.interventions == 0
    s.close()


def test_a_take_over_starts_from_the_controls_the_car_has(tmp_path):
    s = session(tmp_path)
    s.autopilot = _Veering()
    s.handle(p.ModeEvent(Event.ENGAGE))
    drive(s, 0.5)
    s.handle(p.ModeEvent(Event.TAKE_OVER))
    s.handle(p.SetInput(ManualInput(steer_keys=-1, throttle=0.5), 1))
    drive(s, 1 / 30)
    assert s.last_step.controls.steering == pytest.approx(-0.4 - 2.0 / 30)  # from the pilot's -0.4 on, not from 0
    s.close()


class _Veering:
    name, cameras = "veering", ()

    def reset(self) -> None: ...

    def act(self, observation: Observation) -> Controls:
        return Controls(throttle=0.5, steering=-0.4)


class _Broken(_Veering):
    def act(self, observation: Observation) -> Controls:
        raise RuntimeError("no weights")


def test_the_safety_driver_intervenes_only_under_the_pilot_and_a_failing_pilot_hands_the_car_back(tmp_path):
    s = session(tmp_path)
    s.autopilot = _Veering()
    s.handle(p.ModeEvent(Event.ENGAGE))
    drive(s, 8.0)
    assert s.interventions >= 1 and s.telemetry()["interventions"] == s.interventions
    assert abs(s.loop.gt.lateral_offset_m) < 1.0 + 0.2  # put back on the lane each time
    s.handle(p.Record(True))
    drive(s, 0.2)
    s.autopilot = _Broken()
    drive(s, 0.2)
    assert s.mode is Mode.TRAINING and s.paused and any("no weights" in n for n in s.notices)
    assert s.recording is None and len(read_logs([tmp_path / "rec"], strict=True)) == 6  # finished, with what it had
    s.close()


def test_a_recording_from_the_cockpit_reads_back_with_its_ground_truth_and_goes_on_across_tracks(tmp_path):
    s = session(tmp_path)
    s.handle(p.Record(True))
    drive(s, 1.0, ManualInput(throttle=1.0, steer_keys=1))
    s.handle(p.ChooseWorld(track=5, scenario="lane_box", scenery=False))
    drive(s, 1.0)
    s.handle(p.Record(False))
    log = read_logs([tmp_path / "rec"], strict=True)
    assert len(log) == 60  # 30 frames per simulated second, every step of both tracks
    assert log.ground_truth is not None and set(log.ground_truth["track"]) == {4.0, 5.0}
    assert log.steering[:30].max() > 0.3  # the person's steering is the label
    assert all(log.center) and all(log.left) and all(log.right)
    drive(s, 0.5)  # stopped: nothing more is written
    assert len(read_logs([tmp_path / "rec"])) == 60
    s.close()


def test_bad_choices_leave_a_notice_and_change_nothing(tmp_path):
    s = session(tmp_path)
    loop = s.loop
    s.handle(p.ChooseWorld(track=7, scenario="moon"))
    s.handle(p.ChoosePilot("nobody"))
    assert s.world == PLAIN and s.pilot_name == "expert" and s.loop is loop
    assert any("moon" in n for n in s.notices) and any("nobody" in n for n in s.notices)
    with pytest.raises(ConfigError, match="no such view"):
        s.set_views(["rear"])
    with pytest.raises(ConfigError, match="not offered"):
        CockpitSession(CockpitConfig(world=PLAIN, pilot="nobody"))
    s.close()


def test_a_world_change_builds_the_named_track_and_scenario(tmp_path):
    s = session(tmp_path)
    version = s.world_version
    s.handle(p.ChooseWorld(track=9, scenario="stopped_car", scenario_seed=2, scenery=False))
    assert s.sim.track_seed == 9 and s.sim.scenario.name == "stopped_car" and s.world_version == version + 1
    assert s.sim.scenario.seed == 2 and len(s.sim.scenario.obstacles) >= 1
    assert s.hello()["world"]["scenario"] == "stopped_car"
    s.close()


def test_a_model_folder_is_offered_and_drives_from_its_camera(tmp_path, model_dir):
    s = session(tmp_path, pilots=(str(model_dir),), pilot=str(model_dir))
    assert list(s.offer) == ["expert", "expert-avoid", model_dir.name] and s.pilot_name == model_dir.name
    s.handle(p.ModeEvent(Event.ENGAGE))
    drive(s, 3.0)
    assert s.loop.gt.progress_m > 5  # it steered from the center camera: the drive loop rendered it for the pilot alone
    assert s.telemetry()["pilot"] == model_dir.name
    s.handle(p.ChoosePilot("expert"))
    assert s.autopilot.cameras == () and s.mode is Mode.AUTONOMOUS
    s.close()
