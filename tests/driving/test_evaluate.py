import json
from datetime import datetime
from pathlib import Path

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

    # a straight road, for all the camera can tell (0.4 m off a straight line 40 m ahead); its ground at 1 m a pixel, about as
    # coarse as a circle of 5 km got (its 10 km texture is capped at 12 000 px a side: 10 s to build, this one 1.5 s)
    cfg = SimConfig(world=WorldConfig(scenery=False, texture_m_per_px=1.0))
    sim = Simulator(0, cfg, track=Track.circle(2000.0))
    rec = Recorder(tmp_path / "straight", clock_start=datetime(2026, 1, 1))
    drive(sim, ExpertPilot(), laps=None, max_seconds=8.0, parts=[RecorderPart(rec)], progress=False)
    rec.close()
    train(
        [tmp_path / "straight"], tmp_path / "m", TrainConfig(epochs=2, batch=32, workers=0, val=0.0), progress=False, log_fn=lambda m: None
    )
    ev = evaluate_pilot(ModelPilot.load(tmp_path / "m"), [10000], laps=1, max_seconds=20.0)  # it needs help within seconds
    assert ev.results[0].interventions > 0 and ev.results[0].autonomy_pct < 99.0


@pytest.fixture(scope="module")
def tiny_demo(tmp_path_factory):
    """One tiny demo (every stage) shared by the tests that read it."""
    from drivelab.demo import DemoConfig, run_demo

    out = tmp_path_factory.mktemp("demo") / "demo"
    return run_demo(out, DemoConfig.tiny(), progress=False, log=lambda m: None)


def test_demo_smoke_writes_a_valid_report(tiny_demo):
    report, demo = tiny_demo, tiny_demo.parent
    text = report.read_text()
    assert '<video src="autonomous_lap.mp4"' in text and '<video src="obstacle_avoided.mp4"' in text
    # histogram, time series, samples, loss, the summary, the worst track of the cloned model, the RL pilot and the expert, the RL curve
    assert text.count("data:image/png;base64,") == 9
    assert "Reinforcement learning: DQN on the cloned network" in text and "dqn-pre-cnn (RL, best checkpoint)" in text
    assert "Obstacles on the route" in text and "cloned PilotNet (this demo)" in text
    assert "It was not warned and hit 0 obstacles on its whole route." in text  # 6 s of a route: it never reaches the box
    assert "What the full commands reach" in text and "not run" not in text  # every stage ran
    for name in ("autonomous_lap.mp4", "obstacle_avoided.mp4"):
        cap = cv2.VideoCapture(str(demo / name))
        ok, frame = cap.read()
        assert ok and frame.shape[:2] == (400, 960), name
    for f in ("pilots/pilotnet/model.onnx", "pilots/pilotnet/loss.png", "pilots/dqn-pre-cnn/learning_curve.png"):
        assert (demo / f).stat().st_size > 0, f
    assert sorted(p.name for p in demo.iterdir() if p.is_dir()) == ["analysis", "data", "evaluation", "pilots"]
    assert not (demo / "data" / ".drivelab_cache").exists()  # the training's decoded frames are not left behind
    assert not list((demo / "evaluation").glob("trajectory_track*.png"))  # one summary plot and the worst tracks instead
    ev = json.loads((demo / "evaluation" / "evaluation.json").read_text())
    assert [p["pilot"] for p in ev["pilots"]] == ["cloned PilotNet (this demo)", "expert"]
    rl = json.loads((demo / "evaluation" / "rl_evaluation.json").read_text())["pilots"][0]
    assert rl["pilot"] == "dqn-pre-cnn (RL, best checkpoint)" and rl["overall"]["tracks"] == 1
    agv = json.loads((demo / "evaluation" / "agv_evaluation.json").read_text())["pilots"]
    assert [len(p["runs"]) for p in agv] == [1, 1, 1] and agv[0]["runs"][0]["scenario"] == "lane_box"


