"""Upright objects in camera frames: the batched drawing against references, shadows, moving meshes."""

import math
import warnings
from unittest import mock

import cv2
import numpy as np
import pytest

from drivelab.sim import simulator as simmod
from drivelab.sim.camera import CameraConfig
from drivelab.sim.render import CameraRenderer
from drivelab.sim.scenario import Obstacle, Scenario
from drivelab.sim.scene import SceneMesh
from drivelab.sim.shadows import object_shadow
from drivelab.sim.simulator import SimConfig, Simulator
from drivelab.sim.track import Track
from drivelab.sim.world import World, WorldConfig, WorldObjects, build_world

BIG = (CameraConfig(name="center", width_px=320, height_px=160),)


_CIRCLE_WORLDS: dict[WorldConfig, World] = {}


def _sim(shadows: bool = False, cameras: tuple = BIG) -> Simulator:
    """A simulator on a 300 m circle. Its world (a 680 m ground texture: seconds to build) is built once per world
    config and shared by the simulators, as ``load_world`` shares a track's world (read only: the simulator's state,
    scenario and renderers are its own)."""
    cfg = SimConfig(world=WorldConfig(scenery=False, shadows=shadows), cameras=cameras)
    if cfg.world not in _CIRCLE_WORLDS:
        _CIRCLE_WORLDS[cfg.world] = build_world(Track.circle(300.0), cfg.world)
    world = _CIRCLE_WORLDS[cfg.world]
    with mock.patch.object(simmod, "build_world", lambda track, config: world):
        return Simulator(0, cfg, track=world.track)


def _objects(*rows: tuple[str, np.ndarray, float, tuple, tuple]) -> WorldObjects:
    return WorldObjects.from_records([(k, np.asarray(xy, float), yaw, size, rgb, False) for k, xy, yaw, size, rgb in rows])


def _ahead(sim: Simulator, dist: float, side: float = 0.0) -> tuple[tuple[float, float, float], np.ndarray]:
    x, y, yaw = sim.track.lane_pose(0.0)
    fwd, left = np.array([math.cos(yaw), math.sin(yaw)]), np.array([-math.sin(yaw), math.cos(yaw)])
    return (x, y, yaw), np.array([x, y]) + fwd * dist + left * side


def _render(sim: Simulator, objects: WorldObjects, pose: tuple[float, float, float]) -> np.ndarray:
    w = sim.world
    return CameraRenderer(sim.cameras["center"], w, SceneMesh(objects, w.sun_dir)).render(*pose)


def _ray_cast_box(sim: Simulator, pose: tuple, center: np.ndarray, yaw: float, size: tuple) -> np.ndarray:
    """Per pixel: the index (0..4: +x, -x, +y, -y, top) of the face of a box the pixel's center ray hits first, -1: none."""
    cam = sim.cameras["center"]
    h, w = cam.height, cam.width
    uu, vv = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
    d_car = cam.rays_car(uu.ravel(), vv.ravel())
    x, y, car_yaw = pose
    c, s = math.cos(car_yaw), math.sin(car_yaw)
    rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    origin = np.array([x, y, 0.0]) + rot @ cam.position_car
    d = d_car @ rot.T
    cb, sb = math.cos(yaw), math.sin(yaw)
    to_box = np.array([[cb, sb, 0], [-sb, cb, 0], [0, 0, 1.0]])  # world -> box frame
    o = to_box @ (origin - np.array([center[0], center[1], 0.0]))
    dl = d @ to_box.T
    lo = np.array([-size[0] / 2, -size[1] / 2, 0.0])
    hi = np.array([size[0] / 2, size[1] / 2, size[2]])
    with np.errstate(divide="ignore", invalid="ignore"):
        t0, t1 = (lo - o) / dl, (hi - o) / dl
    tn, tf = np.minimum(t0, t1), np.maximum(t0, t1)
    t_in, axis = tn.max(axis=1), tn.argmax(axis=1)
    hit = (t_in <= tf.min(axis=1)) & (t_in > 0)
    entering_low = t0[np.arange(len(d)), axis] > t1[np.arange(len(d)), axis]  # entered through the high side
    face = np.select([axis == 0, axis == 1, axis == 2], [np.where(entering_low, 0, 1), np.where(entering_low, 2, 3), 4])
    return np.where(hit, face, -1).reshape(h, w)


def _grown(mask: np.ndarray) -> np.ndarray:
    return cv2.dilate(mask.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)


