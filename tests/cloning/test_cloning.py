import json
import os
import pickle
import signal
import subprocess
import sys
import time
from dataclasses import replace
from datetime import datetime

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from drivelab.cloning.model import PilotNet, parameter_count
from drivelab.cloning.pilot import IncompatibleModelError, ModelPilot, SteeringModel
from drivelab.cloning.train import TrainConfig, load_model, train
from drivelab.data.preprocess import PreprocessConfig
from drivelab.driving.record import record
from drivelab.errors import FileFormatError
from drivelab.sim.simulator import SimConfig
from drivelab.sim.world import WorldConfig


def test_pilotnet_has_252219_parameters():
    assert parameter_count(PilotNet()) == 252_219
    assert parameter_count(PilotNet(outputs=2)) == 252_230
    out = PilotNet()(torch.zeros(4, 3, 66, 200, dtype=torch.uint8))
    assert out.shape == (4, 1)
    assert PilotNet().feature_vector(torch.zeros(1, 3, 66, 200)).shape == (1, 1152)


def test_a_tiny_batch_overfits():
    torch.manual_seed(0)
    model = PilotNet(dropout=0.0)
    x = torch.randint(0, 256, (16, 3, 66, 200), dtype=torch.uint8)
    y = torch.rand(16, 1) - 0.5
    opt = torch.optim.Adam(model.parameters(), 1e-3)
    first = None
    for _ in range(40):  # the loss is under a tenth of its first value by step ~6, under a hundredth by ~20
        opt.zero_grad()
        loss = torch.nn.functional.mse_loss(model(x), y)
        loss.backward()
        opt.step()
        first = first if first is not None else loss.item()
    assert loss.item() < first / 100


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    out = tmp_path_factory.mktemp("cl_data")
    record(
        out,
        [1],
        laps=None,
        seconds=5.0,
        noise_std=0.1,
        progress=False,
        clock_start=datetime(2026, 5, 5, 5, 5, 5),
        sim_config=SimConfig(world=WorldConfig(scenery=False)),
    )
    return out


@pytest.fixture(scope="module")
def model_dir(data, tmp_path_factory):
    out = tmp_path_factory.mktemp("cl_model") / "m"
    train([data], out, TrainConfig(epochs=2, batch=32, workers=1), progress=False, log_fn=lambda m: None)
    return out


def test_training_writes_every_artifact(model_dir):
    for name in ("model.safetensors", "model.json", "loss.png", "model.onnx"):
        assert (model_dir / name).exists(), name
    meta = json.loads((model_dir / "model.json").read_text())
    assert meta["architecture"]["parameters"] == 252_219
    assert meta["architecture"]["branches"] == 1 and "commands" not in meta["architecture"]  # a loop: no route commands
    assert meta["preprocess"]["color"] == "yuv" and meta["camera"]["width_px"] == 320
    assert meta["epochs"] == 2 and len(meta["metrics"]["val_mse"]) == 2
    assert meta["data"]["rows"] == 150 and len(meta["data"]["fingerprint"]) == 16
    assert (model_dir / "loss.png").read_bytes()[:4] == b"\x89PNG"


def test_save_load_identical_and_onnx_agrees(model_dir):
    model, _ = load_model(model_dir)
    again, _ = load_model(model_dir)
    x = torch.randint(0, 256, (5, 3, 66, 200), dtype=torch.uint8)
    with torch.no_grad():
        a, b = model(x), again(x)
    assert torch.equal(a, b)
    onnx = SteeringModel(model_dir, backend="onnx")
    torch_backend = SteeringModel(model_dir, backend="torch")
    hwc = x.permute(0, 2, 3, 1).numpy()
    assert onnx.backend == "onnx" and torch_backend.backend == "torch"
    assert np.abs(onnx(hwc) - a.numpy()).max() < 1e-5
    assert np.abs(torch_backend(hwc) - a.numpy()).max() < 1e-6


