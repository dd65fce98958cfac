"""Recordings on the episode engine: the same files in this process, in a pool and on Ray, and a run stopped half way
leaves the finished drives in a valid log that the next run appends to."""

import filecmp
import importlib
import json
import os
from datetime import datetime
from pathlib import Path

import pytest

from drivelab.agv.record import record_scenarios
from drivelab.data.reader import read_log
from drivelab.driving.backends import InProcess, ProcessPool, RayBackend
from drivelab.driving.episodes import Episode
from drivelab.driving.parts import RecordingRecipe
from drivelab.driving.pilots import ExpertSpec
from drivelab.driving.record import SCRATCH_NAME, record, record_episodes
from drivelab.sim.expert import ExpertConfig
from drivelab.sim.simulator import SimConfig
from drivelab.sim.world import WorldConfig

NO_SCENERY = SimConfig(world=WorldConfig(scenery=False))
CLOCK = datetime(2026, 1, 2, 3, 4, 5)
FILES = ("driving_log.csv", "ground_truth.csv", "obstacles.csv", "drivelab.json")


def _record_both(out: Path, backend) -> None:
    # appended to an existing recording, with a track driven twice (in the order given)
    record(out / "rec", [3], laps=None, seconds=0.5, progress=False, sim_config=NO_SCENERY, cameras=("center",), clock_start=CLOCK)
    record(
        out / "rec",
        [1, 2, 1],
        laps=None,
        seconds=1.0,
        noise_std=0.1,
        progress=False,
        sim_config=NO_SCENERY,
        cameras=("center", "right"),
        clock_start=CLOCK,
        header=True,
        backend=backend,
    )
    record_scenarios(
        out / "agv",
        [2, 3],
        ["lane_box", "stopped_car"],
        [0],
        fps=5.0,
        sim_config=NO_SCENERY,
        progress=False,
        max_seconds=2.0,
        cameras=("center",),
        backend=backend,
        clock_start=CLOCK,
    )


def _files(folder: Path) -> dict[str, str]:
    return {n: (folder / n).read_text().replace(str(folder.resolve()), "ROOT") for n in FILES if (folder / n).exists()}


def _same_images(a: Path, b: Path) -> bool:
    names = sorted(os.listdir(a / "IMG"))
    return names == sorted(os.listdir(b / "IMG")) and all(filecmp.cmp(a / "IMG" / n, b / "IMG" / n, shallow=False) for n in names)


def test_the_same_recordings_in_this_process_in_a_pool_and_on_ray(tmp_path, ray_local):
    for name, backend in [("here", InProcess()), ("pool", ProcessPool(2)), ("ray", RayBackend())]:
        _record_both(tmp_path / name, backend)
    here = tmp_path / "here"
    log = read_log(here / "rec", strict=True)
    assert len(log) == 15 + 3 * 30
    assert [r["track"] for r in json.loads((here / "rec" / "drivelab.json").read_text())["recordings"]] == [3, 1, 2, 1]
    assert len(read_log(here / "agv", strict=True)) == 4 * 10 and (here / "agv" / "obstacles.csv").exists()
    for name in ("pool", "ray"):
        for kind in ("rec", "agv"):
            assert _files(tmp_path / name / kind) == _files(here / kind), (name, kind)
            assert _same_images(tmp_path / name / kind, here / kind), (name, kind)
            assert not (tmp_path / name / kind / SCRATCH_NAME).exists()


def _episodes(tracks: list[int]) -> list[Episode]:
    recipe = RecordingRecipe(("center",), 10.0, (("drive", "test"),))
    return [
        Episode(ExpertSpec(ExpertConfig(noise_std=0.1), seed=k), t, sim_config=NO_SCENERY, laps=None, max_seconds=1.0, parts=(recipe,))
        for k, t in enumerate(tracks)
    ]


def test_a_failed_drive_keeps_the_drives_before_it_in_a_log_the_next_run_appends_to(tmp_path):
    out = tmp_path / "out"
    with pytest.raises(ValueError, match="track seed must be an integer >= 0"):  # the third drive's track does not exist
        record_episodes(out, _episodes([1, 2, -1]), ProcessPool(1), clock_start=CLOCK, progress=False)
    log = read_log(out, strict=True)
    assert len(log) == 2 * 10 and set(log.ground_truth["track"]) == {1.0, 2.0}
    assert not (out / SCRATCH_NAME).exists()
    _, rows = record_episodes(out, _episodes([4]), InProcess(), clock_start=CLOCK, progress=False)
    log = read_log(out, strict=True)
    assert rows == 10 and len(log) == 30 and len(set(log.center)) == 30
    assert [os.path.basename(p) for p in log.center] == sorted(os.path.basename(p) for p in log.center)
    assert json.loads((out / "drivelab.json").read_text())["tracks"] == [1, 2, 4]


def test_ctrl_c_after_the_first_drive_keeps_it_in_a_valid_log(tmp_path, monkeypatch):
    record_mod = importlib.import_module("drivelab.driving.record")  # the package's `record` is the function
    real, appended = record_mod.append_recording, []

    def append_then_ctrl_c(*args, **kwargs):
        if appended:
            raise KeyboardInterrupt
        appended.append(real(*args, **kwargs))
        return appended[-1]

    monkeypatch.setattr(record_mod, "append_recording", append_then_ctrl_c)
    out = tmp_path / "out"
    with pytest.raises(KeyboardInterrupt):
        record_episodes(out, _episodes([1, 2, 3]), ProcessPool(1), clock_start=CLOCK, progress=False)
    assert appended == [10] and len(read_log(out, strict=True)) == 10
    assert not (out / SCRATCH_NAME).exists()  # the drives not appended leave nothing behind


def test_record_and_agv_record_take_jobs(tmp_path):
    from drivelab.cli import main

    rc = main(["record", str(tmp_path / "rec"), "--track", "1,2", "--seconds", "0.5", "--cameras", "center", "--no-scenery", "--jobs", "2"])
    assert rc == 0 and len(read_log(tmp_path / "rec", strict=True)) == 2 * 15
    rc = main(["agv", "record", "--out", str(tmp_path / "agv"), "--tracks", "1,2", "--scenarios", "lane_box", "--fps", "5",
               "--drive-seconds", "1", "--no-scenery", "--jobs", "2"])  # fmt: skip
    assert rc == 0 and len(read_log(tmp_path / "agv", strict=True)) == 2 * 5
    assert main(["record", str(tmp_path / "x"), "--track", "1", "--jobs", "0"]) == 2 and not (tmp_path / "x").exists()
