"""The simulator's fast paths give what the slow arithmetic they replaced gives, to the bit (no timings here:
benchmarks/rl_speed.py measures them)."""

import math

import numpy as np
import pytest

from drivelab.sim.avoidance import _obstacles_ahead, obstacles_ahead
from drivelab.sim.scenario import ScenarioConfig
from drivelab.sim.simulator import SimConfig, Simulator
from drivelab.sim.track import Track, _min_far_distance
from drivelab.sim.vehicle import VehicleConfig
from drivelab.sim.world import WorldConfig, build_world


def _waypoints_by_point_at(tr: Track, x: float, y: float, yaw: float, s_m: float, count: int, spacing_m: float) -> np.ndarray:
    """Track.waypoints as it was: point_at's numpy arithmetic, then the rotation into the car's frame."""
    p = tr.point_at(s_m + spacing_m * np.arange(1, count + 1), tr.lane_offset_m) - np.array([x, y])
    c, sn = math.cos(yaw), math.sin(yaw)
    return np.stack([c * p[:, 0] + sn * p[:, 1], -sn * p[:, 0] + c * p[:, 1]], axis=1)


def _min_far_distance_full(x: np.ndarray, y: np.ndarray) -> float:
    """_min_far_distance as it was: the whole (n, n) matrix of np.hypot."""
    step = max(len(x) // 512, 1)
    px, py = x[::step], y[::step]
    seg = np.hypot(np.diff(px, append=px[0]), np.diff(py, append=py[0]))
    s = np.concatenate([[0.0], np.cumsum(seg)[:-1]])
    ds = np.abs(s[:, None] - s[None, :])
    ds = np.minimum(ds, seg.sum() - ds)
    d = np.hypot(px[:, None] - px[None, :], py[:, None] - py[None, :])
    d[ds < 60.0] = np.inf
    return float(d.min())


@pytest.mark.parametrize("seed", [0, 5, 10033])
def test_waypoints_equal_point_at_arithmetic_bit_for_bit(seed):
    tr, rng = Track.generate(seed), np.random.default_rng(seed)
    for s_m in [0.0, tr.length_m - 1e-9, *rng.uniform(0, tr.length_m, 60)]:
        x, y, yaw = tr.lane_pose(float(s_m), float(rng.normal(0, 1)))
        yaw += float(rng.normal(0, 0.3))
        for count, spacing in ((10, 4.0), (3, 0.25), (25, 13.3)):
            fast = tr.waypoints(x, y, yaw, float(s_m), count, spacing)
            slow = _waypoints_by_point_at(tr, x, y, yaw, float(s_m), count, spacing)
            assert fast.shape == slow.shape == (count, 2) and fast.tobytes() == slow.tobytes()


def test_offset_within_agrees_with_the_projection():
    tr, rng = Track.generate(7), np.random.default_rng(0)
    half = tr.road_half_width_m
    for _ in range(3000):
        s = float(rng.uniform(0, tr.length_m))
        hint = tr.project_point(*tr.lane_pose(s)[:2])[0]
        # points around the car's sample out to beyond the road's edge, many near the bound the shortcut uses
        x, y, _ = tr.lane_pose(s + float(rng.normal(0, 1.5)), float(rng.uniform(-half - 1.5, half + 1.5)) - tr.lane_offset_m)
        assert tr.offset_within(x, y, hint, half) == (abs(tr.project_point(x, y, hint)[2]) <= half)


@pytest.mark.parametrize("seed", [1, 4, 9990])
def test_min_far_distance_equals_the_full_matrix(seed):
    tr = Track.generate(seed)
    for x, y in ((tr.xy[:, 0], tr.xy[:, 1]), (tr.xy[::7, 0], tr.xy[::7, 1]), (tr.xy[:300, 0], tr.xy[:300, 1])):
        assert _min_far_distance_full(x, y) == _min_far_distance(x, y)


def test_a_camera_less_simulator_never_paints_its_world_and_a_late_painting_is_the_same():
    sim = Simulator(11, SimConfig(world=WorldConfig(vary_lighting=True, vary_palette=True, shadows=True)))
    for _ in range(5):
        sim.step(0.5, 0.1, 0.0)
    assert sim.world._pictures is None and sim._camera_renderers is None  # ground truth needs neither
    frame = sim.render_camera("center")
    fresh = build_world(sim.track, sim.config.world)  # painted from the same kept RNG state, at another moment
    assert all(np.array_equal(a, b) for a, b in zip(sim.world.textures, fresh.textures, strict=True))
    assert np.array_equal(sim.world.panorama, fresh.panorama) and frame.shape == (160, 320, 3)


def test_obstacles_ahead_hands_out_what_it_works_out_once_per_ground_truth():
    sim = Simulator(4, SimConfig(world=WorldConfig(scenery=False), scenario=ScenarioConfig("slow_vehicle", 2)), scenario=None)
    cones = ScenarioConfig("lane_cones", 3).build(sim.track)
    for k in range(60):
        gt = sim.step(0.6, 0.02, 0.0)
        sc = cones if k % 3 == 0 else sim.scenario  # another scenario on the same track and ground truth: no mix-up
        first = obstacles_ahead(sim.track, sc, gt)
        again = obstacles_ahead(sim.track, sc, gt, VehicleConfig())  # an equal car: the kept answer, as a new list
        assert first == again == _obstacles_ahead(sim.track, sc, gt, VehicleConfig(), 0.5) and first is not again
        wide = obstacles_ahead(sim.track, sc, gt, clearance_m=1.5)
        assert wide == _obstacles_ahead(sim.track, sc, gt, VehicleConfig(), 1.5)
    assert first and first[0].speed_mps > 0  # the moving car, where at_time puts it
