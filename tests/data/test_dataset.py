import json
from datetime import datetime

import numpy as np
import pytest
import torch

from drivelab.cli import main
from drivelab.data.analysis import NEAR_ZERO, analyze, balance_zero_steering, stats
from drivelab.data.augment import AugmentConfig
from drivelab.data.dataset import DrivingDataset, SampleSpec, make_loader, split_by_row
from drivelab.data.reader import read_log
from drivelab.driving.record import record


@pytest.fixture(scope="module")
def rec(tmp_path_factory):
    out = tmp_path_factory.mktemp("ds")
    record(out, [2], laps=None, seconds=4.0, noise_std=0.1, progress=False, clock_start=datetime(2026, 3, 1, 12, 0, 0))
    return out


def test_dataset_samples_and_labels(rec):
    log = read_log(rec)
    ds = DrivingDataset(log, SampleSpec(label="curvature", throttle=True), augment=None)
    x, y = ds[0]
    assert x.shape == (3, 66, 200) and x.dtype == torch.uint8
    assert y.shape == (2,)
    assert y[0].item() == pytest.approx(np.tan(log.steering[0] * np.radians(25)) / 2.7, rel=1e-4)


def test_augmented_samples_are_seeded_per_epoch_and_index(rec):
    log = read_log(rec)
    a = DrivingDataset(log, augment=AugmentConfig(), seed=3)
    b = DrivingDataset(log, augment=AugmentConfig(), seed=3)
    assert all(torch.equal(a[i][0], b[i][0]) for i in range(5))
    b.set_epoch(1)
    assert any(not torch.equal(a[i][0], b[i][0]) for i in range(5))


def test_loader_with_workers_matches_in_process(rec):
    log = read_log(rec)
    ds = DrivingDataset(log, augment=AugmentConfig(), seed=1)
    x0, y0 = next(iter(make_loader(ds, batch_size=8, shuffle=False, workers=0)))
    x2, y2 = next(iter(make_loader(ds, batch_size=8, shuffle=False, workers=2)))
    assert torch.equal(x0, x2) and torch.equal(y0, y2)


def test_block_split_is_disjoint_and_seeded():
    tr, va = split_by_row(3000, 0.2, seed=0)
    assert len(np.intersect1d(tr, va)) == 0 and len(tr) + len(va) == 3000
    assert 0.1 < len(va) / 3000 < 0.3
    assert np.array_equal(split_by_row(3000, 0.2, seed=0)[1], va)


def test_stats_balance_and_plots(rec, tmp_path):
    log = read_log(rec)
    st = stats(log)
    assert st.rows == 120 and st.effective_fps == pytest.approx(30.0, rel=0.02)
    assert st.duration_s == pytest.approx(4.0, abs=0.1)
    near_zero = np.abs(log.steering) < 0.05
    assert near_zero.sum() > 10  # the recording has straight driving to thin out
    bal = balance_zero_steering(log, keep_fraction=0.1, threshold=0.05)
    assert len(bal) < len(log)
    assert (np.abs(bal.steering) < 0.05).mean() < near_zero.mean()
    assert (np.abs(bal.steering) >= 0.05).sum() == (~near_zero).sum()  # turning rows are all kept
    st, files = analyze([rec], tmp_path / "report", balance=0.25)
    for f in files:
        assert f.exists() and f.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert st.near_zero_share == pytest.approx((np.abs(log.steering) < NEAR_ZERO).mean())


def test_record_and_analyze_commands(tmp_path, capsys):
    out = tmp_path / "rec"
    assert main(["record", str(out), "--track", "1-2", "--seconds", "1", "--cameras", "center", "--no-scenery", "--header"]) == 0
    assert "recorded 60 rows" in capsys.readouterr().out
    assert main(["analyze", str(out), "--out", str(tmp_path / "rep"), "--json", str(tmp_path / "st.json")]) == 0
    printed = capsys.readouterr().out
    assert "effective fps" in printed and "steering std" in printed
    assert json.loads((tmp_path / "st.json").read_text())["rows"] == 60


def test_command_balanced_epochs_draw_every_command_equally_often():
    from drivelab.data.dataset import CommandBalancedSampler, EpochSampler

    commands = np.array([0] * 90 + [1] * 4 + [2] * 5 + [3] * 1)  # turns are a few per cent of a route's frames
    sampler = CommandBalancedSampler(commands, seed=3)
    epochs = []
    for epoch in (0, 1):
        sampler.set_epoch(epoch)
        keys = list(sampler)
        assert len(keys) == 100 and len(set(keys)) == 100  # a repeated row is a new draw of augmentation randomness
        draws, rows = np.divmod(keys, 100)
        assert np.array_equal(np.bincount(commands[rows]), [25, 25, 25, 25])
        assert set(np.bincount(rows[commands[rows] == 1], minlength=94)[90:94]) <= {6, 7}  # a rare command's rows, evenly
        assert (draws // sampler.stride == epoch).all()  # the epoch travels in the index, as EpochSampler's does
        epochs.append(keys)
    assert epochs[0] != epochs[1]
    again = CommandBalancedSampler(commands, seed=3)
    again.set_epoch(1)
    assert list(again) == epochs[1]  # seeded
    one, plain = CommandBalancedSampler(np.zeros(50, int), seed=4), EpochSampler(50, seed=4)
    one.set_epoch(2), plain.set_epoch(2)
    assert list(one) == list(plain)  # one command: the plain shuffled order


def test_samples_with_commands_batch_as_a_third_tensor(make_route_log, tmp_path):
    log = read_log(make_route_log(tmp_path / "route", images=2, follow_repeats=2))
    ds = DrivingDataset(log, SampleSpec(commands=True), augment=AugmentConfig(), seed=1)
    x, y, command = next(iter(make_loader(ds, batch_size=10, shuffle=False, workers=0, balance=ds.commands)))
    assert x.shape == (10, 3, 66, 200) and x.is_contiguous(memory_format=torch.channels_last)
    assert y.shape == (10, 1) and command.dtype == torch.long and set(command.tolist()) <= {0, 1, 2, 3}
    with pytest.raises(ValueError, match="need a 'command' column in ground_truth.csv"):
        DrivingDataset(read_log(make_route_log(tmp_path / "old", command_column=False)), SampleSpec(commands=True))