@pytest.mark.parametrize("yaw_rel", [0.0, 0.6, -1.1])
def test_a_box_drawn_in_batches_agrees_with_a_ray_cast_reference(yaw_rel):
    sim = _sim()
    pose, xy = _ahead(sim, 11.0, side=1.5)
    yaw = pose[2] + yaw_rel
    size = (2.0, 1.2, 1.0)  # lower than the camera: its top is seen
    img = _render(sim, _objects(("box", xy, yaw, size, (200, 20, 200))), pose).astype(int)
    empty = _render(sim, WorldObjects.empty(), pose).astype(int)
    ref = _ray_cast_box(sim, pose, xy, yaw, size)
    diff = np.abs(img - empty).sum(axis=2)
    inside = ref >= 0
    assert inside.sum() > 300
    assert not (inside & (diff < 40)).any()  # every pixel whose center sees the box is drawn,
    assert not ((diff > 120) & ~_grown(inside)).any()  # and only those and their antialiased rim
    # each face seen has its sun-shaded colour, away from its edges
    mesh = SceneMesh(_objects(("box", xy, yaw, size, (200, 20, 200))), sim.world.sun_dir)
    for f in range(5):
        core = ref == f
        core &= np.roll(ref, 1, 0) == f
        core &= np.roll(ref, -1, 0) == f
        core &= np.roll(ref, 1, 1) == f
        core &= np.roll(ref, -1, 1) == f
        if core.sum() < 10:
            continue
        expected = mesh.color[f].astype(int)
        assert np.abs(img[core] - expected).max() <= 2, (f, img[core].mean(axis=0), expected)


def test_a_tree_canopy_is_the_disc_it_projects_to():
    sim = _sim()
    pose, xy = _ahead(sim, 14.0, side=-2.0)
    r, height = 2.0, 6.0
    img = _render(sim, _objects(("tree", xy, 0.0, (2 * r, r, height), (50, 110, 45))), pose).astype(int)
    empty = _render(sim, WorldObjects.empty(), pose).astype(int)
    cam = sim.cameras["center"]
    x, y, yaw = pose
    c, s = math.cos(yaw), math.sin(yaw)
    rel = xy - (x, y)
    center_car = np.array([c * rel[0] + s * rel[1], -s * rel[0] + c * rel[1], height - r])
    uv, depth = cam.project_car(center_car[None])
    radius = cam.focal_px * r / depth[0]
    vv, uu = np.mgrid[: cam.height, : cam.width]
    disc = np.hypot(uu - uv[0, 0], vv - uv[0, 1]) < radius
    diff = np.abs(img - empty).sum(axis=2)
    green = img[..., 1] > img[..., 0] + 20
    assert disc.sum() > 200
    assert (disc & ~(green & (diff > 40))).sum() < 0.02 * disc.sum()  # the disc is drawn (a 24-gon: short at its rim)
    assert not ((diff > 120) & ~_grown(disc) & (vv < uv[0, 1] + radius - 1)).any()  # and nothing else above the trunk


def test_nearer_objects_cover_farther_ones_across_static_scenery_and_obstacles():
    sim = _sim()
    pose, far_xy = _ahead(sim, 25.0)
    w = sim.world
    w.objects = _objects(("wall", far_xy, pose[2] + math.pi / 2, (6.0, 0.4, 3.0), (20, 200, 20)))  # static scenery, far
    r = CameraRenderer(sim.cameras["center"], w, SceneMesh(w.objects, w.sun_dir))
    near = Scenario("one box", (Obstacle("box", 12.0, sim.track.lane_offset_m, size_m=(1.0, 1.0, 1.2), color=(220, 20, 20)),))
    sim.reset(scenario=near)
    img = r.render(*pose, dynamic=sim._dynamic_mesh).astype(int)
    cam = sim.cameras["center"]
    uv, _ = cam.project_car(np.array([[12.0 - 0.5, 0.0, 0.6]]))  # the box's front face, in front of the wall
    u, v = np.round(uv[0]).astype(int)
    assert img[v, u, 0] > 2 * img[v, u, 1], img[v, u]  # red box, not the green wall behind it
    uv, _ = cam.project_car(np.array([[25.0, 2.5, 2.0]]))  # beside the box, above it: the wall
    u, v = np.round(uv[0]).astype(int)
    assert img[v, u, 1] > 2 * img[v, u, 0], img[v, u]


