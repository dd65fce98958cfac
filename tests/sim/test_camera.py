import math

import numpy as np
import pytest

from drivelab.sim.camera import Camera, CameraConfig, select_cameras, udacity_rig


def test_udacity_rig_defaults():
    names = [c.name for c in udacity_rig()]
    assert names == ["center", "left", "right"]
    c, left, right = udacity_rig()
    assert (c.width_px, c.height_px, c.vfov_deg, c.height_m, c.forward_m) == (320, 160, 60.0, 1.2, 1.0)
    assert left.left_m == pytest.approx(0.8) and right.left_m == pytest.approx(-0.8)
    assert 9.0 <= c.pitch_deg <= 10.0


def test_known_ground_point_projects_to_expected_pixel():
    cam = Camera(CameraConfig())
    # the optical axis meets the ground 1.2 / tan(9.5°) m ahead of the lens: the principal point
    ahead = 1.0 + 1.2 / math.tan(math.radians(9.5))
    uv, depth = cam.project_car(np.array([[ahead, 0.0, 0.0]]))
    assert uv[0] == pytest.approx([159.5, 79.5], abs=1e-6)
    # a point 2 m to the left at the same depth: left of center by f * 2 / depth pixels
    f = 80 / math.tan(math.radians(30))
    uv, depth = cam.project_car(np.array([[ahead, 2.0, 0.0]]))
    assert uv[0, 0] == pytest.approx(159.5 - f * 2.0 / depth[0], abs=1e-6)
    assert uv[0, 1] == pytest.approx(79.5, abs=1e-6)


def test_ground_from_pixel_inverts_projection_and_horizon():
    cam = Camera(CameraConfig(pitch_deg=12.0, yaw_deg=5.0, left_m=0.3))
    pts = np.array([[5.0, 1.0, 0.0], [12.0, -3.0, 0.0], [30.0, 4.0, 0.0]])
    uv, _ = cam.project_car(pts)
    back = cam.ground_from_pixel(uv[:, 0], uv[:, 1])
    assert np.allclose(back, pts[:, :2], atol=1e-9)
    # the horizon row: above it, rays never meet the ground
    assert np.isnan(cam.ground_from_pixel(np.array([100.0]), np.array([cam.horizon_row - 1]))).all()
    far = cam.ground_from_pixel(np.array([159.5]), np.array([cam.horizon_row + 0.01]))
    assert np.hypot(*far[0]) > 1000


def test_intrinsics_and_extrinsics_are_consistent():
    cam = Camera(CameraConfig(name="x", width_px=640, height_px=480))
    assert cam.K[0, 0] == pytest.approx(240 / math.tan(math.radians(30)))
    r = cam.T_car_from_cam[:3, :3]
    assert np.allclose(r @ r.T, np.eye(3))
    assert np.allclose(cam.T_car_from_cam[:3, 3], [1.0, 0.0, 1.2])
    # the optical axis points forward and down by the pitch
    axis = r @ np.array([0, 0, 1.0])
    assert axis[0] > 0 and axis[2] == pytest.approx(-math.sin(math.radians(9.5)))


@pytest.mark.parametrize(
    "kwargs, field",
    [({"vfov_deg": 180.0}, "vfov_deg"), ({"vfov_deg": 200.0}, "vfov_deg"), ({"width_px": 0}, "width_px"), ({"height_m": -1.0}, "height_m")],
)
def test_invalid_camera_config_names_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        CameraConfig(**kwargs)


def test_unknown_camera_name_lists_valid_ones():
    with pytest.raises(ValueError, match=r"unknown camera name 'front'.*center"):
        select_cameras(udacity_rig(), ["front"])
