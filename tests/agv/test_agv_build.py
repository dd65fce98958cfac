"""``drivelab agv build-pilot``: the whole camera-pilot recipe, tiny, for real; resumed after what an interruption leaves."""

from __future__ import annotations

import json

import pytest

from drivelab.agv.pilot import PILOT_CARD, PilotCard
from drivelab.cli.agv_build import BUILD_CARD, BuildConfig, build, steps
from drivelab.errors import DrivelabError, FileFormatError

TINY = BuildConfig(
    tracks="2-3",
    perception_tracks="5",
    perception_seeds="0",
    perception_plain_seeds="1",
    val_tracks="6",
    perception_epochs=1,
    pilot_epochs=(1, 1, 1),
    lane_epochs=1,
    drive_seconds=3.0,
    perception_bend_tracks=0,  # the bend drives are minutes of driving; train-perception's own test drives them
)


def test_the_recipe_is_the_documented_one() -> None:
    plan = steps(BuildConfig(), jobs=2)
    assert [s.name for s in plan] == ["rec", "perc", "pilot", "dag1", "pilot_d1", "dag2", "pilot_d2", "perc3", "passing"]
    rec, dag2, perc3 = plan[0], plan[5], plan[7]
    assert [p[p.index("--tracks") + 1] for p in rec.parts] == ["0-7", "8-15"]  # by track, one process each
    assert dag2.parts[0][dag2.parts[0].index("--pilot") + 1] == "pilot_d1" and "--drive-seconds" not in dag2.parts[0]
    assert " ".join(perc3.parts[0][-9:]) == "--recordings dag1/0 dag1/1 dag2/0 dag2/1 --recording-every 1 --recording-min-offset 1"
    assert "--no-lane" in plan[1].parts[0] and "--no-lane" not in perc3.parts[0]  # only the pass perception reads the lane
    for perc in (plan[1], perc3):  # every epoch trained: no time limit, so the recipe does not depend on the machine's speed
        assert perc.parts[0][perc.parts[0].index("--max-seconds") + 1] == "0"
    assert all("--lane-returns" in plan[i].parts[0] for i in (2, 4, 6))  # every lane network learns the way back
    assert plan[-1].parts == (("agv", "set-perception", "pilot_d2", "perc3", "--passing"),)
    assert [p[p.index("--tracks") + 1] for p in steps(BuildConfig(tracks="0-2,9"), jobs=3)[0].parts] == ["0", "1", "2,9"]
    with pytest.raises(ValueError, match="BuildConfig.tracks"):
        BuildConfig(tracks="a-b")
    with pytest.raises(ValueError, match="epochs"):
        BuildConfig(pilot_epochs=(4, 0, 3))
    for bad in (0.0, -5.0, float("nan")):  # refused at once, not at step 2 after the recording
        with pytest.raises(ValueError, match="BuildConfig.perception_max_seconds must be > 0 or None"):
            BuildConfig(perception_max_seconds=bad)


