"""Appending a recording made apart (on its own clock) to a log gives the files one recorder writing both would have."""

import csv
import filecmp
import os
from datetime import datetime

import pytest

from drivelab.data import merge
from drivelab.data.merge import EPISODE_CLOCK, append_recording
from drivelab.data.reader import read_log
from drivelab.data.record import Recorder
from drivelab.errors import FileFormatError, MissingFileError
from drivelab.sim.scenario import ScenarioConfig
from drivelab.sim.simulator import SimConfig, Simulator
from drivelab.sim.world import WorldConfig
from drivelab.types import Controls

CLOCK = datetime(2026, 5, 6, 7, 8, 9)
CFG = SimConfig(world=WorldConfig(scenery=False), scenario=ScenarioConfig("lane_box", 0))


def _drive(rec: Recorder, track: int, frames: int, settings: dict) -> None:
    """``frames`` recorded frames of a gentle drive on ``track`` (with obstacles: obstacles.csv too)."""
    sim = Simulator(track, CFG)
    rec.start_track(sim, settings)
    c, gt, written = Controls(0.01 * track, 0.6, 0.0), sim.ground_truth, 0
    while written < frames:
        if rec.due(gt.time_s):
            rec.write(sim, gt, sim.render(list(rec.cameras)), c, c)
            written += 1
        gt = sim.step(c.steering, c.throttle, c.brake)


def _record(folder, track, frames, clock, header=False, relative=False):
    rec = Recorder(folder, cameras=("center", "left"), fps=10.0, header=header, clock_start=clock, relative_paths=relative)
    try:
        _drive(rec, track, frames, {"drive": track})
    finally:
        rec.close()


def _normalised(folder, name):
    return (folder / name).read_text().replace(str(folder.resolve()), "ROOT")


@pytest.mark.parametrize("relative", [False, True], ids=["absolute", "relative"])
def test_appended_recordings_are_the_files_one_recorder_after_another_writes(tmp_path, relative):
    direct, merged = tmp_path / "direct", tmp_path / "merged"
    for k, (track, frames) in enumerate([(1, 7), (2, 5), (1, 4)]):
        _record(direct, track, frames, CLOCK, header=True, relative=relative)  # a fresh recorder per drive, appending
        part = tmp_path / f"part{k}"
        _record(part, track, frames, EPISODE_CLOCK, relative=True)
        assert append_recording(merged, part, CLOCK, header=True, relative_paths=relative) == frames
        assert not part.exists()
    for name in ("driving_log.csv", "ground_truth.csv", "obstacles.csv", "drivelab.json"):
        assert _normalised(direct, name) == _normalised(merged, name), name
    names = sorted(os.listdir(direct / "IMG"))
    assert names == sorted(os.listdir(merged / "IMG")) and len(names) == 2 * 16
    assert all(filecmp.cmp(direct / "IMG" / n, merged / "IMG" / n, shallow=False) for n in names)
    log = read_log(merged, strict=True)
    assert len(log) == 16 and log.ground_truth is not None
    assert os.path.basename(log.center[0]) == "center_2026_05_06_07_08_09_000.jpg"
    assert os.path.basename(log.center[7]) == "center_2026_05_06_07_08_11_600.jpg"  # 2 s after the last frame, at 0.6 s


def test_an_interrupted_append_leaves_a_valid_log_that_the_next_append_follows(tmp_path, monkeypatch):
    out = tmp_path / "out"
    _record(tmp_path / "a", 1, 6, EPISODE_CLOCK, relative=True)
    append_recording(out, tmp_path / "a", CLOCK)
    _record(tmp_path / "b", 2, 6, EPISODE_CLOCK, relative=True)
    real_move, moved = merge._move, []

    def move_then_stop(src, dst):
        if len(moved) == 5:  # Ctrl-C half way through the images
            raise KeyboardInterrupt
        moved.append(dst)
        real_move(src, dst)

    monkeypatch.setattr(merge, "_move", move_then_stop)
    with pytest.raises(KeyboardInterrupt):
        append_recording(out, tmp_path / "b", CLOCK)
    monkeypatch.undo()
    assert len(read_log(out, strict=True)) == 6  # no row of the interrupted drive: their images were not all there
    _record(tmp_path / "c", 3, 4, EPISODE_CLOCK, relative=True)
    assert append_recording(out, tmp_path / "c", CLOCK) == 4
    log = read_log(out, strict=True)
    assert len(log) == 10 and len(set(log.center)) == 10
    stamps = [os.path.basename(p) for p in log.center]
    assert stamps == sorted(stamps)
    # the next drive starts after every image there, those the interrupted append moved too
    assert os.path.basename(log.center[6]) > max(os.path.basename(str(p)) for p in moved if "center" in str(p))


def test_append_refuses_what_it_cannot_move_exactly_and_names_the_file(tmp_path):
    _record(tmp_path / "a", 1, 3, EPISODE_CLOCK, relative=True)
    with pytest.raises(ValueError, match="whole millisecond"):
        append_recording(tmp_path / "out", tmp_path / "a", datetime(2026, 1, 1, 0, 0, 0, 1500))
    (tmp_path / "a" / "ground_truth.csv").unlink()
    with pytest.raises(MissingFileError, match="ground_truth.csv"):
        append_recording(tmp_path / "out", tmp_path / "a", CLOCK)
    _record(tmp_path / "b", 1, 3, EPISODE_CLOCK, relative=True)
    with open(tmp_path / "b" / "driving_log.csv", "a", newline="") as f:
        csv.writer(f, lineterminator="\n").writerow(["IMG/frame.jpg", "", "", "0", "0", "0", "0"])
    with pytest.raises(FileFormatError, match=r"driving_log.csv.*row 4: not an image name with a time"):
        append_recording(tmp_path / "out", tmp_path / "b", CLOCK)
    assert not (tmp_path / "out" / "driving_log.csv").exists()  # refused before anything was appended
