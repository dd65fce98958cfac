"""The command-conditioned PilotNet (conditional imitation learning): one branch per route command."""

import json
import shutil
from dataclasses import replace

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from drivelab.cli import main
from drivelab.cloning.card import ModelCard
from drivelab.cloning.model import PilotNet, parameter_count
from drivelab.cloning.pilot import ModelPilot, SteeringModel
from drivelab.cloning.train import TrainConfig, evaluate, load_model, train
from drivelab.data.augment import AugmentConfig
from drivelab.data.commands import COMMANDS
from drivelab.data.dataset import DrivingDataset, SampleSpec
from drivelab.data.preprocess import preprocess, read_rgb
from drivelab.data.reader import read_log
from drivelab.errors import FileFormatError
from drivelab.types import Observation

#: PilotNet's parameter names before branches: a one-branch model keeps them, so every model folder so far loads
TODAYS_KEYS = [f"features.{i}.{p}" for i in (0, 2, 4, 6, 8) for p in ("weight", "bias")] + [
    f"head.{i}.{p}" for i in (1, 3, 5, 7) for p in ("weight", "bias")
]
#: flips only: the label depends on the command alone, and a flipped left turn must become a right turn to fit it
FLIPS_ONLY = AugmentConfig(side_cameras=False, viewpoint_prob=0.0, brightness_prob=0.0, shadow_prob=0.0, flip_prob=0.5)


def test_one_branch_is_todays_pilotnet_and_branches_share_the_trunk():
    torch.manual_seed(0)
    plain = PilotNet()
    assert list(plain.state_dict()) == TODAYS_KEYS and parameter_count(plain) == 252_219
    trunk = sum(p.numel() for p in plain.features.parameters())
    branched = PilotNet(branches=4)
    assert parameter_count(branched) == trunk + 4 * (252_219 - trunk)
    assert not any(k.startswith("head.") for k in branched.state_dict())
    x = torch.randint(0, 256, (4, 3, 66, 200), dtype=torch.uint8)
    branched.eval()
    with torch.no_grad():
        every = branched.all_branches(x)
        picked = branched(x, torch.tensor([3, 2, 1, 0]))
    assert every.shape == (4, 4, 1) and torch.equal(picked[:, 0], every[[0, 1, 2, 3], [3, 2, 1, 0], 0])
    assert not torch.allclose(every[:, 0], every[:, 1])  # the heads are distinct networks
    with pytest.raises(ValueError, match="needs each sample's command index"):
        branched(x)


def test_a_flipped_sample_swaps_left_and_right(make_route_log, tmp_path):
    log = read_log(make_route_log(tmp_path / "route", images=1, follow_repeats=1))
    spec = SampleSpec(commands=True)
    flipped = DrivingDataset(log, spec, augment=replace(FLIPS_ONLY, flip_prob=1.0))
    kept = DrivingDataset(log, spec, augment=replace(FLIPS_ONLY, flip_prob=0.0))
    plain = DrivingDataset(log, spec)
    names = [[COMMANDS[int(ds[i][2])] for i in range(4)] for ds in (plain, kept, flipped)]
    assert names[0] == names[1] == ["follow", "left", "right", "straight"]
    assert names[2] == ["follow", "right", "left", "straight"]
    for i in range(4):
        img, y, _ = flipped[i]
        assert y.item() == pytest.approx(-log.steering[i]) and torch.equal(img, plain[i][0].flip(-1))
    assert len(DrivingDataset(log)[0]) == 2  # without commands: (image, target) as before


@pytest.fixture(scope="module")
def route_log(make_route_log, tmp_path_factory):
    return make_route_log(tmp_path_factory.mktemp("route") / "log")


@pytest.fixture(scope="module")
def branched_dir(route_log, tmp_path_factory):
    out = tmp_path_factory.mktemp("cil") / "m"
    lines = []
    train([route_log], out, TrainConfig(epochs=6, lr=2e-3, batch=12, workers=0, augment=FLIPS_ONLY), progress=False, log_fn=lines.append)
    assert "training a command-conditioned PilotNet" in lines[0] and "left 6" in lines[0]
    return out


def test_a_branched_model_steers_by_the_command_on_the_same_image(branched_dir, route_log):
    model = SteeringModel(branched_dir, backend="torch")
    log = read_log(route_log)
    frames = np.stack([preprocess(read_rgb(p), model.card.preprocess) for p in log.center[::6]])  # each image once
    steering = {c: model(frames, [c] * len(frames))[:, 0] for c in COMMANDS}
    print({c: np.round(s, 3).tolist() for c, s in steering.items()})
    assert (steering["left"] < -0.3).all() and (steering["right"] > 0.3).all()
    assert (np.abs(steering["follow"]) < 0.15).all() and (np.abs(steering["straight"]) < 0.15).all()
    # validation per command: each branch fits its own rows
    mse, by_command = evaluate(load_model(branched_dir)[0], DrivingDataset(log, SampleSpec(commands=True)))
    assert set(by_command) == set(COMMANDS) and max(by_command.values()) < 0.02 and mse < 0.02