def test_obstacles_cast_shadows_when_the_world_has_them():
    box = Obstacle("box", 9.0, 0.0, size_m=(1.0, 1.0, 3.0))  # the sun (35° azimuth, 40° up): a 3.6 m shadow
    frames, tops = {}, {}
    for shadows in (False, True):
        sim = _sim(shadows, (CameraConfig(name="center", width_px=640, height_px=320),))
        for scen in (Scenario(), Scenario("box", (box,))):
            sim.reset(scenario=scen)
            frames[shadows, len(scen)] = sim.render_camera("center").astype(float)
            tops[shadows, len(scen)] = sim.render_topdown(320, 40.0).astype(float)
    # the shadow's outline, projected into the camera (the ground rows only)
    cam = sim.cameras["center"]
    st = sim.vehicle.state
    outline = object_shadow("box", sim.obstacles.xy[0], np.array(box.size), sim.world.sun_dir)[0]
    c, s = math.cos(st.yaw_rad), math.sin(st.yaw_rad)
    rel = outline - (st.x_m, st.y_m)
    car = np.c_[c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1], np.zeros(len(rel))]
    uv, depth = cam.project_car(car)
    assert (depth > 0).all()
    mask = np.zeros((cam.height, cam.width), np.uint8)
    cv2.fillConvexPoly(mask, np.round(uv).astype(np.int32), 1)
    mask = cv2.erode(mask, np.ones((3, 3), np.uint8)).astype(bool)
    obj = np.abs(frames[False, 1] - frames[False, 0]).sum(axis=2) > 0  # where the box itself is drawn
    ground = mask & ~obj
    assert ground.sum() > 30
    ratio = frames[True, 1][ground].sum(axis=1) / frames[True, 0][ground].sum(axis=1)
    assert np.median(ratio) == pytest.approx(0.5, abs=0.06)
    assert np.abs(frames[False, 1][ground] - frames[False, 0][ground]).max() == 0  # no shadows: none drawn
    # the top-down view darkens the same ground
    darker = tops[True, 1].sum(axis=2) < 0.7 * tops[True, 0].sum(axis=2)
    assert darker.sum() > 30 and (tops[False, 1].sum(axis=2) < 0.7 * tops[False, 0].sum(axis=2)).sum() < darker.sum() / 3


def test_a_moving_obstacle_moves_its_mesh_and_the_frames_follow():
    sim = _sim(shadows=True)
    lead = Obstacle("stopped_car", s_m=15.0, lateral_m=sim.track.lane_offset_m, speed_mps=4.0)
    sim.reset(scenario=Scenario("slow car", (lead,)))
    mesh = sim._dynamic_mesh
    first = sim.render_camera("center").copy()
    for _ in range(15):
        sim.step(0.0, 0.0, 1.0)
    assert sim._dynamic_mesh is mesh  # moved, not rebuilt
    assert np.allclose(mesh.xy, sim.obstacles.xy) and np.allclose(mesh.yaw, sim.obstacles.yaw)
    fresh = SceneMesh(sim.obstacles, sim.world.sun_dir)
    assert np.allclose(mesh.points, fresh.points) and np.allclose(mesh.color, fresh.color)
    moved = sim.render_camera("center")
    st = sim.vehicle.state
    reference = CameraRenderer(sim.cameras["center"], sim.world).render(st.x_m, st.y_m, st.yaw_rad, dynamic=fresh)
    assert np.array_equal(moved, reference)  # no stale cache of the old position
    assert (np.abs(moved.astype(int) - first.astype(int)).sum(axis=2) > 30).sum() > 100  # the car ahead got smaller
    sim.reset()
    assert np.allclose(mesh.xy, SceneMesh(sim.obstacles, sim.world.sun_dir).xy) and sim._dynamic_mesh is mesh


def test_objects_at_or_behind_the_camera_are_skipped_quietly():
    sim = _sim()
    pose, xy = _ahead(sim, 1.2)
    objs = _objects(
        ("box", xy, pose[2], (3.0, 3.0, 2.0), (200, 20, 200)), ("parked_car", xy + 0.5, pose[2], (4.4, 1.8, 1.5), (30, 30, 200))
    )
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        img = _render(sim, objs, pose)
    empty = _render(sim, WorldObjects.empty(), pose)
    assert np.array_equal(img, empty)  # straddling the near plane: not drawn (no clipping)


def test_the_same_pose_renders_the_same_frame_twice():
    sim = Simulator(3, SimConfig(cameras=BIG))
    a = sim.render_camera("center").copy()
    for _ in range(5):
        sim.step(0.6, 0.1, 0.0)
        sim.render_camera("center")
    sim.reset()
    assert np.array_equal(sim.render_camera("center"), a)


@pytest.mark.parametrize("listed_far_first", [True, False])
def test_nearer_scenery_covers_farther_scenery(listed_far_first):
    sim = _sim()
    pose, far_xy = _ahead(sim, 25.0)
    _, near_xy = _ahead(sim, 12.0)
    rows = [
        ("wall", far_xy, pose[2] + math.pi / 2, (6.0, 0.4, 3.0), (20, 200, 20)),
        ("box", near_xy, pose[2], (1.0, 1.0, 1.2), (220, 20, 20)),
    ]
    img = _render(sim, _objects(*(rows if listed_far_first else rows[::-1])), pose).astype(int)
    uv, _ = sim.cameras["center"].project_car(np.array([[11.5, 0.0, 0.6]]))
    u, v = np.round(uv[0]).astype(int)
    assert img[v, u, 0] > 2 * img[v, u, 1], img[v, u]


def test_the_painters_forget_the_meshes_of_earlier_scenarios():
    sim = _sim()
    for k in range(8):
        sim.reset(scenario=Scenario("box", (Obstacle("box", 10.0 + k, 0.0),)))
        sim.render_camera("center")
    painter = sim._renderers["center"].painter
    assert len(painter._sets) <= 4 and len({t for t, _ in painter._colors}) <= 4
