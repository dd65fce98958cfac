import json

import pytest

from drivelab.data.reader import read_logs
from drivelab.data.udacity import RecordingMeta
from drivelab.errors import FileFormatError


def _log(folder):
    (folder / "IMG").mkdir(parents=True)
    (folder / "IMG" / "center_2026_01_01_00_00_00_000.jpg").write_bytes(b"")
    (folder / "driving_log.csv").write_text("IMG/center_2026_01_01_00_00_00_000.jpg,,,0.0,0.5,0,10\n")
    return folder


def test_a_damaged_drivelab_json_is_one_error_naming_the_file(tmp_path):
    d = _log(tmp_path / "rec")
    (d / "drivelab.json").write_text("{not json")
    with pytest.raises(FileFormatError, match=r"drivelab.json: not a valid drivelab recording description.*line 1, column 2"):
        read_logs([d])
    (d / "drivelab.json").write_text(json.dumps({"fps": -3}))
    with pytest.raises(FileFormatError, match="field 'fps' must be a positive number, got -3"):
        RecordingMeta.read(d / "drivelab.json")
    (d / "drivelab.json").write_text(json.dumps({"cameras": {"center": {"config": {"name": "center", "width_px": "wide"}}}}))
    with pytest.raises(FileFormatError, match="cameras.center.config"):
        RecordingMeta.read(d / "drivelab.json")
    (d / "drivelab.json").write_text("[1, 2]")
    with pytest.raises(FileFormatError, match="expected a JSON object, got list"):
        RecordingMeta.read(d / "drivelab.json")
