"""A town's world: its roads and junctions painted, scenery off the asphalt, the off-road test, and a car that follows a
route through it (the goal reached, a wrong turn counted and planned around)."""

from dataclasses import replace

import numpy as np
import pytest

from drivelab.sim.expert import ExpertDriver
from drivelab.sim.route import plan_route, sample_route
from drivelab.sim.simulator import GroundTruth, SimConfig, Simulator, load_world
from drivelab.sim.track import Track, wrap_angle
from drivelab.sim.world import DRIVABLE_M_PER_PX, WorldConfig

TOWN = 3
CONFIG = SimConfig()


@pytest.fixture(scope="module")
def world():
    return load_world(TOWN, CONFIG.town, CONFIG.world)


def test_the_asphalt_is_where_the_lanes_are_and_scenery_keeps_off_it(world):
    town = world.town
    lanes = np.vstack([lane.path.xy[::20] for lane in town.lanes.values()])
    assert all(world.on_road([p]) for p in lanes)  # every lane center, connectors through junctions included
    for road in town.roads.values():  # beyond the shoulder is grass
        c = road.centerline
        s = np.linspace(5, c.length_m - 5, 7)
        outside = c.point_at(s, c.road_half_width_m + 0.5)
        assert np.array_equal(town.on_road(outside), [world.on_road([p]) for p in outside])
    assert len(world.objects) > 100
    assert not any(world.on_road([p]) for p in world.objects.xy)
    assert world.drivable.mean() > 0.02  # a mask of the town, not an empty one
    assert world.drivable.shape[1] == pytest.approx((world.textures[0].shape[1] * world.m_per_px) / DRIVABLE_M_PER_PX, rel=0.01)


def test_a_camera_at_a_junction_sees_asphalt_and_a_stop_or_give_way_line(world):
    sim = Simulator(TOWN, CONFIG, route=sample_route(world.town, 0, "one_turn"))
    turn = sim.route.commands[0]
    x, y, yaw = sim.track.lane_pose(turn.s_start_m - 12.0)
    frame = sim.render_pose("center", x, y, yaw)
    lower = frame[frame.shape[0] // 2 :].reshape(-1, 3).astype(int)
    grey = (np.abs(lower - lower.mean(axis=1, keepdims=True)).max(axis=1) < 12) & (lower.mean(axis=1) < 140)
    white = lower.min(axis=1) > 200
    assert grey.mean() > 0.2 and white.mean() > 0.003


def _expert_on(track: Track, sim: Simulator) -> ExpertDriver:
    return ExpertDriver(track, vehicle=sim.config.vehicle, dt_s=sim.config.dt_s)


def test_the_expert_follows_routes_of_every_task_to_their_goal(world):
    for task in ("straight", "one_turn", "navigation"):
        route = sample_route(world.town, 1, task)
        sim = Simulator(TOWN, CONFIG, route=route)
        expert = _expert_on(sim.track, sim)
        gt, commands, worst = sim.ground_truth, set(), 0.0
        for _ in range(int((route.goal_s_m / 2 + 30) / sim.config.dt_s)):
            gt = sim.step(*_controls(expert, gt))
            commands.add(gt.command)
            worst = max(worst, abs(gt.lateral_offset_m))
            assert not gt.off_road and not gt.collision, (task, gt)
            if sim.goal_reached:
                break
        assert sim.goal_reached and gt.wrong_turns == 0, task
        assert worst < 0.8, task  # the evaluator intervenes at 1 m
        assert commands == {"follow"} | {c.command for c in route.commands}, task


def _controls(expert: ExpertDriver, gt: GroundTruth) -> tuple[float, float, float]:
    c, _ = expert.act(gt)
    return c.throttle, c.steering, c.brake


def test_another_lane_at_a_junction_is_a_wrong_turn_and_the_route_is_planned_again(world):
    """The car follows route B while the simulator's route is A, which turns elsewhere at a junction: once the car is on
    a lane A does not take, that is one wrong turn, and the new route takes it from there to A's goal."""
    town = world.town
    a = sample_route(town, 2, "one_turn")
    turn = a.commands[0]
    into = a.lane_ids[a.lane_ids.index(next(lane for lane in a.lane_ids if town.lanes[lane].junction_id == turn.junction_id)) - 1]
    other = next(c for c in town.lanes.values() if c.kind == "connector" and c.from_lane == into and c.command != turn.command)
    b = plan_route(town, (a.lane_ids[0], 0.0), (other.to_lane, 20.0))
    sim = Simulator(TOWN, CONFIG, route=a)
    expert = _expert_on(b.track, sim)
    gt = sim.ground_truth
    for _ in range(3000):
        st = sim.vehicle.state
        _, s, off, heading, k = b.track.project_point(st.x_m, st.y_m)
        on_b = replace(gt, s_m=s, lateral_offset_m=off - b.track.lane_offset_m, heading_error_rad=float(wrap_angle(st.yaw_rad - heading)))
        gt = sim.step(*_controls(expert, on_b))
        if gt.wrong_turns:
            break
    assert gt.wrong_turns == 1
    assert other.id in sim.route.lane_ids and sim.route is not a
    assert abs(gt.lateral_offset_m) < 1.0  # measured from the new route's lane
    assert sim.route.lane_ids[-1] == a.lane_ids[-1]  # the same goal
    sim.reset()
    assert sim.route is a and sim.ground_truth.wrong_turns == 0


def test_loops_keep_their_world():
    """A loop's world has no town and measures off-road by its road offset, as before."""
    w = load_world(0, CONFIG.track, WorldConfig(scenery=False))
    assert w.town is None and w.drivable is None and w.roads == [w.track]
    sim = Simulator(0, SimConfig(world=WorldConfig(scenery=False)))
    assert sim.route is None and sim.ground_truth.command == "follow" and sim.route_remaining_m == float("inf")
