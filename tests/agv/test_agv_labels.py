"""The recorder's obstacle labels, the camera estimator's interface, the drawn fields and the command line's errors."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from drivelab.cli import main
from drivelab.data.reader import read_log, read_obstacle_labels
from drivelab.data.record import Recorder
from drivelab.driving import RecorderPart, drive
from drivelab.driving.pilots import AvoidingExpertPilot
from drivelab.driving.warning import WarningPart, draw_fields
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


def test_from_the_other_lane_the_next_obstacle_is_in_the_cars_lane_but_not_in_its_path() -> None:
    from drivelab.driving.loop import BasePart
    from drivelab.sim.avoidance import nearest_in_lane, nearest_in_path

    sim = Simulator(3, CFG)
    lane = sim.track.lane_offset_m
    # two boxes in the car's lane, a cone in the other lane before them
    sc = Scenario("two boxes", (Obstacle("box", 40.0, lane), Obstacle("box", 62.0, lane), Obstacle("cone", 25.0, -lane)), route_m=90.0)
    seen: list[tuple[float, object, object]] = []
    other: list[object] = []

    class Labels(BasePart):
        def on_step(self, step) -> None:  # noqa: ANN001
            g = step.gt
            seen.append((g.lateral_offset_m, nearest_in_path(sim.track, sc, g), nearest_in_lane(sim.track, sc, g, max_distance_m=40.0)))
            other.append(nearest_in_lane(sim.track, sc, g, max_distance_m=40.0, other=True))

    drive(sim, AvoidingExpertPilot(ExpertConfig(speed_mph=9.0)), laps=None, max_seconds=30.0, parts=[Labels()], scenario=sc, progress=False)
    out = [(path, inlane) for off, path, inlane in seen if abs(off) > 2.0]  # out in the other lane, passing both boxes
    assert out and all(path is None for path, _ in out)  # nothing in the car's path there ...
    assert any(inlane is not None and inlane.index == 1 and inlane.distance_m > 3.0 for _, inlane in out)  # ... but the next box
    start = [(path, inlane) for off, path, inlane in seen[:20]]  # in its own lane the two agree
    assert all(path is not None and inlane is not None and path.index == inlane.index == 0 for path, inlane in start)
    assert other[0] is not None and other[0].index == 2  # the other lane's (the car's lane on the mirrored frame) ...
    assert all(o is None for o in other[-10:])  # ... passed by the end


def test_a_v1_perception_model_still_loads_and_reads_no_lane_a_v2_one_does(tmp_path: Path) -> None:
    pytest.importorskip("torch")
    from dataclasses import replace

    from drivelab.agv import perception as P
    from drivelab.errors import FileFormatError
    from drivelab.types import Observation

    obs = Observation(frames={"center": np.zeros((160, 320, 3), np.uint8)}, speed_mps=4.0, time_s=0.0)
    P.save(P.ObstacleNet(2), replace(P.PerceptionCard(), architecture="obstacle-net-v1"), tmp_path / "v1")
    P.save(P.ObstacleNet(), P.PerceptionCard(lane_threshold=0.01), tmp_path / "v2")
    v1, v2 = P.PerceptionEstimator(tmp_path / "v1"), P.PerceptionEstimator(tmp_path / "v2")
    v1.estimate(obs)
    v2.estimate(obs)
    assert not v1.reads_lane and v1.lane_estimate is None and v1.lane(obs) is None
    assert v2.reads_lane and v2.lane_estimate is not None and v2.lane_estimate.in_path  # any score passes 0.01
    assert v2.lane(obs) == v2.lane_estimate  # the same frame, read alone
    (tmp_path / "v2" / P.CARD_FILE).write_text((tmp_path / "v1" / P.CARD_FILE).read_text())  # v2 weights, a v1 card
    with pytest.raises(FileFormatError, match="obstacle-net-v1"):
        P.load(tmp_path / "v2")
    card = json.loads((tmp_path / "v1" / P.CARD_FILE).read_text())
    for bad, match in (
        ({**card, "architecture": "obstacle-net-v9"}, "obstacle-net-v9"),
        ({**card, "lane_threshold": 1.5}, "lane_threshold"),
    ):
        (tmp_path / "v1" / P.CARD_FILE).write_text(json.dumps(bad))
        with pytest.raises(FileFormatError, match=match):
            P.load(tmp_path / "v1")


def test_the_lane_head_learns_the_other_lanes_label_on_mirrored_frames() -> None:
    pytest.importorskip("torch")
    from drivelab.agv import perception as P

    # the car's lane taken, the other lane free, and the frames tell which side is which (bright on the left): only
    # mirrored training frames, labelled with the other lane, show the head a free lane on such a view
    rng = np.random.default_rng(0)
    x = rng.integers(0, 30, (240, 3, 80, 160), dtype=np.uint8)
    x[:, :, :, :80] += 200
    y = np.tile(np.array([[0.0, 1.0, 1.0, 0.25, 0.0, 1.0]], np.float32), (240, 1))
    net, m = P.train(x, y, epochs=6, progress=False)  # seeded: 1 epoch reads mirrored frames 0 % right, 2 epochs 100 %
    assert P.architecture_of(net) == "obstacle-net-v2"
    assert m["val_lane_accuracy"] > 0.9 and m["val_lane_mirrored_accuracy"] > 0.9
    v1, _ = P.train(x, y, epochs=1, progress=False, lane=False)
    assert P.architecture_of(v1) == "obstacle-net-v1"


def test_a_training_stopped_by_its_time_limit_says_so_and_one_without_a_limit_trains_every_step() -> None:
    pytest.importorskip("torch")
    from drivelab.agv import perception as P

    rng = np.random.default_rng(1)
    x = rng.integers(0, 255, (100, 3, 80, 160), dtype=np.uint8)
    y = np.stack([rng.integers(0, 2, 100), rng.random(100)], axis=1).astype(np.float32)
    _, whole = P.train(x, y, epochs=2, batch=30, progress=False, max_seconds=None)
    assert whole["steps"] == whole["steps_planned"] == 2 * 3  # 90 training frames, batches of 30
    _, cut = P.train(x, y, epochs=2, batch=30, progress=False, max_seconds=1e-9)
    assert cut["steps"] == 1 and cut["steps_planned"] == 6


def test_the_same_frames_train_the_same_network_whatever_their_memory_layout() -> None:
    pytest.importorskip("torch")
    import torch

    from drivelab.agv import perception as P

    # preprocess() gives channels-last views, Frames and from_recordings() C-ordered arrays (a list of views stacked, as
    # collect() once did, stays channels-last): the convolutions' sums depend on the layout, so the same seed gave
    # other networks
    rng = np.random.default_rng(2)
    hwc = rng.integers(0, 255, (96, 80, 160, 3), dtype=np.uint8)
    channels_last = hwc.transpose(0, 3, 1, 2)
    assert not channels_last.flags.c_contiguous
    y = np.stack([rng.integers(0, 2, 96), rng.random(96)], axis=1).astype(np.float32)
    a, ma = P.train(channels_last, y, epochs=1, batch=32, progress=False, max_seconds=None)
    b, mb = P.train(np.ascontiguousarray(channels_last), y, epochs=1, batch=32, progress=False, max_seconds=None)
    assert all(torch.equal(p, q) for p, q in zip(a.state_dict().values(), b.state_dict().values(), strict=True))
    assert ma["val_accuracy"] == mb["val_accuracy"] and ma["val_distance_mae_m"] == mb["val_distance_mae_m"]


def test_frames_gathered_in_chunks_join_in_order_and_are_freed() -> None:
    pytest.importorskip("torch")
    from drivelab.agv import perception as P

    rng = np.random.default_rng(3)
    frames = rng.integers(0, 255, (P.Frames.CHUNK + 5, 3, 80, 160), dtype=np.uint8)
    collected, recorded = P.Frames(), P.Frames()
    for i, f in enumerate(frames):  # one chunk and a part of the next
        collected.append(f, (float(i % 2), i / 1e4) * 3 if i % 3 else (0.0, 1.0))  # 6 columns, or 2 (the lane nan)
    xr = rng.integers(0, 255, (7, 3, 80, 160), dtype=np.uint8)
    yr = np.full((7, 6), np.nan, np.float32)
    yr[:, :2] = 1.0, 0.5
    recorded.extend(xr, yr)
    collected.append(frames[0], (1.0, 0.25))  # after the extend: a new chunk begins
    assert len(collected) == len(frames) + 1 and len(recorded) == 7
    x, y = P.Frames.join(collected, recorded)
    assert x.shape == (len(frames) + 8, 3, 80, 160) and y.shape == (len(frames) + 8, 6)
    assert np.array_equal(x[: len(frames)], frames) and np.array_equal(x[len(frames)], frames[0])
    assert np.array_equal(x[-7:], xr) and np.array_equal(y[-7:], yr, equal_nan=True)
    assert y[4].tolist() == pytest.approx([0.0, 4e-4] * 3) and np.isnan(y[3, 2:]).all() and y[3, :2].tolist() == [0.0, 1.0]
    assert y[len(frames), :2].tolist() == [1.0, 0.25]
    assert len(collected) == len(recorded) == 0 and not collected._x  # the chunks were let go
    with pytest.raises(ValueError, match=r"labels \(N, 6\)"):
        recorded.extend(xr, yr[:, :2])


def test_an_approach_around_a_circle_bends_as_its_lane_and_a_moving_car_has_none() -> None:
    from drivelab.agv.record import approach_curvature_inv_m
    from drivelab.sim.scenario import ScenarioConfig
    from drivelab.sim.track import Track

    track = Track.circle(30.0)
    box = ScenarioConfig("lane_box", 0).build(track)
    lane_k = abs(float(track.lane_curvature_inv_m(box.obstacles[0].s_m)))
    assert 1 / 35 < lane_k < 1 / 25 and approach_curvature_inv_m(track, box) == pytest.approx(lane_k, rel=1e-3)
    assert approach_curvature_inv_m(track, ScenarioConfig("slow_vehicle", 0).build(track)) == 0.0  # it drives
    straight = Scenario("box on the straight", (Obstacle("box", 60.0, 0.0),))
    line = Track.generate(3)
    assert approach_curvature_inv_m(line, straight) < approach_curvature_inv_m(track, box)


def test_bend_drives_are_the_tightest_approaches_of_the_pool_and_bad_requests_are_refused() -> None:
    from drivelab.agv.record import approach_curvature_inv_m, bend_drives
    from drivelab.errors import ConfigError
    from drivelab.sim.scenario import ScenarioConfig
    from drivelab.sim.track import Track

    pool, seeds, names = range(100, 104), range(6), ["lane_box", "slow_vehicle", "lane_cones"]
    drives = bend_drives(2, names, pool, seeds, skip={101}, progress=False)
    assert drives == bend_drives(2, names, pool, seeds, skip={101}, progress=False)  # deterministic
    tracks = list(dict.fromkeys(d.track for d in drives))
    assert len(tracks) == 2 and 101 not in tracks and [d.scenario for d in drives] == ["lane_box", "lane_cones"] * 2

    tracks_of = {t: Track.generate(t) for t in pool}  # each generated once (scored ~50 times)

    def score(t: int, name: str, s: int) -> float:
        track = tracks_of[t]
        return approach_curvature_inv_m(track, ScenarioConfig(name, s).build(track))

    box = {t: max(score(t, "lane_box", s) for s in seeds) for t in (100, 102, 103)}
    assert sorted(box, key=box.get, reverse=True)[:2] == tracks  # the two tightest, tightest first
    for d in drives:  # each scenario's seed is its tightest approach
        assert d.approach_curvature_inv_m == score(d.track, d.scenario, d.seed) == max(score(d.track, d.scenario, s) for s in seeds)
    with pytest.raises(ConfigError, match="count must be >= 1"):
        bend_drives(0, names, pool, seeds, progress=False)
    with pytest.raises(ConfigError, match="the pool has 3"):
        bend_drives(4, names, pool, seeds, skip={101}, progress=False)
    with pytest.raises(ConfigError, match="held out"):
        bend_drives(1, names, [10030], seeds, progress=False)


def test_train_perception_drives_the_bend_tracks_and_its_card_lists_them(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    pytest.importorskip("torch")
    from drivelab.agv import perception as P

    out = tmp_path / "perc"
    argv = ["agv", "train-perception", "--out", str(out), "--tracks", "0", "--seeds", "0", "--epochs", "1", "--every", "10",
            "--val-tracks", "1", "--drive-seconds", "3", "--no-scenery", "--no-lane",
            "--bend-tracks", "1", "--bend-pool", "100-102"]  # fmt: skip
    assert main(argv) == 0
    said = capsys.readouterr().out
    _, card = P.load(out)
    bends = card.train_bend_drives
    track = bends[0][0]
    assert track in (100, 101, 102) and {t for t, _, _ in bends} == {track}
    in_path = ["lane_box", "lane_cones", "stopped_car", "lane_blocked", "road_blocked"]
    assert [n for _, n, _ in bends] == [*in_path, "shoulder", "none"]
    assert f"bend tracks {track}: 5 drives at in-path obstacles per expert and 2 with none in the path" in said
    # 7 scenarios avoided, 5 bend drives by each expert and 2 by the avoiding one, 3 s each, every 10th frame
    assert card.samples == (7 + 2 * 5 + 2) * math.ceil(round(3.0 / CFG.dt_s) / 10)
    assert main([*argv[:3], str(tmp_path / "other"), *argv[4:-4], "--bend-tracks", "-1"]) == 2
    assert "--bend-tracks must be >= 0" in capsys.readouterr().err
