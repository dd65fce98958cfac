import json
from datetime import datetime

import cv2
import numpy as np
import pytest

from drivelab.cli import main
from drivelab.driving import autonomy, drive, evaluate, table
from drivelab.sim.simulator import SimConfig, Simulator
from drivelab.types import Controls, Observation


def evaluate_pilot(pilot, tracks, laps=1, max_seconds=None, sim_config=None):
    """The evaluator with a pilot object (not a folder)."""
    (ev,) = evaluate([pilot], tracks, laps=laps, max_seconds=max_seconds, sim_config=sim_config, progress=False)
    return ev


def test_autonomy_formula_on_nvidias_example():
    assert autonomy(10, 600.0) == pytest.approx(90.0)
    assert autonomy(0, 60.0) == 100.0
    assert autonomy(100, 60.0) == 0.0


class HardLeft:
    name = "hard left"
    cameras = ()

    def reset(self):
        pass

    def act(self, obs: Observation):
        return Controls(throttle=0.3 if obs.speed_mps < 4 else 0.0, steering=-1.0, brake=0.0)


def test_a_model_that_steers_hard_left_gets_interventions():
    ev = evaluate_pilot(HardLeft(), [10003], laps=1, max_seconds=40.0)
    r = ev.results[0]
    assert r.interventions >= 3 and r.autonomy_pct < 60
    assert r.intervention_xy and len(r.intervention_xy) == r.interventions
    assert "hard left" in table([ev])


def test_a_model_trained_on_a_straight_road_fails_on_a_curvy_track(tmp_path):
    from drivelab.cloning.pilot import ModelPilot
    from drivelab.cloning.train import TrainConfig, train
    from drivelab.data.record import Recorder
    from drivelab.driving import ExpertPilot, RecorderPart
    from drivelab.sim.track import Track
    from drivelab.sim.world import WorldConfig

    cfg = SimConfig(world=WorldConfig(scenery=False))
    sim = Simulator(0, cfg, track=Track.circle(5000.0))  # a straight road, for all the camera can tell
    rec = Recorder(tmp_path / "straight", clock_start=datetime(2026, 1, 1))
    drive(sim, ExpertPilot(), laps=None, max_seconds=8.0, parts=[RecorderPart(rec)], progress=False)
    rec.close()
    train(
        [tmp_path / "straight"], tmp_path / "m", TrainConfig(epochs=2, batch=32, workers=0, val=0.0), progress=False, log_fn=lambda m: None
    )
    ev = evaluate_pilot(ModelPilot.load(tmp_path / "m"), [10000], laps=1, max_seconds=60.0)
    assert ev.results[0].interventions > 0 and ev.results[0].autonomy_pct < 99.0


def test_demo_smoke_writes_a_valid_report(tmp_path):
    from drivelab.demo import DemoConfig, run_demo

    report = run_demo(tmp_path / "demo", DemoConfig.tiny(), progress=False, log=lambda m: None)
    text = report.read_text()
    assert '<video src="autonomous_lap.mp4"' in text
    assert text.count("data:image/png;base64,") == 6  # histogram, time series, samples, loss, one trajectory, the RL curve
    assert "Reinforcement learning: DQN on the cloned network" in text and "dqn-pre-cnn (RL, best checkpoint)" in text
    cap = cv2.VideoCapture(str(tmp_path / "demo" / "autonomous_lap.mp4"))
    ok, frame = cap.read()
    assert ok and frame.shape[:2] == (400, 960)
    for f in ("model/model.onnx", "model/loss.png", "analysis/steering_histogram.png", "evaluation/trajectory_track10000.png"):
        assert (tmp_path / "demo" / f).stat().st_size > 0, f
    ev = json.loads((tmp_path / "demo" / "evaluation" / "evaluation.json").read_text())
    assert [p["pilot"] for p in ev["pilots"]][1] == "expert"
    summary = json.loads((tmp_path / "demo" / "demo.json").read_text())
    assert summary["rl"]["env_steps"] == 200 and summary["rl"]["best"]["env_steps"] in (100, 200)
    rl = json.loads((tmp_path / "demo" / "evaluation" / "rl_evaluation.json").read_text())["pilots"][0]
    assert rl["pilot"] == "dqn-pre-cnn (RL)" and rl["overall"]["tracks"] == 1


def test_drive_and_evaluate_commands_with_a_model(tmp_path, capsys):
    from drivelab.demo import DemoConfig, run_demo

    run_demo(tmp_path / "d", DemoConfig.tiny(), progress=False, log=lambda m: None)
    model = tmp_path / "d" / "model"
    assert main(["drive", str(model), "--track", "10001", "--max-seconds", "3", "--video", str(tmp_path / "v.mp4")]) == 0
    assert "track 10001" in capsys.readouterr().out
    assert (
        main(
            [
                "evaluate",
                str(model),
                "--tracks",
                "10002",
                "--max-seconds",
                "5",
                "--json",
                str(tmp_path / "e.json"),
                "--plots",
                str(tmp_path / "p"),
            ]
        )
        == 0
    )
    printed = capsys.readouterr().out
    assert "autonomy" in printed and "expert" in printed
    data = json.loads((tmp_path / "e.json").read_text())
    assert data["pilots"][0]["per_track"][0]["track"] == 10002
    assert (tmp_path / "p" / "trajectory_track10002.png").exists()
    assert np.isfinite(data["pilots"][0]["overall"]["lateral_rmse_m"])
