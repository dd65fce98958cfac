"""Named obstacle scenarios: seeded, with a difficulty, held-out seeds, clear errors."""

from __future__ import annotations

import pytest

from drivelab.errors import ConfigError, UnknownNameError
from drivelab.sim.avoidance import obstacle_groups, plan_avoidance
from drivelab.sim.scenario import (
    HELDOUT_SCENARIO_SEED_START,
    NAMED_SCENARIOS,
    SCENARIO_INFO,
    Obstacle,
    Scenario,
    ScenarioConfig,
    build_scenario,
    check_scenario_seeds,
    is_heldout_scenario_seed,
)
from drivelab.sim.track import Track


@pytest.fixture(scope="module")
def track() -> Track:
    return Track.generate(10003)


@pytest.mark.parametrize("name", NAMED_SCENARIOS)
def test_each_scenario_is_reproducible_from_its_seeds_and_differs_between_seeds(track: Track, name: str) -> None:
    a, b = build_scenario(track, name, 10001), build_scenario(track, name, 10001)
    assert a == b and len(a) > 0 and a.route_m is not None and 0 < a.route_m <= track.length_m
    others = [build_scenario(track, name, s) for s in (10002, 10003, 10004)]
    assert any(o.obstacles != a.obstacles for o in others)
    assert build_scenario(Track.generate(10004), name, 10001).obstacles != a.obstacles  # the track seed counts too
    info = SCENARIO_INFO[name]
    assert info.difficulty in ("easy", "medium", "hard") and info.action in ("pass", "stop", "none", "follow") and info.description


def test_held_out_scenario_seeds_start_at_10000_like_tracks() -> None:
    assert HELDOUT_SCENARIO_SEED_START == 10000
    assert is_heldout_scenario_seed(10000) and not is_heldout_scenario_seed(9999)


def test_bad_names_and_seeds_give_errors_listing_the_valid_ones(track: Track) -> None:
    with pytest.raises(UnknownNameError, match="valid: .*lane_box.*road_blocked.*shoulder.*slow_vehicle"):
        ScenarioConfig("lane_bx", 3)
    with pytest.raises(ConfigError, match=r"integer >= 0 \(0-9999 training, >= 10000 held out\)"):
        ScenarioConfig("lane_box", -1)
    with pytest.raises(ConfigError, match="10000 held out"):
        check_scenario_seeds([3, -2])
    with pytest.raises(ConfigError, match="10000 held out"):
        check_scenario_seeds(["a"])
    assert check_scenario_seeds(7) == (7,)


def test_lane_scenarios_plan_a_pass_the_blocked_road_a_stop_and_the_shoulder_nothing(track: Track) -> None:
    v = 4.0
    for name in ("lane_box", "lane_cones", "stopped_car", "lane_blocked"):
        plan = plan_avoidance(track, build_scenario(track, name, 10002), v)
        assert plan.passes and not plan.stops, name
        assert all(p.offset_m > 0.5 for p in plan.passes), name  # to the left, into the free lane
    blocked = plan_avoidance(track, build_scenario(track, "road_blocked", 10002), v)
    assert blocked.stops and not blocked.passes
    assert not plan_avoidance(track, build_scenario(track, "shoulder", 10002), v).passes
    assert not plan_avoidance(track, build_scenario(track, "shoulder", 10002), v).stops


def test_a_group_of_cones_or_a_line_across_the_road_is_one_hazard_and_groups_30_m_apart_are_not(track: Track) -> None:
    L = track.length_m
    for seed in range(10000, 10006):
        cones = build_scenario(track, "lane_cones", seed)
        assert len(cones.obstacles) >= 3 and set(obstacle_groups(cones, L)) == {0}, seed
        line = build_scenario(track, "road_blocked", seed)
        assert set(obstacle_groups(line, L)) == {0}, seed
        blocked = build_scenario(track, "lane_blocked", seed)
        groups = obstacle_groups(blocked, L)
        starts = [i for i, g in enumerate(groups) if g == i]  # one per box, car or cone group, 30-70 m apart
        firsts = [i for i, o in enumerate(blocked.obstacles) if i == 0 or o.s_m - blocked.obstacles[i - 1].s_m > 20.0]
        assert starts == firsts, seed
    lane = track.lane_offset_m
    across_the_line = Scenario(
        "x", (Obstacle("cone", 1.0, lane), Obstacle("box", 100.0, lane), Obstacle("cone", L - 2.0, lane), Obstacle("cone", L - 30.0, lane))
    )
    assert obstacle_groups(across_the_line, L) == (0, 1, 0, 3)  # 3 m apart over the start line: one group
    unwrapped = Scenario("w", (Obstacle("cone", -1.0, lane), Obstacle("cone", L + 2.0, lane), Obstacle("box", 60.0, lane)))
    assert obstacle_groups(unwrapped, L) == (0, 0, 2)  # positions are taken modulo the track's length
    # a cone beside a stopped car (4.4 m long) and a box 4.8 m beyond the car's end: the gap is from the car's end
    beside = Scenario("b", (Obstacle("stopped_car", 100.0, lane), Obstacle("cone", 100.5, -lane), Obstacle("box", 107.5, lane)))
    assert obstacle_groups(beside, L) == (0, 0, 0)
    assert obstacle_groups(beside, L, gap_m=4.0) == (0, 0, 2)
    moving = Scenario("y", (Obstacle("stopped_car", 50.0, lane, speed_mps=2.0), Obstacle("box", 52.0, lane)))
    assert obstacle_groups(moving, L) == (0, 1)  # a vehicle that moves is a hazard of its own
    assert obstacle_groups(Scenario("z", ()), L) == ()
