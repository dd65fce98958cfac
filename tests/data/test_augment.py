import math

import numpy as np
import pytest

from drivelab.data.augment import (
    AugmentConfig,
    Augmenter,
    brightness,
    corrected_steering,
    flip,
    recovery_curvature,
    rig_cameras,
    shadow,
    shift_viewpoint,
    translate,
    valid_mask,
)
from drivelab.data.preprocess import PreprocessConfig, preprocess
from drivelab.sim.simulator import SimConfig, Simulator
from drivelab.sim.vehicle import SteeringGeometry
from drivelab.sim.world import WorldConfig


def test_preprocess_crops_resizes_and_converts_rgb_to_yuv():
    red = np.zeros((160, 320, 3), np.uint8)
    red[..., 0] = 255  # RGB red
    out = preprocess(red)
    assert out.shape == (66, 200, 3) and out.dtype == np.uint8
    assert abs(int(out[0, 0, 0]) - 76) <= 1  # Y of red is 0.299 * 255; a BGR mix-up would give 29
    img = np.zeros((160, 320, 3), np.uint8)
    img[:60] = 255  # sky rows are cropped away
    img[135:] = 255  # and the hood
    assert preprocess(img, PreprocessConfig(color="rgb")).max() == 0
    with pytest.raises(ValueError, match="uint8 RGB"):
        preprocess(np.zeros((160, 320), np.uint8))


def test_recovery_rule_signs_and_magnitude():
    # 0.8 m left of the lane center at 10 m/s: D = 20 m, curvature -6 * 0.8 / 400 (a right turn)
    assert recovery_curvature(0.8, 0.0, 10.0) == pytest.approx(-6 * 0.8 / 400)
    assert recovery_curvature(0.0, 0.05, 10.0) < 0  # pointing left: turn right
    geo = SteeringGeometry()
    assert corrected_steering(geo, 0.0, 0.8, 0.0, 10.0) > 0  # positive steering = right
    assert corrected_steering(geo, 0.0, -0.8, 0.0, 10.0) == pytest.approx(-corrected_steering(geo, 0.0, 0.8, 0.0, 10.0))
    # the correction shrinks with speed (more distance to recover in 2 s)
    assert corrected_steering(geo, 0.0, 0.8, 0.0, 15.0) < corrected_steering(geo, 0.0, 0.8, 0.0, 5.0)


def test_side_camera_corrections_geometric_and_fixed():
    aug = Augmenter(AugmentConfig())
    left = aug.side_camera_steering("left", 0.1, 9.0)
    right = aug.side_camera_steering("right", 0.1, 9.0)
    assert left > 0.1 > right
    assert aug.side_camera_steering("center", 0.1, 9.0) == 0.1
    fixed = Augmenter(AugmentConfig(side_correction=0.2))
    assert fixed.side_camera_steering("left", 0.1, 9.0) == pytest.approx(0.3)
    assert fixed.side_camera_steering("right", 0.1, 9.0) == pytest.approx(-0.1)


def test_flip_brightness_shadow_translate():
    rng = np.random.default_rng(0)
    img = np.random.default_rng(1).integers(0, 256, (160, 320, 3), dtype=np.uint8)
    f, s = flip(img, 0.3)
    assert s == -0.3 and np.array_equal(f[:, 0], img[:, -1])
    bright = np.full((4, 4, 3), 250, np.uint8)
    assert brightness(bright, rng, 1.15, 1.16).min() == 255  # clipped, never wrapped to 31
    sh = shadow(img, rng)
    assert (sh <= img).all() and (sh < img).any()
    assert (sh == img).any()  # one side only
    out, s = translate(img, 0.0, np.random.default_rng(3))
    assert out.shape == img.shape and -0.1 <= s <= 0.1


def test_viewpoint_transform_matches_a_render_from_the_shifted_pose():
    """The exactness check: on ground pixels, the flat-ground transform of a frame agrees with the
    frame rendered at the shifted and rotated pose (tolerance: 20 of 255 per channel)."""
    sim = Simulator(5, SimConfig(world=WorldConfig(scenery=False)))
    cam = sim.cameras["center"]
    for s_m, dy, dpsi in [(50.0, 0.5, 0.0), (120.0, -0.6, 0.04), (300.0, 0.3, -0.05)]:
        x, y, yaw = sim.track.lane_pose(s_m)
        base = sim.render_pose("center", x, y, yaw)
        truth = sim.render_pose("center", x - math.sin(yaw) * dy, y + math.cos(yaw) * dy, yaw + dpsi)
        warped = shift_viewpoint(base, cam, dy, dpsi)
        ground = valid_mask(cam, dy, dpsi) & (np.arange(160)[:, None] >= cam.horizon_row + 4)
        diff = np.abs(warped.astype(int) - truth.astype(int)).max(axis=2)[ground]
        assert ground.mean() > 0.4
        assert (diff <= 20).mean() >= 0.97, (s_m, (diff <= 20).mean())
        # and the shift is really there: the untransformed frame differs far more
        raw = np.abs(base.astype(int) - truth.astype(int)).max(axis=2)[ground]
        assert diff.mean() < 0.5 * raw.mean()


def test_augmenter_is_deterministic_by_seed():
    aug = Augmenter(AugmentConfig(viewpoint_prob=1.0, shadow_prob=1.0), rig_cameras(None))
    img = np.random.default_rng(1).integers(0, 256, (160, 320, 3), dtype=np.uint8)
    a = aug(img, "left", 0.1, 20.0, np.random.default_rng([7, 0, 3]))
    b = aug(img, "left", 0.1, 20.0, np.random.default_rng([7, 0, 3]))
    c = aug(img, "left", 0.1, 20.0, np.random.default_rng([7, 1, 3]))
    assert np.array_equal(a[0], b[0]) and a[1] == b[1]
    assert not np.array_equal(a[0], c[0])


def test_composed_warp_equals_shift_then_preprocess():
    from drivelab.data.augment import _shifted_input
    from drivelab.data.preprocess import crop_resize

    sim = Simulator(5, SimConfig(world=WorldConfig(scenery=False)))
    cam = sim.cameras["center"]
    x, y, yaw = sim.track.lane_pose(80.0)
    frame = sim.render_pose("center", x, y, yaw)
    pre = PreprocessConfig()
    direct = _shifted_input(frame, cam, 0.4, 0.03, pre).astype(int)
    two_step = crop_resize(shift_viewpoint(frame, cam, 0.4, 0.03), pre).astype(int)
    assert (np.abs(direct - two_step).max(axis=2) <= 25).mean() > 0.97
    # no shift: the composed warp is the plain crop and resize
    same = _shifted_input(frame, cam, 0.0, 0.0, pre).astype(int)
    assert (np.abs(same - crop_resize(frame, pre).astype(int)).max(axis=2) <= 25).mean() > 0.97
