"""Kinematic bicycle model of the car (pure Python floats: it runs once per 1/30 s step).

Conventions: the reference point is the car's center (midway between the axles); yaw is
counter-clockwise from +x; the steering command is in [-1, 1] with positive = turn RIGHT,
as in the Udacity simulator, and maps linearly to the front wheel angle (max 25°).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from drivelab import _validate as v
from drivelab.types import MPH_TO_MPS


@dataclass(frozen=True)
class VehicleConfig:
    wheelbase_m: float = 2.7
    length_m: float = 4.5
    width_m: float = 1.8
    track_width_m: float = 1.6  #: distance between the left and right wheels
    max_wheel_angle_deg: float = 25.0
    top_speed_mph: float = 30.0
    max_accel_mps2: float = 4.0  #: engine acceleration at full throttle from standstill
    max_brake_mps2: float = 8.0
    drag_per_m: float = 0.0012  #: aerodynamic deceleration = drag_per_m * v² (1/m)
    rolling_mps2: float = 0.15  #: rolling resistance deceleration
    steer_rate_per_s: float = 0.0  #: max change of the steering command per second; 0 = instant (Udacity)

    def __post_init__(self) -> None:
        o = "VehicleConfig"
        for f in ("wheelbase_m", "length_m", "width_m", "track_width_m", "top_speed_mph", "max_accel_mps2", "max_brake_mps2"):
            v.positive(o, f, getattr(self, f))
        v.in_range(o, "max_wheel_angle_deg", self.max_wheel_angle_deg, 1.0, 60.0)
        v.non_negative(o, "drag_per_m", self.drag_per_m)
        v.non_negative(o, "rolling_mps2", self.rolling_mps2)
        v.non_negative(o, "steer_rate_per_s", self.steer_rate_per_s)

    @property
    def top_speed_mps(self) -> float:
        return self.top_speed_mph * MPH_TO_MPS

    @property
    def max_wheel_angle_rad(self) -> float:
        return math.radians(self.max_wheel_angle_deg)


@dataclass
class VehicleState:
    x_m: float = 0.0
    y_m: float = 0.0
    yaw_rad: float = 0.0
    speed_mps: float = 0.0
    steering: float = 0.0  #: applied steering command in [-1, 1], positive = right
    throttle: float = 0.0
    brake: float = 0.0

    def copy(self) -> VehicleState:
        return VehicleState(**self.__dict__)


class Vehicle:
    """Integrates the kinematic bicycle model with a fixed time step."""

    def __init__(self, config: VehicleConfig | None = None) -> None:
        self.config = config or VehicleConfig()
        self.state = VehicleState()

    def reset(self, x_m: float, y_m: float, yaw_rad: float, speed_mps: float = 0.0) -> None:
        self.state = VehicleState(x_m=x_m, y_m=y_m, yaw_rad=yaw_rad, speed_mps=speed_mps)

    def wheel_angle_rad(self, steering: float) -> float:
        """Front wheel angle, positive = LEFT (counter-clockwise) as in the world frame."""
        return -steering * self.config.max_wheel_angle_rad

    def curvature_inv_m(self, steering: float) -> float:
        """Path curvature 1/r of a steering command, positive = right turn (NVIDIA's label)."""
        return math.tan(steering * self.config.max_wheel_angle_rad) / self.config.wheelbase_m

    def steering_for_curvature(self, curvature_inv_m: float) -> float:
        """Inverse of :meth:`curvature_inv_m` (positive curvature = right), unclipped."""
        return math.atan(curvature_inv_m * self.config.wheelbase_m) / self.config.max_wheel_angle_rad

    def step(self, throttle: float, steering: float, brake: float, dt: float) -> None:
        c, s = self.config, self.state
        throttle = min(max(throttle, 0.0), 1.0)
        brake = min(max(brake, 0.0), 1.0)
        steering = min(max(steering, -1.0), 1.0)
        if c.steer_rate_per_s > 0:
            dmax = c.steer_rate_per_s * dt
            steering = s.steering + min(max(steering - s.steering, -dmax), dmax)
        v_top = c.top_speed_mps
        accel = throttle * c.max_accel_mps2 * max(1.0 - s.speed_mps / v_top, 0.0)
        decel = brake * c.max_brake_mps2 + c.drag_per_m * s.speed_mps**2 + (c.rolling_mps2 if s.speed_mps > 0 else 0.0)
        speed = s.speed_mps + (accel - decel) * dt
        speed = min(max(speed, 0.0), v_top)
        v_mid = 0.5 * (s.speed_mps + speed)
        delta = self.wheel_angle_rad(steering)
        beta = math.atan(0.5 * math.tan(delta))  # slip angle at the center (l_r = L / 2)
        yaw_rate = v_mid / (0.5 * c.wheelbase_m) * math.sin(beta)
        yaw_mid = s.yaw_rad + 0.5 * yaw_rate * dt  # midpoint rule: exact on circles to O(dt³)
        s.x_m += v_mid * math.cos(yaw_mid + beta) * dt
        s.y_m += v_mid * math.sin(yaw_mid + beta) * dt
        s.yaw_rad = (s.yaw_rad + yaw_rate * dt + math.pi) % (2 * math.pi) - math.pi
        s.speed_mps = speed
        s.steering, s.throttle, s.brake = steering, throttle, brake

    def corners(self) -> list[tuple[float, float]]:
        """Car body rectangle corners in world coordinates (front-left, front-right, rear-right, rear-left)."""
        return self._body_points(self.config.length_m / 2, self.config.width_m / 2)

    def wheels(self) -> list[tuple[float, float]]:
        """Wheel contact points in world coordinates (FL, FR, RR, RL)."""
        return self._body_points(self.config.wheelbase_m / 2, self.config.track_width_m / 2)

    def _body_points(self, half_l: float, half_w: float) -> list[tuple[float, float]]:
        s = self.state
        c, sn = math.cos(s.yaw_rad), math.sin(s.yaw_rad)
        out = []
        for fx, fy in ((half_l, half_w), (half_l, -half_w), (-half_l, -half_w), (-half_l, half_w)):
            out.append((s.x_m + c * fx - sn * fy, s.y_m + sn * fx + c * fy))
        return out


class SteeringGeometry:
    """Steering command <-> path curvature of a car (steering positive = right, as the logs; curvature 1/m, right +)."""

    def __init__(self, vehicle: VehicleConfig | None = None) -> None:
        self._car = Vehicle(vehicle)

    def curvature(self, steering: float) -> float:
        return self._car.curvature_inv_m(steering)

    def steering(self, curvature_right: float) -> float:
        return max(-1.0, min(1.0, self._car.steering_for_curvature(curvature_right)))
