"""Who drives the cockpit's car: one named state machine.

::

                 engage                     take_over
    TRAINING ─────────────▶ AUTONOMOUS ─────────────────▶ TAKEN_OVER
       ▲  ◀──── train ────     │   ▲ ◀──── hand_back ─────   │
       └──────────────────── train ──────────────────────────┘

- ``TRAINING``: a person drives (the Udacity simulator's training mode); nobody intervenes.
- ``AUTONOMOUS``: the chosen pilot drives, under the evaluator's safety driver (more than 1 m off
  the lane center, off the road, a collision or a stall puts the car back and counts an intervention).
- ``TAKEN_OVER``: the person took the wheel from the pilot, which counts one intervention, as the
  evaluator counts them; handing back gives the pilot the car where the person left it.

Pausing is not a mode: the clock stops in whichever mode the car is.
"""

from __future__ import annotations

import enum


class Mode(enum.Enum):
    TRAINING = "training"
    AUTONOMOUS = "autonomous"
    TAKEN_OVER = "taken_over"

    @property
    def person_drives(self) -> bool:
        return self is not Mode.AUTONOMOUS


class Event(enum.Enum):
    TRAIN = "train"  #: a person drives, in training mode
    ENGAGE = "engage"  #: the chosen pilot drives
    TAKE_OVER = "take_over"  #: the person takes the wheel from the pilot (an intervention)
    HAND_BACK = "hand_back"  #: and gives it back


TRANSITIONS: dict[tuple[Mode, Event], Mode] = {
    (Mode.TRAINING, Event.ENGAGE): Mode.AUTONOMOUS,
    (Mode.AUTONOMOUS, Event.TRAIN): Mode.TRAINING,
    (Mode.AUTONOMOUS, Event.TAKE_OVER): Mode.TAKEN_OVER,
    (Mode.TAKEN_OVER, Event.HAND_BACK): Mode.AUTONOMOUS,
    (Mode.TAKEN_OVER, Event.TRAIN): Mode.TRAINING,
}


def transition(mode: Mode, event: Event) -> Mode | None:
    """The mode after ``event`` in ``mode``; None where the event means nothing there (it is ignored)."""
    return TRANSITIONS.get((mode, event))
