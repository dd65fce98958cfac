import json

import cv2

from drivelab.cli import main


def test_drive_expert_writes_video_and_summary(tmp_path, capsys):
    video, summary = tmp_path / "lap.mp4", tmp_path / "lap.json"
    rc = main(["drive", "--driver", "expert", "--track", "3", "--max-seconds", "4", "--video", str(video), "--json", str(summary)])
    assert rc == 0
    out = capsys.readouterr().out
    assert "track 3" in out and "max |d|" in out and "mean speed" in out
    cap = cv2.VideoCapture(str(video))
    assert cap.get(cv2.CAP_PROP_FRAME_COUNT) >= 100
    ok, frame = cap.read()
    assert ok and frame.shape[1] == 960
    data = json.loads(summary.read_text())
    assert data["track"] == 3 and data["steps"] >= 100


def test_frames_command_writes_pngs(tmp_path):
    assert main(["frames", str(tmp_path), "--track", "1", "--at", "0", "60"]) == 0
    pngs = sorted(tmp_path.glob("*.png"))
    assert len(pngs) == 4
    assert cv2.imread(str(pngs[0])).shape[0] == 160


def test_every_command_has_help(capsys):
    import pytest

    from drivelab.cli import build_parser

    parser = build_parser()
    names = list(parser._subparsers._group_actions[0].choices)
    assert "drive" in names
    for name in names:
        with pytest.raises(SystemExit) as e:
            main([name, "--help"])
        assert e.value.code == 0
