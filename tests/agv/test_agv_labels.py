"""The recorder's obstacle labels, the camera estimator's interface, the drawn fields and the command line's errors."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from drivelab.cli import main
from drivelab.data.reader import read_log, read_obstacle_labels
from drivelab.data.record import Recorder
from drivelab.driving import RecorderPart, drive
from drivelab.driving.agv import WarningPart, draw_fields
from drivelab.driving.pilots import AvoidingExpertPilot
from drivelab.sim.expert import ExpertConfig
from drivelab.sim.scenario import Obstacle, Scenario
from drivelab.sim.simulator import SimConfig, Simulator
from drivelab.sim.world import WorldConfig

CFG = SimConfig(world=WorldConfig(scenery=False))


def test_the_recorder_labels_the_nearest_in_path_obstacle(tmp_path: Path) -> None:
    sim = Simulator(3, CFG)
    rec = Recorder(tmp_path, cameras=("center",), fps=5.0)
    sc = Scenario("one box", (Obstacle("box", 40.0, sim.track.lane_offset_m),), route_m=60.0)
    drive(
        sim,
        AvoidingExpertPilot(ExpertConfig(speed_mph=9.0)),
        laps=None,
        max_seconds=12.0,
        parts=[RecorderPart(rec)],
        scenario=sc,
        progress=False,
    )
    rec.close()
    labels = read_obstacle_labels(tmp_path)
    log = read_log(tmp_path)  # the Udacity log is unchanged
    assert len(labels) == len(log) > 30
    rows = [labels[c] for c in log.center]
    seen = [r for r in rows if r["in_path"]]
    assert seen and all(r["kind"] == "box" and 0 <= r["distance_m"] <= 60.0 for r in seen)
    dists = [r["distance_m"] for r in seen]
    assert dists[0] == pytest.approx(40.0 - 0.5 - 2.25, abs=1.0) and dists == sorted(dists, reverse=True)  # it comes closer
    assert not rows[-1]["in_path"] and math.isnan(rows[-1]["distance_m"])  # passed: nothing ahead any more
    plain = tmp_path / "plain"
    rec = Recorder(plain, cameras=("center",), fps=5.0)
    drive(sim, AvoidingExpertPilot(), laps=None, max_seconds=2.0, parts=[RecorderPart(rec)], scenario=Scenario(), progress=False)
    rec.close()
    assert read_obstacle_labels(plain) == {} and not (plain / "obstacles.csv").exists()


def test_the_fields_are_drawn_and_the_active_one_filled() -> None:
    sim = Simulator(3, CFG)
    part = WarningPart()
    img = np.full((240, 240, 3), 90, np.uint8)
    clear = draw_fields(img, 50.0, sim.config.vehicle, 4.0, part)
    part.state = "warning"
    warn = draw_fields(img, 50.0, sim.config.vehicle, 4.0, part)
    assert (clear != img).any() and (warn != clear).sum() > 500


def test_the_command_line_lists_valid_scenarios_and_seeds(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["evaluate", "expert", "--scenario", "lane_bx", "--tracks", "10000"]) == 2
    err = capsys.readouterr().err
    assert "unknown scenario 'lane_bx'" in err and "lane_box" in err and "road_blocked" in err
    with pytest.raises(SystemExit):
        main(["evaluate", "expert", "--scenario", "lane_box", "--scenario-seeds", "9-x"])
    assert "10000 held out" in capsys.readouterr().err


def test_the_camera_estimator_reads_only_the_center_frame() -> None:
    torch = pytest.importorskip("torch")
    from drivelab.agv.perception import ObstacleNet, PerceptionEstimator
    from drivelab.types import Observation

    torch.manual_seed(0)
    est = PerceptionEstimator(net=ObstacleNet().eval())
    frame = np.zeros((160, 320, 3), np.uint8)
    e = est.estimate(Observation(frames={"center": frame}, speed_mps=4.0, time_s=0.0))  # no ground truth at all
    assert est.cameras == ("center",) and 0.0 <= e.score <= 1.0 and (e.in_path or math.isinf(e.distance_m))
