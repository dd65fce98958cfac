import warnings
from pathlib import Path

import cv2
import numpy as np
import pytest

from drivelab.data.reader import LogError, MissingImagesWarning, read_log, read_logs


def _images(folder: Path, names: list[str]) -> None:
    (folder / "IMG").mkdir(parents=True, exist_ok=True)
    img = np.full((160, 320, 3), 120, np.uint8)
    for n in names:
        cv2.imwrite(str(folder / "IMG" / n), img)


def _names(k: int) -> list[tuple[str, str, str]]:
    return [tuple(f"{c}_2016_12_01_13_30_48_{100 + i:03d}.jpg" for c in ("center", "left", "right")) for i in range(k)]


def test_udacity_sample_style_header_relative_paths_comma_space(tmp_path):
    rows = _names(3)
    _images(tmp_path, [n for r in rows for n in r])
    text = "center,left,right,steering,throttle,brake,speed\n"
    for c, lft, r in rows:
        text += f"IMG/{c}, IMG/{lft}, IMG/{r}, 0.05, 0.9, 0, 22.14829\n"
    (tmp_path / "driving_log.csv").write_text(text)
    log = read_log(tmp_path)
    assert len(log) == 3 and np.allclose(log.steering, 0.05) and np.allclose(log.speed_mph, 22.14829)
    assert all(Path(p).exists() for p in log.left)


def test_simulator_style_absolute_foreign_paths_and_scientific_notation(tmp_path):
    rows = _names(2)
    _images(tmp_path, [n for r in rows for n in r])
    win = "C:\\Users\\me\\Desktop\\data\\IMG\\"
    mac = "/Users/me/data/IMG/"
    text = f"{win}{rows[0][0]},{win}{rows[0][1]},{win}{rows[0][2]},2.707887E-06,0,0,7.8e-05\n"
    text += f"{mac}{rows[1][0]},{mac}{rows[1][1]},{mac}{rows[1][2]},-0.25,1,0,30.19\n"
    (tmp_path / "driving_log.csv").write_text(text)
    log = read_log(tmp_path, strict=True)
    assert log.steering[0] == pytest.approx(2.707887e-06)
    assert Path(log.center[0]) == tmp_path / "IMG" / rows[0][0]
    assert Path(log.right[1]) == tmp_path / "IMG" / rows[1][2]


def test_header_with_reordered_columns_and_combined_logs(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    ra, rb = _names(2), _names(3)
    _images(a, [n for r in ra for n in r])
    _images(b, [n for r in rb for n in r])
    (a / "driving_log.csv").write_text(
        "steering,throttle,brake,speed,center,left,right\n" + "".join(f"0.1,0.5,0,10,IMG/{c},IMG/{lft},IMG/{r}\n" for c, lft, r in ra)
    )
    (b / "driving_log.csv").write_text("".join(f"IMG/{c},IMG/{lft},IMG/{r},-0.1,0.5,0,10\n" for c, lft, r in rb))
    log = read_logs([a, b / "driving_log.csv"])
    assert len(log) == 5 and list(log.source) == [0, 0, 1, 1, 1]
    assert np.allclose(log.steering, [0.1, 0.1, -0.1, -0.1, -0.1])


@pytest.mark.parametrize(
    "row, pattern",
    [
        ("IMG/c.jpg,IMG/l.jpg,IMG/r.jpg,0.1,0.5,0\n", r"driving_log.csv: row 1: expected 7 columns"),
        ("IMG/c.jpg,IMG/l.jpg,IMG/r.jpg,abc,0.5,0,10\n", r"row 1: column 'steering' must be a number, got 'abc'"),
        ("IMG/c.jpg,IMG/l.jpg,IMG/r.jpg,0.1,fast,0,10\n", r"column 'throttle'"),
        ("IMG/c.jpg,IMG/l.jpg,IMG/r.jpg,1.5,0.5,0,10\n", r"row 1: steering must be in \[-1, 1\].*1.5"),
        ("IMG/c.jpg,IMG/l.jpg,IMG/r.jpg,0,15,0,5,0,12,5\n", r"comma as decimal separator.*LC_NUMERIC"),
    ],
)
def test_bad_rows_name_file_row_and_field(tmp_path, row, pattern):
    (tmp_path / "driving_log.csv").write_text(row)
    with pytest.raises(LogError, match=pattern):
        read_log(tmp_path)


def test_error_names_the_right_row(tmp_path):
    rows = _names(3)
    _images(tmp_path, [n for r in rows for n in r])
    text = "".join(f"IMG/{c},IMG/{lft},IMG/{r},0.1,0.5,0,10\n" for c, lft, r in rows[:2]) + "IMG/x.jpg,,,0.1,0.5,zero,10\n"
    (tmp_path / "driving_log.csv").write_text(text)
    with pytest.raises(LogError, match=r"row 3: column 'brake'"):
        read_log(tmp_path)


def test_missing_and_truncated_images_are_counted_dropped_or_fatal(tmp_path):
    rows = _names(6)
    _images(tmp_path, [n for r in rows[:4] for n in r])
    data = (tmp_path / "IMG" / rows[3][0]).read_bytes()
    (tmp_path / "IMG" / rows[3][0]).write_bytes(data[: len(data) // 2])  # truncated JPEG
    (tmp_path / "driving_log.csv").write_text("".join(f"IMG/{c},IMG/{lft},IMG/{r},0.1,0.5,0,10\n" for c, lft, r in rows))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        log = read_log(tmp_path)
    msg = str([w.message for w in caught if issubclass(w.category, MissingImagesWarning)][0])
    assert "3 of 6 rows" in msg and rows[3][0] in msg and rows[4][0] in msg
    assert len(log) == 3 and log.dropped == 3
    with pytest.raises(LogError, match="3 of 6 rows"):
        read_log(tmp_path, strict=True)


def test_missing_log_and_no_rows(tmp_path):
    with pytest.raises(FileNotFoundError, match="no driving log"):
        read_log(tmp_path)
    (tmp_path / "driving_log.csv").write_text("center,left,right,steering,throttle,brake,speed\n")
    with pytest.raises(LogError, match="no data rows"):
        read_log(tmp_path)


def test_route_commands_combine_with_logs_recorded_before_routes(make_route_log, tmp_path):
    from drivelab.data.commands import command_indices

    routes = make_route_log(tmp_path / "routes", images=1, follow_repeats=1)
    old = make_route_log(tmp_path / "old", images=1, commands=("follow",), follow_repeats=2, command_column=False, seed=1)
    assert command_indices(read_log(old)) is None
    for logs in ([routes, old], [old, routes]):
        log = read_logs(logs)
        assert set(log.ground_truth) >= {"lateral_offset_m", "command"}  # a loop's only command is follow
        expected = [2, 3, 4, 5, 2, 2] if logs[0] == routes else [2, 2, 2, 3, 4, 5]
        assert log.ground_truth["command"].tolist() == expected
        assert command_indices(log).tolist() == [c - 2 for c in expected]
    gt = routes / "ground_truth.csv"
    gt.write_text(gt.read_text().replace(",0.5,4\n", ",0.5,7\n"))  # the right turn's code
    with pytest.raises(
        LogError, match=r"routes/ground_truth.csv: the row of center_.*_002.jpg: column 'command' must be one of 2 \(follow\)"
    ):
        command_indices(read_log(routes))
