import csv
import json
import os
import re
import signal
import subprocess
import sys
import time
from dataclasses import replace
from datetime import datetime

import cv2
import numpy as np
import pytest

from drivelab.data.reader import read_log
from drivelab.driving.record import record
from drivelab.sim.simulator import SimConfig
from drivelab.sim.world import WorldConfig
from drivelab.types import Controls

NAME = re.compile(r"^(center|left|right)_\d{4}_\d{2}_\d{2}_\d{2}_\d{2}_\d{2}_\d{3}\.jpg$")


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    out = tmp_path_factory.mktemp("rec")
    summary = record(out, [3], laps=None, seconds=3.0, noise_std=0.1, progress=False, clock_start=datetime(2026, 1, 2, 3, 4, 5))
    return out, summary


def test_log_is_udacity_format(recording):
    out, summary = recording
    text = (out / "driving_log.csv").read_text()
    rows = list(csv.reader(text.splitlines()))
    assert len(rows) == summary["rows"] == 90  # 3 s at 30 fps, no header
    names = set()
    for r in rows:
        assert len(r) == 7
        for path in r[:3]:
            assert os.path.isabs(path) and NAME.match(os.path.basename(path)), path
            img = cv2.imread(path)
            assert img is not None and img.shape == (160, 320, 3)
            names.add(os.path.basename(path))
        steering, throttle, brake, speed = map(float, r[3:])
        assert -1 <= steering <= 1 and 0 <= throttle <= 1 and 0 <= brake <= 1 and 0 <= speed <= 30
    assert len(names) == 3 * len(rows)  # unique file names
    assert "center_2026_01_02_03_04_05_000.jpg" in names and "center_2026_01_02_03_04_05_033.jpg" in names
    centers = [os.path.basename(r[0]) for r in rows]
    assert centers == sorted(centers)  # rows in the order of their frames
    assert ";" not in text and not re.search(r"\d,\d{3,}", text.replace("\n", " "))  # '.' decimals only


def test_side_files_ground_truth_and_meta(recording):
    out, _ = recording
    meta = json.loads((out / "drivelab.json").read_text())
    assert meta["tracks"] == [3] and meta["fps"] == 30.0
    assert set(meta["cameras"]) == {"center", "left", "right"}
    assert np.asarray(meta["cameras"]["center"]["K"]).shape == (3, 3)
    gt = list(csv.DictReader((out / "ground_truth.csv").read_text().splitlines()))
    assert len(gt) == 90
    assert {"lateral_offset_m", "heading_error_rad", "curvature_inv_m", "x_m", "y_m", "yaw_rad"} <= set(gt[0])
    log = read_log(out)
    assert log.ground_truth is not None and len(log.ground_truth["curvature_inv_m"]) == len(log)
    # the curvature label is NVIDIA's 1/r of the logged steering (bicycle model, right +)
    k = np.tan(log.steering * np.radians(25)) / 2.7
    assert np.allclose(log.ground_truth["curvature_inv_m"], k, atol=1e-5)


def test_noise_labels_differ_from_executed_commands(recording):
    out, _ = recording
    log = read_log(out)
    executed = log.ground_truth["executed_steering"]
    assert np.abs(executed - log.steering).max() > 0.02


def test_append_and_header(tmp_path):
    cfg = SimConfig(world=WorldConfig(scenery=False))
    record(tmp_path, [1], laps=None, seconds=1.0, progress=False, header=True, sim_config=cfg, cameras=("center",))
    record(tmp_path, [2], laps=None, seconds=1.0, progress=False, header=True, sim_config=cfg, cameras=("center",))
    lines = (tmp_path / "driving_log.csv").read_text().splitlines()
    assert lines[0] == "center,left,right,steering,throttle,brake,speed"
    assert sum(1 for line in lines if line.startswith("center")) == 1
    assert len(lines) == 1 + 60
    log = read_log(tmp_path, strict=True)
    assert len(set(map(os.path.basename, log.center))) == 60
    assert json.loads((tmp_path / "drivelab.json").read_text())["tracks"] == [1, 2]


