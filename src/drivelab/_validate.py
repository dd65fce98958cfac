"""Small validators for frozen config dataclasses: errors name the field and what was expected."""

from __future__ import annotations

import math
from collections.abc import Iterable

from drivelab.errors import ConfigError


def positive(owner: str, field: str, value: float) -> None:
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise ConfigError(f"{owner}.{field} must be a positive number, got {value!r}")


def non_negative(owner: str, field: str, value: float) -> None:
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
        raise ConfigError(f"{owner}.{field} must be a number >= 0, got {value!r}")


def in_range(owner: str, field: str, value: float, low: float, high: float, *, open_high: bool = False) -> None:
    ok = isinstance(value, (int, float)) and math.isfinite(value) and low <= value and (value < high if open_high else value <= high)
    if not ok:
        bracket = ")" if open_high else "]"
        raise ConfigError(f"{owner}.{field} must be in [{low}, {high}{bracket}, got {value!r}")


def one_of(owner: str, field: str, value: object, choices: Iterable[object]) -> None:
    choices = list(choices)
    if value not in choices:
        raise ConfigError(f"{owner}.{field} must be one of {choices}, got {value!r}")
