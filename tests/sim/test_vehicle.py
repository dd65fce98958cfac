import math

import pytest

from drivelab.sim.vehicle import MPH_TO_MPS, Vehicle, VehicleConfig


def test_full_throttle_tops_out_at_30_mph():
    car = Vehicle()
    for _ in range(30 * 60):
        car.step(1.0, 0.0, 0.0, 1 / 30)
    assert car.state.speed_mps <= 30 * MPH_TO_MPS + 1e-9
    assert car.state.speed_mps > 25 * MPH_TO_MPS


def test_brake_stops_and_never_reverses():
    car = Vehicle()
    car.reset(0, 0, 0, 10.0)
    for _ in range(120):
        car.step(0.0, 0.0, 1.0, 1 / 30)
    assert car.state.speed_mps == 0.0


def test_positive_steering_turns_right_on_the_expected_circle():
    car = Vehicle()
    car.reset(0.0, 0.0, 0.0, 5.0)
    dt = 1 / 30
    xs, ys = [], []
    for _ in range(600):
        car.step(0.05, 0.4, 0.0, dt)  # ~holds speed; steering right
        xs.append(car.state.x_m)
        ys.append(car.state.y_m)
    assert min(ys) < -5  # turned right (clockwise): y decreases
    # kinematic bicycle (center reference): path radius = l_r / sin(beta), beta = atan(tan(delta) / 2)
    delta = 0.4 * math.radians(25)
    beta = math.atan(math.tan(delta) / 2)
    radius = 1.35 / math.sin(beta)
    # the center moves at the slip angle -beta (right of the heading); the circle lies to its right
    cx, cy = -radius * math.sin(beta), -radius * math.cos(beta)
    r_obs = [math.hypot(x - cx, y - cy) for x, y in zip(xs, ys, strict=False)]
    assert max(abs(r - radius) for r in r_obs) < 0.01 * radius


def test_curvature_label_roundtrip_and_sign():
    car = Vehicle()
    k = car.curvature_inv_m(0.3)
    assert k > 0  # right turn: positive, as NVIDIA's 1/r
    assert car.steering_for_curvature(k) == pytest.approx(0.3)


def test_invalid_vehicle_config():
    with pytest.raises(ValueError, match="wheelbase_m"):
        VehicleConfig(wheelbase_m=0)