def test_fps_subsamples_the_30_hz_simulation(tmp_path):
    record(
        tmp_path,
        [1],
        laps=None,
        seconds=2.0,
        fps=10,
        progress=False,
        cameras=("center",),
        sim_config=SimConfig(world=WorldConfig(scenery=False)),
    )
    log = read_log(tmp_path)
    assert len(log) == 20
    t = log.timestamps_s()
    assert np.allclose(np.diff(t), 0.1, atol=0.002)


def test_unknown_camera_fails_before_writing(tmp_path):
    with pytest.raises(ValueError, match="unknown camera name 'roof'"):
        record(tmp_path / "x", [1], seconds=1.0, laps=None, cameras=("roof",), progress=False)
    assert not (tmp_path / "x").exists()


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGINT], ids=["kill-9", "ctrl-c"])
def test_a_killed_recording_leaves_a_valid_log_that_can_be_appended(tmp_path, sig):
    out = tmp_path / "killed"
    cmd = [sys.executable, "-m", "drivelab", "record", str(out), "--track", "5", "--seconds", "600", "--no-scenery"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    log_path = out / "driving_log.csv"
    deadline = time.time() + 60
    while time.time() < deadline and proc.poll() is None:
        if log_path.exists() and log_path.stat().st_size > 40_000:
            break
        time.sleep(0.05)
    assert proc.poll() is None, "the recording ended before it could be killed"
    os.kill(proc.pid, sig)
    proc.wait()
    log = read_log(out, strict=True)  # every completed row has complete images
    assert len(log) > 50
    n = len(log)
    record(out, [6], laps=None, seconds=1.0, progress=False, sim_config=SimConfig(world=WorldConfig(scenery=False)))
    log2 = read_log(out, strict=True)
    assert len(log2) == n + 30
    assert not [p for p in (out / "IMG").iterdir() if p.name.endswith(".tmp")]  # no half-written leftovers


def _plain_sim():
    from drivelab.sim.simulator import Simulator

    return Simulator(1, SimConfig(world=WorldConfig(scenery=False)))


def test_a_writer_error_reaches_the_main_thread_and_no_row_names_a_missing_image(tmp_path, monkeypatch):
    import drivelab.data.record as rec_mod

    real_write, written = rec_mod.atomic_write_bytes, []

    def write_until_the_disk_is_full(path, data):
        if len(written) == 7:  # the third frame's second image
            raise OSError(28, "No space left on device")
        written.append(path)
        real_write(path, data)

    monkeypatch.setattr(rec_mod, "atomic_write_bytes", write_until_the_disk_is_full)
    sim = _plain_sim()
    rec = rec_mod.Recorder(tmp_path)
    rec.start_track(sim, {})
    c = Controls(0.0, 0.5, 0.0)
    with pytest.raises(RuntimeError, match="recording to .* failed") as err:
        for _ in range(30):  # the error shows at a later write, or at close
            rec.write(sim, sim.step(0.5, 0.0, 0.0), sim.render(["center", "left", "right"]), c, c)
        rec.close()
    assert isinstance(err.value.__cause__, OSError)
    with pytest.raises(RuntimeError):
        rec.close()
    assert len(read_log(tmp_path, strict=True)) == 2  # the third frame's images are not all there: no row for it


def test_the_queue_bounds_memory_a_slow_disk_holds_the_drive_back(tmp_path, monkeypatch):
    import threading

    import drivelab.data.record as rec_mod

    disk = threading.Event()
    real_write = rec_mod.atomic_write_bytes
    monkeypatch.setattr(rec_mod, "atomic_write_bytes", lambda path, data: (disk.wait(), real_write(path, data)))
    sim = _plain_sim()
    rec = rec_mod.Recorder(tmp_path, queue_size=4)
    rec.start_track(sim, {})
    c, gt, frames = Controls(0.0, 0.5, 0.0), sim.step(0.5, 0.0, 0.0), sim.render(["center", "left", "right"])
    fed = []

    def feed():
        for k in range(20):
            rec.write(sim, replace(gt, time_s=k / 30), frames, c, c)
            fed.append(k)

    feeder = threading.Thread(target=feed)
    feeder.start()
    time.sleep(0.5)
    assert len(fed) <= 4 + 1  # the queue's frames, and the one the writer holds
    disk.set()
    feeder.join(10)
    rec.close()
    assert len(fed) == rec.rows == 20
