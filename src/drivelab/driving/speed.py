"""Speed control for pilots that only steer: drive.py's PI controller and the popular speed-limit variant.

A controller turns (speed mph, steering, the pilot's controls) into one signed throttle, as the
Udacity simulator takes it (below 0 brakes); :func:`split_throttle` turns that into (throttle, brake).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from drivelab.errors import UnknownNameError
from drivelab.types import Controls

SpeedControl = Callable[[float, float, Controls], float]  #: (speed mph, steering, pilot's controls) -> signed throttle


@dataclass
class PIController:
    """drive.py's: ``throttle = Kp·(set − v) + Ki·Σ(set − v)``, the integral summed per frame (not per second)."""

    set_mph: float = 9.0
    kp: float = 0.1
    ki: float = 0.002
    integral: float = 0.0

    def throttle(self, speed_mph: float) -> float:
        error = self.set_mph - speed_mph
        self.integral += error
        return self.kp * error + self.ki * self.integral

    def __call__(self, speed_mph: float, steering: float, controls: Controls) -> float:
        return self.throttle(speed_mph)


@dataclass
class SpeedLimitController:
    """naokishibuya/car-behavioral-cloning's: ``throttle = 1 − steering² − (speed/limit)²``; the limit is 25 mph and
    drops to 10 mph once the car is faster than the current limit (back to 25 when it is not)."""

    max_mph: float = 25.0
    min_mph: float = 10.0
    limit_mph: float = 25.0

    def __call__(self, speed_mph: float, steering: float, controls: Controls) -> float:
        self.limit_mph = self.min_mph if speed_mph > self.limit_mph else self.max_mph
        return 1.0 - steering**2 - (speed_mph / self.limit_mph) ** 2


class PilotThrottle:
    """The pilot's own command: throttle − brake (a brake is a negative throttle to the simulator)."""

    def __call__(self, speed_mph: float, steering: float, controls: Controls) -> float:
        return controls.throttle - controls.brake


SPEED_CONTROLS: dict[str, Callable[[float], SpeedControl]] = {
    "pi": lambda speed_mph: PIController(set_mph=speed_mph),
    "limit": lambda speed_mph: SpeedLimitController(),
    "pilot": lambda speed_mph: PilotThrottle(),
}


def speed_controller(kind: str, speed_mph: float = 9.0) -> SpeedControl:
    """A fresh controller of ``kind`` ("pi", "limit" or "pilot") for set speed ``speed_mph``."""
    try:
        return SPEED_CONTROLS[kind](speed_mph)
    except KeyError:
        raise UnknownNameError("speed control", kind, tuple(SPEED_CONTROLS)) from None


def split_throttle(u: float) -> tuple[float, float]:
    """A signed throttle -> (throttle, brake), each in [0, 1]."""
    return (min(u, 1.0), 0.0) if u >= 0 else (0.0, min(-u, 1.0))
