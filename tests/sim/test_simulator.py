import math

import cv2
import numpy as np
import pytest

from drivelab.sim import simulator as simmod
from drivelab.sim.camera import udacity_rig
from drivelab.sim.objects import kind_index
from drivelab.sim.scenario import Obstacle, Scenario, ScenarioConfig, build_scenario
from drivelab.sim.simulator import SimConfig, Simulator
from drivelab.sim.track import Track
from drivelab.sim.world import WorldConfig


def test_same_seed_gives_bit_identical_frames():
    cfg = SimConfig(world=WorldConfig(shadows=True, vary_lighting=True, vary_palette=True), scenario=ScenarioConfig("random", obstacles=3))
    a = Simulator(21, cfg)
    for _ in range(20):
        a.step(0.5, 0.05, 0.0)
    fa = a.render()
    simmod._WORLD_CACHE.clear()  # rebuild the world from scratch
    b = Simulator(21, cfg)
    for _ in range(20):
        b.step(0.5, 0.05, 0.0)
    fb = b.render()
    for name in fa:
        assert np.array_equal(fa[name], fb[name]), name
    c = Simulator(22, cfg)
    assert not np.array_equal(c.render()["center"], fa["center"])


def test_frames_have_sky_above_road_below(sim3, tmp_path):
    sim3.reset(s_m=50.0)
    frames = sim3.render()
    assert set(frames) == {"center", "left", "right"}
    img = frames["center"]
    assert img.shape == (160, 320, 3) and img.dtype == np.uint8
    sky = img[:20].reshape(-1, 3).mean(axis=0)
    road = img[140:, 130:190].reshape(-1, 3).astype(float)
    assert sky[2] > sky[0] + 20  # blue sky
    assert np.abs(road - road.mean(axis=1, keepdims=True)).mean() < 12  # grey asphalt in front of the car
    for name, f in frames.items():  # saved for people to look at
        assert cv2.imwrite(str(tmp_path / f"{name}.png"), cv2.cvtColor(f, cv2.COLOR_RGB2BGR))


def _line_columns(row: np.ndarray) -> np.ndarray:
    row = row.astype(int)
    white = (row.min(axis=1) > 170) & (row.max(axis=1) - row.min(axis=1) < 30)  # white paint
    return np.nonzero(white)[0]


def _gray_columns(row: np.ndarray) -> np.ndarray:
    row = row.astype(int)
    gray = (row.max(axis=1) - row.min(axis=1) < 16) & (row.mean(axis=1) > 50) & (row.mean(axis=1) < 150)  # asphalt
    return np.nonzero(gray)[0]


def test_lane_lines_converge_toward_the_horizon():
    straight = Track.circle(2000.0)  # practically straight over the camera's view (0.4 m off a straight line 40 m ahead)
    # its ground at 0.5 m/px, what a 3 km circle got (a 6 km texture capped at 12 000 px a side): 2.5 s to build, not 7 s
    sim = Simulator(0, SimConfig(world=WorldConfig(scenery=False, texture_m_per_px=0.5)), track=straight)
    img = sim.render(["center"])["center"]
    cam = sim.cameras["center"]
    widths, centers = [], []
    for r in (92, 84, 76, 70):
        cols = _line_columns(img[r])
        left, right = cols[cols < 160], cols[cols >= 160]
        assert len(left) and len(right), f"edge lines not found on both sides in row {r}"
        widths.append(right.mean() - left.mean())
        centers.append((right.mean() + left.mean()) / 2)
    assert all(a > b for a, b in zip(widths, widths[1:], strict=False)), widths
    # extrapolated to the horizon, the two edge lines meet (the vanishing point)
    slope = (widths[0] - widths[-1]) / (92 - 70)
    assert abs(widths[-1] - slope * (70 - cam.horizon_row)) < 8


def test_curve_is_visible_as_asymmetric_road():
    circle = Track.circle(25.0)  # a tight left bend
    sim = Simulator(0, SimConfig(world=WorldConfig(scenery=False)), track=circle)
    img = sim.render(["center"])["center"]
    r = int(sim.cameras["center"].horizon_row) + 10  # ground ~16 m ahead
    cols = _gray_columns(img[r])
    assert len(cols) > 10 and cols.mean() < 159.5 - 20  # the road ahead bends to the left of the image center
    near = _gray_columns(img[150])
    assert abs(near.mean() - 159.5) < 40  # while right in front of the car it is centered


def test_upright_object_stands_on_its_ground_point():
    from drivelab.sim.world import WorldObjects

    sim = Simulator(0, SimConfig(world=WorldConfig(scenery=False)), track=Track.circle(300.0))
    x, y, yaw = sim.track.lane_pose(0.0)
    ahead = np.array([x + 20 * math.cos(yaw), y + 20 * math.sin(yaw)])
    w = sim.world
    w.objects = WorldObjects(
        np.array([kind_index("box")]),
        ahead[None],
        np.array([yaw]),
        np.array([[1.0, 1.0, 1.5]]),
        np.array([[200, 20, 200]], np.uint8),
        np.array([True]),
    )
    from drivelab.sim.render import CameraRenderer, SceneMesh

    r = CameraRenderer(sim.cameras["center"], w, SceneMesh(w.objects, w.sun_dir))
    img = r.render(x, y, yaw)
    im = img.astype(int)
    mask = (im[..., 0] > 2 * im[..., 1] + 20) & (im[..., 2] > 2 * im[..., 1] + 20)  # magenta box
    rows = np.nonzero(mask.any(axis=1))[0]
    assert len(rows) > 3
    # the box's bottom edge is where the ground 19.5 m ahead projects (front face of a 1 m box)
    uv, _ = sim.cameras["center"].project_car(np.array([[19.5, 0.0, 0.0]]))
    assert abs(rows.max() - uv[0, 1]) <= 1.5


