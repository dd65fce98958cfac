"""The navigation benchmark and the route commands: the expert on routes of every task, its table and map, a filmed
route, a recording with the route's commands, and an old ground_truth.csv refused."""

import csv
import json

import av
import pytest

from drivelab.cli import main
from drivelab.data.record import Recorder
from drivelab.data.udacity import COMMAND_CODES, GROUND_TRUTH_COLUMNS, GROUND_TRUTH_NAME
from drivelab.driving import pilot_spec
from drivelab.driving.navigation import evaluate_routes, navigation_table, plot_routes
from drivelab.errors import FileFormatError
from drivelab.sim.route import TASKS as ROUTE_TASKS
from drivelab.sim.simulator import SimConfig
from drivelab.sim.world import WorldConfig

NO_SCENERY = SimConfig(world=WorldConfig(scenery=False))


def test_the_expert_succeeds_on_every_task_and_the_table_and_map_say_so(tmp_path):
    evals = evaluate_routes([pilot_spec("expert")], [1, 10001], [0], ROUTE_TASKS, sim_config=NO_SCENERY, progress=False)
    (e,) = evals
    assert len(e.drives) == 6  # 2 towns x 3 tasks x 1 route
    for d in e.drives:
        assert d.drive.goal_reached and d.drive.success and d.drive.wrong_turns == 0, d.summary()
        assert d.drive.route_completion == pytest.approx(1.0, abs=0.01) and d.driving_score > 99
    f = e.figures()
    assert f["success_pct"] == 100.0 and f["interventions_per_km"] == 0.0 and f["km"] > 1.0
    text = navigation_table(evals)
    assert "held-out" in text and "training" in text and "one_turn" in text
    doc = e.to_json()
    assert set(doc["by_task"]) == {f"{t} {w}" for t in ("straight", "one_turn", "navigation") for w in ("training", "held-out")}
    plot_routes(evals, tmp_path / "routes.png", NO_SCENERY)
    assert (tmp_path / "routes.png").stat().st_size > 20_000


def test_a_route_is_driven_to_its_goal_and_filmed_with_the_town_map(tmp_path, capsys):
    summary, video = tmp_path / "route.json", tmp_path / "route.mp4"
    assert main(["drive", "expert", "--town", "2", "--route", "3", "--task", "one_turn", "--no-scenery", "--json", str(summary)]) == 0
    out = capsys.readouterr().out
    assert "reached the goal" in out and "0 wrong turns" in out
    doc = json.loads(summary.read_text())
    assert doc["goal_reached"] and doc["success"] and doc["route_length_m"] > 100
    rc = main(
        [
            "drive",
            "expert",
            "--town",
            "2",
            "--route",
            "3",
            "--task",
            "one_turn",
            "--no-scenery",
            "--video",
            str(video),
            "--max-seconds",
            "4",
        ]
    )
    assert rc == 0 and "did not reach the goal" in capsys.readouterr().out
    with av.open(str(video)) as c:
        assert c.streams.video[0].frames >= 100


def test_routes_are_recorded_with_their_commands(tmp_path):
    out = tmp_path / "rec"
    assert (
        main(
            ["record", str(out), "--towns", "4", "--routes", "5", "--task", "one_turn", "--cameras", "center", "--fps", "5", "--no-scenery"]
        )
        == 0
    )
    with open(out / GROUND_TRUTH_NAME, newline="") as f:
        rows = list(csv.DictReader(f))
    codes = {int(r["command"]) for r in rows}
    assert COMMAND_CODES["follow"] in codes and codes & {COMMAND_CODES["left"], COMMAND_CODES["right"]}
    assert {r["track"] for r in rows} == {"4"}
    meta = json.loads((out / "drivelab.json").read_text())
    assert meta["recordings"][0]["route"] == 5 and meta["recordings"][0]["task"] == "one_turn"


def test_an_old_ground_truth_file_is_refused_before_anything_is_written(tmp_path, capsys):
    out = tmp_path / "old"
    (out / "IMG").mkdir(parents=True)
    old = ",".join(GROUND_TRUTH_COLUMNS[:-1]) + "\n"  # before the command column
    (out / GROUND_TRUTH_NAME).write_text(old)
    assert main(["record", str(out), "--track", "0", "--seconds", "1", "--cameras", "center", "--no-scenery"]) == 2
    assert "ground_truth.csv" in capsys.readouterr().err
    with pytest.raises(FileFormatError, match="record into a new folder"):
        Recorder(out, cameras=("center",))
    assert (out / GROUND_TRUTH_NAME).read_text() == old and not list((out / "IMG").iterdir())


def test_obstacles_along_a_route_are_passed_by_the_avoiding_expert_and_hit_by_the_lane_keeper():
    """CoRL2017's fourth column: a named scenario on a road lane of a navigation route (a box, a stopped car), clear of
    the junctions; a pass through the oncoming lane is no wrong turn."""
    evals = evaluate_routes(
        [pilot_spec("expert-avoid"), pilot_spec("expert")],
        [10000],
        [10000, 10002],
        tasks=["obstacles"],
        sim_config=NO_SCENERY,
        progress=False,
    )
    avoid, keeper = evals
    assert [d.drive.scenario for d in avoid.drives] == ["lane_box", "stopped_car"]
    assert all(d.drive.success and d.drive.wrong_turns == 0 for d in avoid.drives)
    assert not any(d.drive.success for d in keeper.drives) and all(d.drive.collision_steps for d in keeper.drives)
    assert "obstacles" in navigation_table(evals)


def test_a_scenario_on_a_route_keeps_clear_of_junctions():
    from drivelab.sim.route import SCENARIO_CLEARANCE_M, sample_route, scenario_on_route
    from drivelab.sim.simulator import load_world

    town = load_world(10000, NO_SCENERY.town, NO_SCENERY.world).town
    for seed in range(10000, 10006):
        route = sample_route(town, seed, "navigation")
        scenario = scenario_on_route(route, town, "lane_cones", seed)
        for o in scenario.obstacles:
            span = next(sp for sp in route.lane_spans if sp.s_start_m <= o.s_m < sp.s_end_m)
            assert town.lanes[span.lane_id].kind == "road"
            assert span.s_start_m + SCENARIO_CLEARANCE_M <= o.s_m <= span.s_end_m - SCENARIO_CLEARANCE_M + 1e-6
            assert SCENARIO_CLEARANCE_M <= o.s_m <= route.goal_s_m - SCENARIO_CLEARANCE_M + 1e-6