def test_a_tiny_build_makes_a_pilot_with_two_perceptions_and_goes_on_after_an_interruption_or_a_failed_step(tmp_path, capfd) -> None:  # noqa: ANN001
    from drivelab.driving.pilots import pilot_spec

    out = tmp_path / "build"
    build(out, TINY, jobs=2, dry_run=True)
    assert "[9/9] passing" in capfd.readouterr().out and not out.exists()  # a dry run writes nothing

    pilot = build(out, TINY, jobs=2)
    said = capfd.readouterr().out
    assert f"(part 2 of 2: its output in {out / 'logs' / 'rec.1.log'})" in said  # the path as it is, not doubled
    card = json.loads((out / BUILD_CARD).read_text())
    assert list(card["steps"]) == [s.name for s in steps(TINY, 2)]
    assert all((out / p / "driving_log.csv").exists() for p in ("rec/0", "rec/1", "dag1/1", "dag2/0"))
    assert "recorded 7 drives" in (out / "logs" / "rec.1.log").read_text()  # the second part's output
    assert pilot == out / "pilot_d2" and PilotCard.read(pilot / PILOT_CARD).pass_perception == "pass_perception"
    built = pilot_spec(pilot).build()
    assert built.pass_perception is not None and built.lane is not None  # type: ignore[attr-defined]
    assert built.pass_perception.reads_lane and not built.perception.reads_lane  # type: ignore[attr-defined]
    assert built.arbitration.config.lane_wait_m == 4.5  # type: ignore[attr-defined]
    for perc in ("perc", "perc3"):  # no time limit: every planned step trained, and the card says so
        m = json.loads((out / perc / "model.json").read_text())
        assert m["steps"] == m["steps_planned"] > 0
    capfd.readouterr()

    # the same command again runs nothing; other settings are refused, naming the card and the field
    mtime = (pilot / PILOT_CARD).stat().st_mtime_ns
    build(out, TINY, jobs=2)
    assert capfd.readouterr().out.count("— done") == 9 and (pilot / PILOT_CARD).stat().st_mtime_ns == mtime
    with pytest.raises(FileFormatError, match=r"build\.json.*tracks: '2-3' then, '2' now"):
        build(out, BuildConfig(**{**TINY.__dict__, "tracks": "2"}), jobs=2)
    with pytest.raises(FileFormatError, match="jobs: 2 then, 1 now"):  # the later steps would read one part of two
        build(out, TINY, jobs=1)

    # interrupted in perc3: its step not recorded, a partial folder left
    for name in ("perc3", "passing"):
        del card["steps"][name]
    (out / BUILD_CARD).write_text(json.dumps(card))
    (out / "perc3" / "model.json").unlink()
    # a step that fails (here perc3: a recording it reads lost its labels) stops the build, naming the command, and
    # keeps the steps before it
    labels = out / "dag2" / "1" / "obstacles.csv"
    labels.rename(labels.with_suffix(".away"))
    with pytest.raises(DrivelabError, match="step 'perc3' failed: drivelab agv train-perception"):
        build(out, TINY, jobs=2)
    assert list(json.loads((out / BUILD_CARD).read_text())["steps"]) == [s.name for s in steps(TINY, 2)][:7]
    labels.with_suffix(".away").rename(labels)
    # the rerun redoes perc3 (its partial folder removed first) and what follows, only
    (out / "perc3").mkdir(exist_ok=True)
    (out / "perc3" / "partial.bin").write_bytes(b"x")
    capfd.readouterr()
    build(out, TINY, jobs=2)
    text = capfd.readouterr().out
    assert text.count("— done") == 7 and "[8/9] perc3" in text and "[9/9] passing" in text
    assert (out / "perc3" / "model.json").exists() and not (out / "perc3" / "partial.bin").exists()
    assert list(json.loads((out / BUILD_CARD).read_text())["steps"])[-2:] == ["perc3", "passing"]


def test_a_build_begun_with_the_old_time_limits_goes_on_and_its_remaining_perception_trains_every_epoch(tmp_path) -> None:  # noqa: ANN001
    from drivelab.cli.agv_build import _read_card, _settings

    now = _settings(BuildConfig(), 2)
    then = {**now, "perception_max_seconds": 1500.0, "pass_perception_max_seconds": 1800.0}
    done = {s: {"seconds": 1.0, "commands": []} for s in ("rec", "perc", "pilot")}
    (tmp_path / BUILD_CARD).write_text(json.dumps({"format": "drivelab-agv-build", "format_version": 1, "config": then, "steps": done}))
    card = _read_card(tmp_path, now)
    # perc was trained with its limit and stays as it was; perc3, still to run, is written down as run without one
    assert card["config"]["perception_max_seconds"] == 1500.0 and card["config"]["pass_perception_max_seconds"] is None
    other = {**then, "pass_perception_max_seconds": 900.0}  # not the old recipe's value: refused, as any other setting
    (tmp_path / BUILD_CARD).write_text(json.dumps({"format": "drivelab-agv-build", "format_version": 1, "config": other, "steps": done}))
    with pytest.raises(FileFormatError, match="pass_perception_max_seconds: 900.0 then, None now"):
        _read_card(tmp_path, now)


def test_the_lane_perception_takes_bend_tracks_and_a_build_begun_before_the_setting_goes_on(tmp_path) -> None:  # noqa: ANN001
    from drivelab.cli.agv_build import _read_card, _settings

    plan = steps(BuildConfig(), jobs=2)  # the recipe as measured: the lane perception with the bend drives
    perc, perc3 = plan[1].parts[0], plan[7].parts[0]
    assert perc[perc.index("--bend-tracks") + 1] == "10" and "--bend-tracks" not in perc3
    assert "--bend-tracks" not in steps(BuildConfig(perception_bend_tracks=0), jobs=2)[1].parts[0]  # the recipe until 2026-12-22
    with pytest.raises(ValueError, match="perception_bend_tracks must be >= 0"):
        BuildConfig(perception_bend_tracks=-1)
    old = BuildConfig(perception_bend_tracks=0)
    then = {k: v for k, v in _settings(old, 2).items() if k != "perception_bend_tracks"}  # a card from before the setting
    done = {s: {"seconds": 1.0, "commands": []} for s in ("rec", "perc")}
    (tmp_path / BUILD_CARD).write_text(json.dumps({"format": "drivelab-agv-build", "format_version": 1, "config": then, "steps": done}))
    assert _read_card(tmp_path, _settings(old, 2))["config"]["perception_bend_tracks"] == 0  # it was built without them
    with pytest.raises(FileFormatError, match="perception_bend_tracks: 0 then, 10 now"):  # its perc has none: say so
        _read_card(tmp_path, _settings(BuildConfig(), 2))
