import json
import os
import re
import shutil
from datetime import datetime

import cv2
import numpy as np
import pytest
import torch

from drivelab.data import frame_cache as fc
from drivelab.data.augment import AugmentConfig
from drivelab.data.dataset import DrivingDataset, cameras_read
from drivelab.data.preprocess import read_rgb
from drivelab.data.reader import read_log, read_logs
from drivelab.driving.record import record
from drivelab.errors import FileFormatError

CAMERAS = ("center", "left", "right")


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    out = tmp_path_factory.mktemp("fc") / "rec"
    record(out, [2], laps=None, seconds=1.0, noise_std=0.1, progress=False, clock_start=datetime(2026, 3, 1, 12, 0, 0))
    return out


@pytest.fixture
def rec(recorded, tmp_path):
    """A fresh copy of the recording, without a cache."""
    return shutil.copytree(recorded, tmp_path / "rec")


def header(rec, camera="center"):
    return json.loads(fc.cache_paths(rec / "driving_log.csv", camera)[1].read_text())


def test_cached_frames_equal_the_decoded_jpegs(rec):
    log = read_log(rec)
    cache = fc.cache_frames(log, CAMERAS, progress=False)
    for cam in CAMERAS:
        for i in range(len(log)):
            assert np.array_equal(cache.frame(cam, 0, int(log.row[i])), read_rgb(log.images(cam)[i]))
    h = header(rec, "left")
    assert h["camera"] == "left" and h["rows"] == len(log) and h["image_shape"] == [160, 320, 3]
    frames = np.load(fc.cache_paths(rec / "driving_log.csv", "left")[0], mmap_mode="r", allow_pickle=False)
    assert frames.shape == (len(log), 160, 320, 3) and frames.dtype == np.uint8


def test_samples_are_the_same_with_and_without_the_cache(rec):
    log = read_log(rec)
    cache = fc.cache_frames(log, cameras_read(log, AugmentConfig()), progress=False)
    part = log.subset(np.arange(3, len(log), 2))  # a split's rows map to the whole log's frames
    plain, cached = (DrivingDataset(part, augment=AugmentConfig(), seed=5, frames=f) for f in (None, cache))
    for i in range(len(part)):
        (xa, ya), (xb, yb) = plain[i], cached[i]
        assert torch.equal(xa, xb) and torch.equal(ya, yb)


def test_a_changed_log_rebuilds_the_cache(rec):
    fc.cache_frames(read_log(rec), ["center"], progress=False)
    before = header(rec)
    log_file = rec / "driving_log.csv"
    lines = log_file.read_text().splitlines(keepends=True)
    log_file.write_text("".join(lines[:-3]))  # rows dropped
    fc.cache_frames(read_log(rec), ["center"], progress=False)
    assert header(rec)["rows"] == before["rows"] - 3 and header(rec)["log_fingerprint"] != before["log_fingerprint"]
    log = read_log(rec)
    changed = log.center[0]
    cv2.imwrite(changed, np.zeros((160, 320, 3), np.uint8))  # an image re-recorded under its name
    cache = fc.cache_frames(read_log(rec), ["center"], progress=False)
    assert not cache.frame("center", 0, int(log.row[0])).any()


def test_an_interrupted_build_is_not_used(rec, monkeypatch):
    log = read_log(rec)
    calls = []

    def dies_on_the_fifth(path):
        calls.append(path)
        if len(calls) == 5:
            raise KeyboardInterrupt
        return read_rgb(path)

    monkeypatch.setattr(fc, "read_rgb", dies_on_the_fifth)
    with pytest.raises(KeyboardInterrupt):
        fc.cache_frames(log, ["center"], progress=False)
    monkeypatch.undo()
    assert not [p for p in (rec / fc.CACHE_DIR).iterdir() if not p.name.endswith(".lock")]  # nothing half written is left
    # a build killed outright: frames under the final name, no header
    npy, _ = fc.cache_paths(rec / "driving_log.csv", "center")
    npy.write_bytes(b"\x93NUMPY half")
    cache = fc.cache_frames(log, ["center"], progress=False)
    assert np.array_equal(cache.frame("center", 0, int(log.row[-1])), read_rgb(log.center[-1]))


def test_a_damaged_or_foreign_cache_is_rebuilt_with_a_warning(rec):
    log = read_log(rec)
    fc.cache_frames(log, ["center"], progress=False)
    npy, head = fc.cache_paths(rec / "driving_log.csv", "center")
    os.truncate(npy, npy.stat().st_size // 2)
    with pytest.warns(fc.FrameCacheWarning, match=str(npy)):
        cache = fc.cache_frames(log, ["center"], progress=False)
    assert np.array_equal(cache.frame("center", 0, int(log.row[-1])), read_rgb(log.center[-1]))
    head.write_text("{not json")
    with pytest.warns(fc.FrameCacheWarning, match=str(head)):
        fc.cache_frames(log, ["center"], progress=False)
    assert header(rec)["format"] == fc.CACHE_FORMAT


def test_a_folder_that_cannot_be_written_is_decoded_per_sample(rec):
    (rec / fc.CACHE_DIR).write_text("")  # the cache folder's name taken (tests run as root: permissions would not stop it)
    log = read_log(rec)
    with pytest.warns(fc.FrameCacheWarning, match="per sample"):
        cache = fc.cache_frames(log, ["center"], progress=False)
    assert cache.frame("center", 0, int(log.row[0])) is None
    assert DrivingDataset(log, frames=cache)[0][0].shape == (3, 66, 200)


def test_a_cache_rebuilt_by_another_run_is_not_read(rec):
    log = read_log(rec)
    cache = fc.cache_frames(log, ["center"], progress=False)
    fc.cache_frames(log.subset(np.arange(len(log) - 1)), ["center"], progress=False)  # another run, on a log that changed
    with pytest.raises(FileFormatError, match="rebuilt by another run"):
        cache.frame("center", 0, int(log.row[0]))


def test_several_logs_one_named_twice_and_foreign_paths(rec, tmp_path):
    other = shutil.copytree(rec, tmp_path / "other")
    text = (other / "driving_log.csv").read_text()
    (other / "driving_log.csv").write_text(re.sub(r"[^,\n]*/IMG/", lambda _: "C:\\Users\\x\\IMG\\", text))  # another machine's paths
    log = read_logs([rec, other, rec])
    cache = fc.cache_frames(log, ["center"], progress=False)
    assert cache.files[(0, "center")].path == cache.files[(2, "center")].path != cache.files[(1, "center")].path
    for i in (0, len(log) // 2, len(log) - 1):
        assert np.array_equal(cache.frame("center", int(log.source[i]), int(log.row[i])), read_rgb(log.center[i]))
