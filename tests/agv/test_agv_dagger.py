"""DAgger recordings: another pilot drives, the avoiding expert labels each frame with its way out from there."""

from __future__ import annotations

import csv
import json
from pathlib import Path

from drivelab.agv.record import record_scenarios
from drivelab.data.record import Recorder
from drivelab.driving import RecorderPart, drive
from drivelab.driving.parts import AvoidingExpertLabelPart
from drivelab.driving.pilots import AvoidingExpertPilot, ExpertPilot, pilot_spec
from drivelab.sim.expert import ExpertConfig
from drivelab.sim.scenario import Obstacle, Scenario
from drivelab.sim.simulator import SimConfig, Simulator
from drivelab.sim.world import WorldConfig
from drivelab.types import Controls

CFG = SimConfig(world=WorldConfig(scenery=False))


def _rows(folder: Path) -> list[tuple[float, float, dict, dict]]:
    """(logged steering, executed steering, ground truth row, obstacle row) per recorded frame."""
    with open(folder / "driving_log.csv", newline="") as f:
        log = list(csv.reader(f))
    with open(folder / "ground_truth.csv", newline="") as f:
        gt = {r["center"]: r for r in csv.DictReader(f)}
    with open(folder / "obstacles.csv", newline="") as f:
        ob = {r["center"]: r for r in csv.DictReader(f)}
    return [(float(r[3]), float(gt[r[0]]["executed_steering"]), gt[r[0]], ob[r[0]]) for r in log]


def test_the_avoiding_expert_labels_the_way_round_while_a_pilot_that_knows_no_obstacles_drives_at_it(tmp_path: Path) -> None:
    sim = Simulator(3, CFG)
    sc = Scenario("one box", (Obstacle("box", 40.0, sim.track.lane_offset_m),), route_m=60.0)
    rec = Recorder(tmp_path, cameras=("center",), fps=5.0)
    parts = [AvoidingExpertLabelPart(ExpertConfig(speed_mph=9.0)), RecorderPart(rec)]
    res = drive(sim, ExpertPilot(ExpertConfig(speed_mph=9.0)), laps=None, max_seconds=10.0, parts=parts, scenario=sc, progress=False)
    rec.close()
    assert res.collision_steps > 0  # the lane expert drove into the box ...
    rows = _rows(tmp_path)
    near = [(lab, exe) for lab, exe, _, o in rows if o["in_path"] == "1" and float(o["distance_m"]) < 10.0]
    far = [(lab, exe) for lab, exe, _, o in rows if o["in_path"] == "1" and float(o["distance_m"]) > 25.0]
    assert near and far
    # ... while the labels say: steer left (negative), round it; far from the box both follow the lane alike
    assert min(lab - exe for lab, exe in near) < -0.3
    assert max(abs(lab - exe) for lab, exe in far) < 0.05
    # the label is the one expert-avoid itself would log in that state: from the same start, the first frames agree
    ref = tmp_path / "ref"
    rec = Recorder(ref, cameras=("center",), fps=5.0)
    drive(
        sim,
        AvoidingExpertPilot(ExpertConfig(speed_mph=9.0)),
        laps=None,
        max_seconds=2.0,
        parts=[RecorderPart(rec)],
        scenario=sc,
        progress=False,
    )
    rec.close()
    assert [round(r[0], 4) for r in _rows(ref)[:5]] == [round(r[0], 4) for r in rows[:5]]


class _Standing:
    name, cameras = "standing", ("center",)

    def reset(self) -> None:
        pass

    def act(self, obs):  # noqa: ANN001, ANN201
        return Controls(throttle=0.0, steering=0.0, brake=1.0)


def test_a_pilot_standing_still_is_recorded_only_for_max_standing_s(tmp_path: Path) -> None:
    sim = Simulator(3, CFG)
    rec = Recorder(tmp_path, cameras=("center", "left"), fps=10.0)
    drive(sim, _Standing(), laps=None, max_seconds=5.0, parts=[RecorderPart(rec, max_standing_s=1.0)], progress=False)
    rec.close()
    with open(tmp_path / "driving_log.csv", newline="") as f:
        log = list(csv.reader(f))
    assert 9 <= len(log) <= 13  # about 1 s of the 5 at 10 frames/s
    assert all(r[0] and r[1] for r in log)  # every written row has its frames


def test_record_with_a_pilot_says_who_drove_and_who_labelled(tmp_path: Path) -> None:
    res = record_scenarios(
        tmp_path, [2], ["lane_box"], [0], fps=5.0, sim_config=CFG, progress=False, max_seconds=3.0, pilot=pilot_spec("expert")
    )
    meta = json.loads((tmp_path / "drivelab.json").read_text())["recordings"][-1]
    assert res["drives"] == 1 and res["rows"] >= 14
    assert meta["pilot"] == "expert" and meta["labels"] == "expert-avoid" and meta["noise_std"] == 0.0


def test_the_returns_after_a_pass_are_the_rows_off_the_lane_with_the_obstacle_behind_and_the_lane_clear(tmp_path: Path) -> None:
    from drivelab.agv.record import split_passing, split_returning

    record_scenarios(tmp_path / "rec", [2], ["lane_box"], [0], fps=10.0, sim_config=CFG, progress=False, cameras=("center",))
    rows = _rows(tmp_path / "rec")
    folder, n = split_returning(tmp_path / "rec", tmp_path / "split")
    with open(folder / "driving_log.csv", newline="") as f:
        back = {Path(r[0]).name for r in csv.reader(f)}
    assert n == len(back) >= 10 and folder == tmp_path / "split" / "returning"
    times = [(float(g["time_s"]), float(g["lateral_offset_m"]), Path(g["center"]).name in back) for _, _, g, _ in rows]
    off = [t for t, o, _ in times if abs(o) > 1.0]
    assert off  # the expert passed the box
    chosen = [(t, o) for t, o, b in times if b]
    assert all(abs(o) > 0.25 for _, o in chosen)
    # the way back, not the way out or the plateau: after the widest offset, down to the lane
    widest_t, widest = max(times, key=lambda x: abs(x[1]))[:2]
    assert min(t for t, _ in chosen) >= widest_t - 0.5 and max(t for t, _ in chosen) <= max(off) + 3.0
    assert abs(chosen[0][1]) > 0.8 * abs(widest) and abs(chosen[-1][1]) < 0.5 < abs(widest)
    passing, _, n_pass, _ = split_passing(tmp_path / "rec", tmp_path / "split")
    with open(passing / "driving_log.csv", newline="") as f:
        assert back <= {Path(r[0]).name for r in csv.reader(f)}  # every return row is a passing row of the avoiding network
    assert n_pass > n
