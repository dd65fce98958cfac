"""A route's high-level commands as training data: names, branch indices, mirror images.

A recording on a route writes each row's command in ``ground_truth.csv`` (column ``command``,
CARLA 0.8's codes, :data:`~drivelab.data.udacity.COMMAND_CODES`). Models index their branches by
:data:`COMMANDS`: branch k is the command of code k + 2, so the order is the codes' order.
"""

from __future__ import annotations

import os

import numpy as np

from drivelab.data.reader import DrivingLog, LogError
from drivelab.data.udacity import COMMAND_CODES, GROUND_TRUTH_NAME

#: the branches' order: branch k is the command whose code is k + 2 (follow, left, right, straight)
COMMANDS: tuple[str, ...] = tuple(sorted(COMMAND_CODES, key=COMMAND_CODES.__getitem__))
FIRST_CODE = COMMAND_CODES[COMMANDS[0]]
COMMAND_COLUMN = "command"
#: a horizontally flipped frame: a left turn is a right turn, follow and straight stay themselves
MIRRORED = np.array([COMMANDS.index({"left": "right", "right": "left"}.get(c, c)) for c in COMMANDS], np.int64)


def command_index(name: str) -> int:
    """The branch of a command name; an unknown name is an error that lists the known ones."""
    try:
        return COMMANDS.index(name)
    except ValueError:
        raise ValueError(f"unknown route command {name!r}; the commands are {', '.join(COMMANDS)}") from None


def command_indices(log: DrivingLog) -> np.ndarray | None:
    """Each row's branch index (int64, 0 = follow), or None for a log without a ``command`` column.

    A value that is not one of the codes is an error naming the log's ground-truth file and the row's image.
    """
    gt = log.ground_truth
    if gt is None or COMMAND_COLUMN not in gt:
        return None
    codes = np.asarray(gt[COMMAND_COLUMN], np.float64)
    index = codes - FIRST_CODE
    bad = ~np.isin(index, np.arange(len(COMMANDS)))
    if bad.any():
        i = int(np.argmax(bad))
        path = log.logs[int(log.source[i])].parent / GROUND_TRUTH_NAME if log.logs else GROUND_TRUTH_NAME
        known = ", ".join(f"{code} ({name})" for name, code in COMMAND_CODES.items())
        image = os.path.basename(log.center[i] or log.left[i] or log.right[i])
        raise LogError(f"{path}: the row of {image}: column 'command' must be one of {known}, got {codes[i]}")
    return index.astype(np.int64)


def has_commands(indices: np.ndarray | None) -> bool:
    """A log worth a branched model: it has a ``command`` column, and some command other than follow."""
    return indices is not None and bool((indices != 0).any())