def test_loading_never_executes_code(model_dir, tmp_path):
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "model.json").write_text((model_dir / "model.json").read_text())
    marker = tmp_path / "pwned"

    class Evil:
        def __reduce__(self):
            return (os.system, (f"touch {marker}",))

    (bad / "model.safetensors").write_bytes(pickle.dumps(Evil()))
    with pytest.raises(FileFormatError, match="not a readable safetensors file"):
        load_model(bad)
    assert not marker.exists()
    (bad / "model.json").write_text(json.dumps({"format": "keras-h5"}))
    with pytest.raises(ValueError, match="not a drivelab PilotNet model"):
        load_model(bad)


def test_other_preprocessing_is_refused(model_dir):
    with pytest.raises(IncompatibleModelError, match="preprocessing"):
        ModelPilot.load(model_dir, expected_preprocess=PreprocessConfig(color="rgb"))
    ModelPilot.load(model_dir, expected_preprocess=PreprocessConfig())  # the same one is fine


def test_resume_continues_epochs_and_history(data, tmp_path):
    cfg1 = TrainConfig(epochs=1, batch=32, workers=0)
    out = tmp_path / "m"
    train([data], out, cfg1, progress=False, log_fn=lambda m: None)
    with pytest.raises(FileExistsError, match="--resume"):
        train([data], out, cfg1, progress=False, log_fn=lambda m: None)
    res = train([data], out, TrainConfig(epochs=2, batch=32, workers=0), resume=True, progress=False, log_fn=lambda m: None)
    assert res.epochs_done == 2
    straight = train([data], tmp_path / "m2", TrainConfig(epochs=2, batch=32, workers=0), progress=False, log_fn=lambda m: None)
    assert np.allclose(res.train_mse, straight.train_mse, rtol=1e-4)  # resuming changes nothing
    with pytest.raises(ValueError, match="other training settings"):
        train([data], out, TrainConfig(epochs=3, batch=16, workers=0), resume=True, progress=False, log_fn=lambda m: None)


def test_the_frame_cache_gives_the_same_weights_bit_for_bit(data, tmp_path, monkeypatch):
    from drivelab.data import dataset

    cfg = TrainConfig(epochs=1, batch=32, workers=0, cache=False)
    train([data], tmp_path / "decoded", cfg, progress=False, log_fn=lambda m: None)

    def no_decoding(path):
        raise AssertionError(f"{path} decoded per sample despite the cache")

    monkeypatch.setattr(dataset, "read_rgb", no_decoding)  # every frame from the cache
    train([data], tmp_path / "cached", replace(cfg, cache=True), progress=False, log_fn=lambda m: None)
    decoded, cached = (load_file(str(tmp_path / m / "model.safetensors")) for m in ("decoded", "cached"))
    assert decoded.keys() == cached.keys() and all(torch.equal(decoded[k], cached[k]) for k in decoded)


def test_kill_9_during_training_resumes_from_last_epoch(data, tmp_path):
    out = tmp_path / "killed"
    cmd = [sys.executable, "-m", "drivelab", "train", str(data), "--out", str(out), "--epochs", "30", "--batch", "16", "--workers", "0"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    state = out / "checkpoint" / "state.json"
    deadline = time.time() + 120
    while time.time() < deadline and proc.poll() is None:
        if state.exists() and json.loads(state.read_text())["epoch"] >= 2:
            break
        time.sleep(0.1)
    assert proc.poll() is None
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    done = json.loads(state.read_text())["epoch"]
    history = json.loads(state.read_text())["history"]["train_mse"]
    res = train([data], out, TrainConfig(epochs=done + 1, batch=16, workers=0), resume=True, progress=False, log_fn=lambda m: None)
    assert res.epochs_done == done + 1
    assert res.train_mse[:done] == history
    assert len(list((out / "checkpoint").glob("last-*.safetensors"))) == 1


def test_training_refuses_a_log_without_usable_rows(tmp_path):
    (tmp_path / "driving_log.csv").write_text("IMG/a.jpg,IMG/b.jpg,IMG/c.jpg,0.1,0.5,0,10\n")
    with pytest.warns(UserWarning, match="1 of 1 rows"):
        with pytest.raises(ValueError, match="0 usable rows"):
            train([tmp_path], tmp_path / "m", TrainConfig(epochs=1, workers=0), progress=False, log_fn=lambda m: None)