def test_demo_json_holds_each_sections_pilots(tiny_demo):
    demo = tiny_demo.parent
    summary = json.loads((demo / "demo.json").read_text())
    assert summary["config"]["eval_tracks"] == [10000] and {"train", "evaluate", "agv", "rl_train"} <= set(summary["times_s"])
    cloning, obstacles, rl = (summary["sections"][k] for k in ("cloning", "obstacles", "rl"))
    assert list(summary["sections"]) == ["cloning", "obstacles", "rl"]
    assert [(p["name"], p["folder"]) for p in cloning["pilots"]] == [("cloned PilotNet (this demo)", "pilots/pilotnet"), ("expert", None)]
    assert [(p["name"], p["folder"]) for p in rl["pilots"]] == [
        ("cloned PilotNet (this demo)", "pilots/pilotnet"),
        ("dqn-pre-cnn (RL, best checkpoint)", "pilots/dqn-pre-cnn"),
        ("expert", None),
    ]
    assert [(p["name"], p["folder"]) for p in obstacles["pilots"]] == [
        ("expert-avoid", None),
        ("cloned PilotNet (this demo)", "pilots/pilotnet"),
        ("expert", None),
    ]
    assert obstacles["pilots"][0]["overall"]["runs"] == 1 and obstacles["pilots"][0]["overall"]["min_clearance_m"] is None  # no pass
    assert rl["env_steps"] == 200 and rl["best"]["env_steps"] in (100, 200) and rl["checkpoint"] == "best"
    assert cloning["training"]["epochs_done"] == 1 and cloning["training"]["rows"] > 0
    for p in cloning["pilots"] + rl["pilots"]:
        assert p["overall"]["tracks"] == 1 and 0.0 <= p["overall"]["mean_track_autonomy_pct"] <= 100.0
        assert p["worst_track"]["track"] == 10000 and (demo / p["worst_track"]["plot"]).stat().st_size > 0
    for section in (cloning, obstacles, rl):
        assert (demo / section["evaluation"]).exists()
    assert (demo / cloning["summary_plot"]).exists() and (demo / cloning["video"]).exists() and (demo / obstacles["video"]).exists()


def test_every_pilot_the_demo_trains_is_gradable_by_evaluate(tiny_demo, capsys):
    demo = tiny_demo.parent
    summary = json.loads((demo / "demo.json").read_text())
    folders = {p["folder"] for s in summary["sections"].values() for p in s["pilots"] if p["folder"]}
    assert folders == {"pilots/pilotnet", "pilots/dqn-pre-cnn"} == {f"pilots/{p.name}" for p in (demo / "pilots").iterdir()}
    for folder in sorted(folders):
        assert main(["evaluate", str(demo / folder), "--tracks", "10001", "--max-seconds", "2", "--no-expert"]) == 0
        assert Path(folder).name in capsys.readouterr().out


def test_drive_and_evaluate_commands_with_a_model(tiny_demo, tmp_path, capsys):
    model = tiny_demo.parent / "pilots" / "pilotnet"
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


def test_table_names_say_which_run_a_checkpoint_belongs_to(tmp_path, monkeypatch):
    from drivelab.driving.evaluate import unique_names
    from drivelab.driving.pilots import PilotSpec

    specs = [PilotSpec("rl", "runs/cnn/checkpoint"), PilotSpec("rl", "runs/cnn/best"), PilotSpec("model", "out/model"), PilotSpec("expert")]
    assert unique_names(specs) == ["cnn/checkpoint", "cnn/best", "model", "expert"]
    assert unique_names([PilotSpec("rl", "a/run/best"), PilotSpec("rl", "b/run/best")]) == ["a/run/best", "b/run/best"]
    monkeypatch.chdir(tmp_path)
    assert PilotSpec("rl", "checkpoint").label == f"{tmp_path.name}/checkpoint"
