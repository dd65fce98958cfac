"""Action types: how an agent's action becomes :class:`drivelab.types.Controls`, in one place.

Each type has ``space()`` (the gymnasium space the agent acts in) and ``to_controls(action, speed_mps)``
(the speed matters only to :class:`CruiseAction`, whose throttle and brake follow a target speed; the
env and the RL pilot call it on every simulator step of an action repeat). The registry
:data:`ACTION_TYPES` maps the names an env config uses to the types.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from gymnasium import spaces

from drivelab.errors import ConfigError
from drivelab.types import Controls

#: the source paper's steering values: 9 values in steps of 0.25 (positive = right)
PAPER_STEERING = (-1.0, -0.75, -0.5, -0.25, 0.0, 0.25, 0.5, 0.75, 1.0)
#: the source paper's throttle values
PAPER_THROTTLE = (0.0, 0.5, 1.0)


class ActionType(Protocol):
    name: str

    def space(self) -> spaces.Space: ...

    def to_controls(self, action: Any, speed_mps: float = 0.0) -> Controls: ...


@dataclass(frozen=True)
class ContinuousAction:
    """``Box(-1, 1, (3,), float32)``: (throttle, steering, brake), steering positive = right.

    Throttle and brake act in [0, 1]; negative values read as 0 (the box is symmetric because
    agents and checkers expect a normalised action space). Values outside [-1, 1] are clipped.
    """

    name: str = "continuous"

    def space(self) -> spaces.Box:
        return spaces.Box(-1.0, 1.0, (3,), np.float32)

    def to_controls(self, action: Any, speed_mps: float = 0.0) -> Controls:
        fast = isinstance(action, np.ndarray) and action.shape == (3,)  # the common case, ~10x cheaper than np.asarray
        values = action.tolist() if fast else np.asarray(action, np.float64).reshape(-1).tolist()
        if len(values) != 3:
            raise ValueError(f"action must have 3 components (throttle, steering, brake), got shape {np.shape(action)}")
        t, s, b = values  # clipped to [-1, 1]; NaN passes through min/max and fails in Controls
        return Controls(throttle=min(max(t, 0.0), 1.0), steering=min(max(s, -1.0), 1.0), brake=min(max(b, 0.0), 1.0))


@dataclass(frozen=True)
class DiscreteAction:
    """``Discrete(len(steering) · len(throttle))``: a steering × throttle grid, no brake.

    Action ``i`` is steering ``steering[i // len(throttle)]`` with throttle
    ``throttle[i % len(throttle)]``. The default is the source paper's 27-action table,
    9 steering values × 3 throttle values::

        i   steering  throttle        i   steering  throttle        i   steering  throttle
        0   -1.00     0.0             9   -0.25     0.0            18    0.50     0.0
        1   -1.00     0.5            10   -0.25     0.5            19    0.50     0.5
        2   -1.00     1.0            11   -0.25     1.0            20    0.50     1.0
        3   -0.75     0.0            12    0.00     0.0            21    0.75     0.0
        4   -0.75     0.5            13    0.00     0.5            22    0.75     0.5
        5   -0.75     1.0            14    0.00     1.0            23    0.75     1.0
        6   -0.50     0.0            15    0.25     0.0            24    1.00     0.0
        7   -0.50     0.5            16    0.25     0.5            25    1.00     0.5
        8   -0.50     1.0            17    0.25     1.0            26    1.00     1.0

    (steering positive = right; brake is always 0: the car slows by rolling resistance and drag.)
    """

    steering: tuple[float, ...] = PAPER_STEERING
    throttle: tuple[float, ...] = PAPER_THROTTLE
    name: str = "discrete"

    def __post_init__(self) -> None:
        for field, values, low in (("steering", self.steering, -1.0), ("throttle", self.throttle, 0.0)):
            if not values or any(not isinstance(x, (int, float)) or not low <= x <= 1.0 for x in values):
                raise ConfigError(f"DiscreteAction.{field} must be a non-empty tuple of numbers in [{low}, 1], got {values!r}")
        object.__setattr__(self, "_table", [Controls(float(t), float(s), 0.0) for s in self.steering for t in self.throttle])

    @property
    def n(self) -> int:
        return len(self.steering) * len(self.throttle)

    def table(self) -> list[Controls]:
        """The controls of every action, index = action."""
        return list(self._table)  # type: ignore[attr-defined]

    def space(self) -> spaces.Discrete:
        return spaces.Discrete(self.n)

    def to_controls(self, action: Any, speed_mps: float = 0.0) -> Controls:
        return self._table[_action_index(action, self.n)]  # type: ignore[attr-defined]


def _action_index(action: Any, n: int) -> int:
    if type(action) is int or isinstance(action, np.integer):  # what agents hand over (SB3: numpy integers), ~5x cheaper
        i = int(action)
    else:
        a = np.asarray(action)
        if a.size != 1 or not np.issubdtype(a.dtype, np.integer) and not float(a.reshape(-1)[0]).is_integer():
            raise ValueError(f"a discrete action is one integer in [0, {n}), got {action!r}")
        i = int(a.reshape(-1)[0])
    if not 0 <= i < n:
        raise ValueError(f"discrete action {i} is outside [0, {n})")
    return i


@dataclass(frozen=True)
class CruiseAction:
    """``Discrete(len(steering) · len(speeds))``: a steering × target-speed grid; a cruise control sets throttle and brake.

    Action ``i`` steers ``steering[i // len(speeds)]`` and holds the target speed
    ``v* = speeds_mps[i % len(speeds)]``: on each simulator step throttle = clip(``gain`` · (v* − v), 0, 1)
    and brake = clip(``brake_gain`` · (v − v* − ``brake_margin_mps``), 0, 1). The agent chooses how fast
    to drive among a few speeds and how to steer, not the pedal (the paper's actions are pedals;
    this is the "throttle that targets a set speed" option, used by tabular Q-learning, which cannot
    learn the slow, delayed effect of a pedal on the speed from a coarse grid).
    """

    steering: tuple[float, ...] = PAPER_STEERING
    speeds_mps: tuple[float, ...] = (4.4704,)
    gain: float = 1.0  #: throttle per m/s below the target
    brake_gain: float = 0.2  #: brake per m/s above the target plus the margin
    brake_margin_mps: float = 0.5  #: overspeed tolerated before braking (rolling resistance and drag slow the car first)
    name: str = "cruise"

    def __post_init__(self) -> None:
        if not self.steering or any(not isinstance(x, (int, float)) or not -1.0 <= x <= 1.0 for x in self.steering):
            raise ConfigError(f"CruiseAction.steering must be a non-empty tuple of numbers in [-1, 1], got {self.steering!r}")
        if not self.speeds_mps or any(not isinstance(x, (int, float)) or not 0.0 <= x <= 40.0 for x in self.speeds_mps):
            raise ConfigError(f"CruiseAction.speeds_mps must be a non-empty tuple of speeds in [0, 40] m/s, got {self.speeds_mps!r}")

    @property
    def n(self) -> int:
        return len(self.steering) * len(self.speeds_mps)

    def space(self) -> spaces.Discrete:
        return spaces.Discrete(self.n)

    def target(self, action: Any) -> tuple[float, float]:
        """(steering, target speed m/s) of an action."""
        i = _action_index(action, self.n)
        k = len(self.speeds_mps)
        return float(self.steering[i // k]), float(self.speeds_mps[i % k])

    def to_controls(self, action: Any, speed_mps: float = 0.0) -> Controls:
        steering, v_set = self.target(action)
        throttle = min(max(self.gain * (v_set - speed_mps), 0.0), 1.0)
        brake = min(max(self.brake_gain * (speed_mps - v_set - self.brake_margin_mps), 0.0), 1.0)
        return Controls(throttle=throttle, steering=steering, brake=brake)


ACTION_TYPES: dict[str, type] = {"continuous": ContinuousAction, "discrete": DiscreteAction, "cruise": CruiseAction}