def test_the_card_records_the_branches_and_onnx_agrees_with_torch(branched_dir):
    card = ModelCard.read(branched_dir / "model.json")
    assert card.branches == 4 and card.commands == COMMANDS
    raw = json.loads((branched_dir / "model.json").read_text())
    assert raw["architecture"]["commands"] == list(COMMANDS) and set(raw["metrics"]["val_mse_by_command"]) == set(COMMANDS)
    assert set(load_file(str(branched_dir / "model.safetensors"))) == {
        k.replace("head.", f"heads.{b}.") for k in TODAYS_KEYS for b in range(4)
    } | {k for k in TODAYS_KEYS if k.startswith("features.")}
    onnx, torch_backend = SteeringModel(branched_dir, backend="onnx"), SteeringModel(branched_dir, backend="torch")
    hwc = np.random.default_rng(0).integers(0, 256, (5, 66, 200, 3), dtype=np.uint8)
    assert onnx.all_branches(hwc).shape == (5, 4, 1)
    assert np.abs(onnx.all_branches(hwc) - torch_backend.all_branches(hwc)).max() < 1e-5
    commands = ["left", "right", "follow", "straight", "left"]
    assert np.abs(onnx(hwc, commands) - torch_backend(hwc, commands)).max() < 1e-5
    with pytest.raises(ValueError, match="one route command per frame"):
        onnx(hwc)


def test_the_pilot_steers_by_the_observations_command(branched_dir, route_log):
    pilot = ModelPilot.load(branched_dir)
    frame = read_rgb(read_log(route_log).center[0])
    steer = {c: pilot.act(Observation({"center": frame}, speed_mps=4.0, time_s=0.0, command=c)).steering for c in COMMANDS}
    assert steer["left"] < -0.3 < 0.3 < steer["right"]
    with pytest.raises(ValueError, match="unknown route command 'u-turn'; the commands are follow, left, right, straight"):
        pilot.act(Observation({"center": frame}, speed_mps=4.0, time_s=0.0, command="u-turn"))


def test_cards_with_other_branches_are_refused(branched_dir, tmp_path):
    bad = tmp_path / "bad"
    shutil.copytree(branched_dir, bad)
    card = json.loads((bad / "model.json").read_text())
    for arch, match in (
        ({"branches": 3}, "'architecture.branches' must be 1 or 4"),
        ({"commands": ["follow", "right", "left", "straight"]}, "'architecture.commands' must list"),
        ({"branches": 1}, "weights do not fit a PilotNet with 1 output.s. and 1 branch"),
    ):
        (bad / "model.json").write_text(json.dumps({**card, "architecture": {**card["architecture"], **arch}}))
        with pytest.raises(FileFormatError, match=match):
            load_model(bad)


def test_a_branched_run_resumes_as_if_uninterrupted(route_log, tmp_path):
    cfg = TrainConfig(epochs=1, lr=2e-3, batch=12, workers=0, augment=FLIPS_ONLY)
    quiet = {"progress": False, "log_fn": lambda m: None}
    train([route_log], tmp_path / "a", cfg, **quiet)
    resumed = train([route_log], tmp_path / "a", replace(cfg, epochs=2), resume=True, **quiet)
    straight = train([route_log], tmp_path / "b", replace(cfg, epochs=2), **quiet)
    assert resumed.branches == straight.branches == 4 and resumed.train_mse == straight.train_mse


def test_drivelab_train_says_which_model_the_log_makes(make_route_log, tmp_path, capsys):
    routes = make_route_log(tmp_path / "routes", images=2, follow_repeats=1)
    loops = make_route_log(tmp_path / "loops", images=2, commands=("follow",), seed=1)
    old = make_route_log(tmp_path / "old", images=2, commands=("follow", "left"), command_column=False, seed=2)
    for data, out, says, branches in (
        (routes, "m_routes", "training a command-conditioned PilotNet", 4),
        (loops, "m_loops", "route commands are all 'follow': training one branch", 1),
        (old, "m_old", "trained 1 epochs", 1),  # recorded before routes: no command column, today's model
    ):
        assert main(["train", str(data), "--out", str(tmp_path / out), "--epochs", "1", "--workers", "0"]) == 0
        printed = capsys.readouterr().out
        assert says in printed and ("4 branches" in printed) == (branches == 4)
        assert ModelCard.read(tmp_path / out / "model.json").branches == branches
        keys = set(load_file(str(tmp_path / out / "model.safetensors")))
        assert (keys == set(TODAYS_KEYS)) == (branches == 1)
