"""Every file a model folder holds fails, when damaged, with one line naming the file and what is wrong."""

import json
import shutil
from datetime import datetime
from pathlib import Path

import pytest

from drivelab.cli import main
from drivelab.cloning.card import ModelCard
from drivelab.cloning.pilot import ModelPilot
from drivelab.cloning.train import TrainConfig, load_model, train
from drivelab.driving import PilotOptions, drive, pilot_spec
from drivelab.driving.record import record
from drivelab.errors import FileFormatError, IncompatibleModelError, MissingFileError
from drivelab.sim.camera import udacity_rig
from drivelab.sim.simulator import SimConfig, Simulator
from drivelab.sim.world import WorldConfig


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory):
    data = tmp_path_factory.mktemp("mf_data")
    record(
        data,
        [2],
        laps=None,
        seconds=3.0,
        progress=False,
        clock_start=datetime(2026, 6, 6, 6, 6, 6),
        sim_config=SimConfig(world=WorldConfig(scenery=False)),
    )
    out = tmp_path_factory.mktemp("mf_model") / "lane_keeper"
    train([data], out, TrainConfig(epochs=1, batch=32, workers=0), progress=False, log_fn=lambda m: None)
    return out


def _copy(model_dir, tmp_path, name="copy"):
    dst = tmp_path / name
    shutil.copytree(model_dir, dst)
    return dst


def _one_line_error(capsys, argv):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert "Traceback" not in err and len(err.splitlines()) == 1, err
    return err


def test_truncated_weights_fail_with_one_line_naming_the_file(model_dir, tmp_path, capsys):
    bad = _copy(model_dir, tmp_path)
    w = bad / "model.safetensors"
    w.write_bytes(w.read_bytes()[:5000])
    (bad / "model.onnx").unlink()  # the torch path reads the weights
    err = _one_line_error(capsys, ["drive", str(bad), "--track", "10001", "--max-seconds", "1"])
    assert str(w) in err and "truncated" in err


def test_model_json_that_is_not_json_fails_naming_the_file(model_dir, tmp_path, capsys):
    bad = _copy(model_dir, tmp_path)
    (bad / "model.json").write_text('{"format": "drivelab-pilotnet", "format_version": 1,')
    err = _one_line_error(capsys, ["drive", str(bad), "--track", "10001", "--max-seconds", "1"])
    assert str(bad / "model.json") in err and "invalid JSON at line 1" in err


def test_cards_name_the_version_they_cannot_read(model_dir, tmp_path):
    bad = _copy(model_dir, tmp_path)
    card = json.loads((bad / "model.json").read_text())
    card["format_version"] = 7
    (bad / "model.json").write_text(json.dumps(card))
    with pytest.raises(FileFormatError, match="model format version 7; this drivelab reads versions up to 1"):
        load_model(bad)
    del card["preprocess"]
    card["format_version"] = 1
    (bad / "model.json").write_text(json.dumps(card))
    with pytest.raises(FileFormatError, match="model format version 1: a required field is missing"):
        load_model(bad)


def test_a_model_folder_written_by_drivelab_0_1_loads_and_drives(model_dir, tmp_path):
    # the card as drivelab 0.1 wrote it (frozen in the fixture), beside weights of the same architecture
    old = _copy(model_dir, tmp_path, "from_0_1")
    shutil.copy(Path(__file__).parent / "fixtures" / "model_card_drivelab_0.1.json", old / "model.json")
    card = ModelCard.read(old / "model.json")
    assert card.format_version == 1 and card.outputs == 1 and card.label == "steering" and card.camera["width_px"] == 320
    assert card.branches == 1 and card.commands == ()  # no 'architecture.branches' before command-conditioned models
    res = drive(
        Simulator(10001, SimConfig(world=WorldConfig(scenery=False))), ModelPilot.load(old), laps=None, max_seconds=1.0, progress=False
    )
    assert res.steps == 30 and res.pilot == "from_0_1"


def test_a_broken_onnx_file_is_named(model_dir, tmp_path):
    bad = _copy(model_dir, tmp_path)
    (bad / "model.onnx").write_bytes(b"not onnx")
    with pytest.raises(FileFormatError, match="model.onnx: not a readable ONNX model"):
        ModelPilot.load(bad)


def test_pilot_folders_are_recognised_by_kind(model_dir, tmp_path):
    spec = pilot_spec(model_dir, PilotOptions(speed_mph=12.0))
    assert spec.kind == "pilotnet" and spec.build().name == "lane_keeper"  # named by its folder, not "model model"
    assert pilot_spec("expert").build().name == "expert"
    with pytest.raises(MissingFileError, match="no such pilot: give 'expert' or a pilot folder"):
        pilot_spec(tmp_path / "nowhere")
    (tmp_path / "empty").mkdir()
    with pytest.raises(FileFormatError, match="not a pilot folder drivelab knows.*pilotnet"):
        pilot_spec(tmp_path / "empty")


def test_a_model_refuses_another_center_camera(model_dir):
    other = SimConfig(world=WorldConfig(scenery=False), cameras=udacity_rig(640, 480))
    with pytest.raises(IncompatibleModelError, match="width_px=320"):
        drive(Simulator(10001, other), ModelPilot.load(model_dir), laps=None, max_seconds=1.0, progress=False)


def test_evaluate_names_pilots_by_folder_and_grades_them_side_by_side(model_dir, tmp_path, capsys):
    twin = _copy(model_dir, tmp_path, "lane_keeper")
    assert (
        main(
            [
                "evaluate",
                str(model_dir),
                str(twin),
                "expert",
                "--tracks",
                "10004",
                "--max-seconds",
                "4",
                "--no-scenery",
                "--shadows",
                "--plots",
                str(tmp_path / "plots"),
            ]
        )
        == 0
    )
    out = capsys.readouterr().out
    assert "model model" not in out
    rows = [line.split() for line in out.splitlines() if line.strip().startswith("10004")]
    names = [r[1] for r in rows]
    assert len(names) == 3 and names[2] == "expert" and len(set(names)) == 3  # two folders called lane_keeper: told apart
    assert all(n.endswith("lane_keeper") for n in names[:2])
    assert (tmp_path / "plots" / "summary.png").stat().st_size > 0