def test_off_road_and_collision_detection():
    sim = Simulator(4, SimConfig(world=WorldConfig(scenery=False), scenario=ScenarioConfig("random", obstacles=2, obstacle_kinds=("box",))))
    gt = sim.reset(s_m=30.0)
    assert not gt.off_road and not gt.collision
    gt = sim.reset(s_m=30.0, lateral_offset_m=-3.0)  # right wheels past the right road edge
    assert gt.off_road
    o = sim.obstacles
    p = sim.track.project(o.xy[:1])
    gt = sim.reset(s_m=float(p.s_m[0]), lateral_offset_m=float(p.lateral_offset_m[0]))
    assert gt.collision


def test_progress_laps_and_intervention_reset():
    sim = Simulator(6, SimConfig(world=WorldConfig(scenery=False)))
    gt = sim.reset(s_m=sim.track.length_m - 5.0, speed_mps=10.0)
    for _ in range(30):
        gt = sim.step(0.3, 0.0, 0.0)
    assert gt.lap == 0 and 5.0 < gt.progress_m < 12.0
    assert gt.s_m < 10.0  # wrapped past the start line
    before = gt.progress_m
    gt = sim.place_on_lane_center()
    assert abs(gt.lateral_offset_m) < 1e-4 and abs(gt.heading_error_rad) < 1e-3
    assert gt.progress_m == pytest.approx(before)


def test_nonfinite_controls_are_rejected(sim3):
    with pytest.raises(ValueError, match="steering"):
        sim3.step(0.0, float("nan"), 0.0)


def test_paper_resolution_and_extra_cameras():
    from dataclasses import replace

    rig = udacity_rig(640, 480) + (replace(udacity_rig()[0], name="rear_view", yaw_deg=180.0, forward_m=-2.0),)
    sim = Simulator(1, SimConfig(world=WorldConfig(scenery=False), cameras=rig))
    frames = sim.render()
    assert frames["center"].shape == (480, 640, 3)
    assert frames["rear_view"].shape == (160, 320, 3)


def test_scenarios_change_per_reset_without_rebuilding_the_world():
    sim = Simulator(5, SimConfig(world=WorldConfig(scenery=False)))
    world, textures = sim.world, sim.world.textures[0]
    ob = Obstacle("stopped_car", s_m=60.0, lateral_m=sim.track.lane_offset_m)
    sim.reset(s_m=40.0, scenario=Scenario("one car", (ob,)))
    with_car = sim.render_camera("center").copy()
    assert len(sim.obstacles) == 1 and sim.world is world and sim.world.textures[0] is textures
    sim.reset(s_m=40.0, scenario=Scenario())
    empty = sim.render_camera("center")
    assert len(sim.obstacles) == 0
    changed = np.abs(with_car.astype(int) - empty.astype(int)).sum(axis=2) > 30
    assert changed.sum() > 200  # the car ahead is drawn, and gone again
    # the car is an obstacle: driving into it is a collision
    gt = sim.reset(s_m=60.0, scenario=Scenario("one car", (ob,)))
    assert gt.collision
    assert not sim.reset(s_m=60.0, scenario=Scenario()).collision


def test_scenarios_are_reproducible_from_track_name_and_seed():
    tr = Track.generate(7)
    a, b = build_scenario(tr, "random", seed=3, obstacles=4), build_scenario(tr, "random", seed=3, obstacles=4)
    c = build_scenario(tr, "random", seed=4, obstacles=4)
    assert a == b and a != c and len(a) == 4
    with pytest.raises(ValueError, match="valid: none, random"):
        build_scenario(tr, "no such scenario")


def test_a_moving_obstacle_moves_along_the_road():
    sim = Simulator(5, SimConfig(world=WorldConfig(scenery=False)))
    lead = Obstacle("stopped_car", s_m=30.0, lateral_m=sim.track.lane_offset_m, speed_mps=3.0)
    sim.reset(scenario=Scenario("slow car", (lead,)))
    start = sim.obstacles.xy[0].copy()
    for _ in range(30):
        sim.step(0.0, 0.0, 1.0)
    moved = float(np.hypot(*(sim.obstacles.xy[0] - start)))
    assert moved == pytest.approx(3.0, abs=0.1)  # 1 s at 3 m/s
    sim.reset()
    assert np.allclose(sim.obstacles.xy[0], start)  # back at its start for the next episode


def test_object_kinds_are_one_table():
    from drivelab.sim.objects import OBJECT_KINDS, OBSTACLE_KINDS, SHAPES, object_kind

    assert {"cone", "box", "stopped_car"} <= set(OBSTACLE_KINDS) and "tree" not in OBSTACLE_KINDS
    assert all(k.shape in SHAPES for k in OBJECT_KINDS.values())
    with pytest.raises(ValueError, match="valid: tree, lamp"):
        object_kind("piano")
    with pytest.raises(ValueError, match="object kind"):
        Obstacle("piano", 10.0, 0.0)


def test_scenery_collisions_through_the_grid_agree_with_testing_every_object():
    sim = Simulator(3)
    objs = sim.world.objects
    rng = np.random.default_rng(0)
    hits = 0
    for i in rng.choice(len(objs), 40, replace=False):  # the car put down on and around scenery
        for _ in range(5):
            st = sim.vehicle.state
            st.x_m, st.y_m = objs.xy[i] + rng.normal(0, 2.5, 2)
            st.yaw_rad = float(rng.uniform(-math.pi, math.pi))
            brute = sim._collides_with(*sim._static)
            assert sim._hits_static() == brute
            hits += brute
    assert hits > 20
