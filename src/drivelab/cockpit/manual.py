"""A person at the wheel: raw keyboard, mouse or gamepad input turned into smooth, speed-limited controls.

Keys are all-or-nothing, so a log recorded from the keyboard as it comes would hold steering that
jumps between 0 and full lock. As in the Udacity simulator's training mode, a held key moves the
steering toward its lock at a limited rate and a released one lets it come back to center; an
analog axis (the mouse's position, a gamepad stick) is followed through a first-order lag. Either
way the steering is limited with speed to what keeps the lateral acceleration under
``max_lateral_accel_mps2`` (v² · curvature), so a keyboard tap at 25 mph is a lane change, not a
spin, and the labels stay ones a cloned network can follow.

The smoothing runs at the simulator's rate on the server, never at the browser's frame rate:
the same input gives the same controls whatever the page's speed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from drivelab import _validate as v
from drivelab.sim.vehicle import SteeringGeometry, VehicleConfig
from drivelab.types import Controls, Observation


@dataclass(frozen=True)
class ManualInput:
    """What the driver's hands do now, as the page sends it.

    ``steer_keys``: -1 a left key held, +1 a right one, 0 none (both: 0). ``steer_axis``: an analog
    steering position in [-1, 1] (+ = right) from the mouse or a gamepad, None when none is used; it
    wins over the keys. ``throttle``, ``brake``: pedal positions in [0, 1] (a key gives 1).
    """

    steer_keys: int = 0
    steer_axis: float | None = None
    throttle: float = 0.0
    brake: float = 0.0

    def __post_init__(self) -> None:
        v.one_of("ManualInput", "steer_keys", self.steer_keys, (-1, 0, 1))
        if self.steer_axis is not None:
            v.in_range("ManualInput", "steer_axis", self.steer_axis, -1.0, 1.0)
        v.in_range("ManualInput", "throttle", self.throttle, 0.0, 1.0)
        v.in_range("ManualInput", "brake", self.brake, 0.0, 1.0)


NEUTRAL = ManualInput()  #: hands off: no steering, no pedals (what a lost connection leaves)


@dataclass(frozen=True)
class ManualConfig:
    steer_rate_per_s: float = 2.0  #: a held key moves the steering this much per second (full lock in 0.5 s)
    return_rate_per_s: float = 3.0  #: a released key lets it come back to center this fast
    axis_lag_s: float = 0.08  #: time constant of the first-order lag behind an analog axis
    pedal_rate_per_s: float = 4.0  #: throttle and brake follow their pedal at most this fast (a key: full in 0.25 s)
    max_lateral_accel_mps2: float = 6.0  #: steering limited to v² · curvature below this (a car's grip, with margin)

    def __post_init__(self) -> None:
        for name in ("steer_rate_per_s", "return_rate_per_s", "pedal_rate_per_s", "max_lateral_accel_mps2"):
            v.positive("ManualConfig", name, getattr(self, name))
        v.non_negative("ManualConfig", "axis_lag_s", self.axis_lag_s)


def _toward(value: float, target: float, max_step: float) -> float:
    return value + min(max(target - value, -max_step), max_step)


class ManualPilot:
    """The person as a pilot of the drive loop: :meth:`act` turns the latest :class:`ManualInput` into controls."""

    name = "manual"
    cameras: tuple[str, ...] = ()  # the person looks at the page
    last_label: Controls | None = None  # what a person steers is the log's label

    def __init__(self, config: ManualConfig | None = None, vehicle: VehicleConfig | None = None) -> None:
        self.config = config or ManualConfig()
        self.geometry = SteeringGeometry(vehicle)
        self.input = NEUTRAL
        self.reset()

    def reset(self) -> None:
        self.steering = self.throttle = self.brake = 0.0

    def take(self, controls: Controls | None) -> None:
        """The person takes the wheel where the car is: the smoothing starts from its ``controls`` (no jump to 0 in a
        bend); the hands count from their next input, which the page sends on every change of mode."""
        self.reset()
        if controls is not None:
            self.steering, self.throttle, self.brake = controls.steering, controls.throttle, controls.brake
        self.input = NEUTRAL

    def steering_limit(self, speed_mps: float) -> float:
        """The largest |steering| that keeps v² · curvature under the lateral limit at ``speed_mps`` (1 when slow)."""
        speed = max(speed_mps, 0.5)
        return abs(self.geometry.steering(self.config.max_lateral_accel_mps2 / speed**2))

    def act(self, observation: Observation) -> Controls:
        c, i, dt = self.config, self.input, observation.dt_s
        limit = self.steering_limit(observation.speed_mps)
        if i.steer_axis is not None:
            alpha = 1.0 if c.axis_lag_s == 0 else 1.0 - math.exp(-dt / c.axis_lag_s)
            self.steering += alpha * (i.steer_axis * limit - self.steering)
        elif i.steer_keys:
            self.steering = _toward(self.steering, i.steer_keys * limit, c.steer_rate_per_s * dt)
        else:
            self.steering = _toward(self.steering, 0.0, c.return_rate_per_s * dt)
        self.steering = min(max(self.steering, -limit), limit)
        self.throttle = _toward(self.throttle, i.throttle, c.pedal_rate_per_s * dt)
        self.brake = _toward(self.brake, i.brake, c.pedal_rate_per_s * dt)
        return Controls(throttle=self.throttle, steering=self.steering, brake=self.brake)
