"""The cockpit's messages between the page and the server, over one websocket.

Page → server: JSON text, one command each (``type`` names it). Any viewer may send ``view``; the
others count only from the tab that drives.

==========  ==================================================================================
``input``   ``seq`` (int, echoed back as ``ack``), ``steer_keys`` (-1, 0, 1), ``steer_axis``
            (-1..1 or null), ``throttle``, ``brake`` (0..1): what the driver's hands do now
``event``   ``event``: ``train``, ``engage``, ``take_over`` or ``hand_back`` (see :mod:`.modes`)
``pause``   ``paused``: bool
``reset``   put the car back on its lane center
``record``  ``on``: bool — start or stop writing the Udacity log
``pilot``   ``name``: one of the pilots the hello message offers
``world``   ``track`` (int >= 0), ``scenario`` (a scenario name or ``none``), ``scenario_seed``
            (int >= 0), ``scenery``, ``shadows``, ``vary_lighting``, ``vary_palette`` (bools)
``view``    ``cameras``: the camera names this viewer shows (a subset of the hello's ``cameras``)
``drawn``   the last frame received is on the screen (flow control, below)
==========  ==================================================================================

Server → page: JSON text for ``hello`` (role, choices, the track map) and ``notice`` (a problem to
show); one binary message per simulator step — a 4-byte little-endian length, a JSON header (the
``telemetry``, whose ``ack`` is the last input its step applied, and the image names and sizes),
then the JPEG images back to back — so a frame and the telemetry it shows arrive as one message.

Flow control: at most :data:`FRAMES_IN_FLIGHT` frames are on their way to a viewer that has not
said ``drawn`` for them; newer steps replace the frame waiting to go. A tab that decodes slower
than the simulator steps thus shows fewer, fresh frames, never a growing queue of old ones (with
no such limit the browser's socket buffers held a third of a second of frames on a loaded machine).
"""

from __future__ import annotations

import json
import math
import struct
from dataclasses import dataclass

from drivelab.cockpit.manual import ManualInput
from drivelab.cockpit.modes import Event

MAX_MESSAGE_BYTES = 64 * 1024  #: a command is a few hundred bytes; anything larger closes the connection (1009)
FRAMES_IN_FLIGHT = 2  #: frames sent to a viewer and not yet drawn: one on the screen's way, one on the wire


class MessageError(ValueError):
    """A message the server cannot use; ``kind`` groups problems so that each kind is logged once per connection."""

    def __init__(self, kind: str, message: str) -> None:
        super().__init__(message)
        self.kind = kind


@dataclass(frozen=True)
class SetInput:
    input: ManualInput
    seq: int


@dataclass(frozen=True)
class ModeEvent:
    event: Event


@dataclass(frozen=True)
class Pause:
    paused: bool


@dataclass(frozen=True)
class ResetToLane:
    pass


@dataclass(frozen=True)
class Record:
    on: bool


@dataclass(frozen=True)
class ChoosePilot:
    name: str


@dataclass(frozen=True)
class ChooseWorld:
    track: int
    scenario: str | None  #: None: nothing on the road
    scenario_seed: int = 0
    scenery: bool = True
    shadows: bool = False
    vary_lighting: bool = False
    vary_palette: bool = False


@dataclass(frozen=True)
class View:
    cameras: tuple[str, ...]


@dataclass(frozen=True)
class Drawn:
    pass


Command = SetInput | ModeEvent | Pause | ResetToLane | Record | ChoosePilot | ChooseWorld | View | Drawn


def _field(msg: dict, name: str, kinds: type | tuple[type, ...], what: str, default: object = ...) -> object:
    if name not in msg:
        if default is ...:
            raise MessageError("missing_field", f"a {msg['type']!r} message without its {name!r} field ({what})")
        return default
    value = msg[name]
    # JSON has one number type: an int where a float is wanted is fine, a bool never is
    if isinstance(value, bool) and bool not in (kinds if isinstance(kinds, tuple) else (kinds,)):
        raise MessageError("bad_field", f"{msg['type']}.{name} must be {what}, got {value!r}")
    if not isinstance(value, kinds):
        raise MessageError("bad_field", f"{msg['type']}.{name} must be {what}, got {value!r}")
    if isinstance(value, float) and not math.isfinite(value):
        raise MessageError("bad_field", f"{msg['type']}.{name} must be a finite number, got {value!r}")
    return value


def _number(msg: dict, name: str, low: float, high: float) -> float:
    raw = _field(msg, name, (int, float), f"a number in [{low:g}, {high:g}]", 0.0)
    value = float(raw) if isinstance(raw, float) or abs(raw) <= 2**53 else math.inf  # type: ignore[arg-type]  # JSON ints have any size
    if not low <= value <= high:
        raise MessageError("bad_field", f"{msg['type']}.{name} must be in [{low:g}, {high:g}], got {value!r}")
    return value


def _count(msg: dict, name: str, default: object = ...) -> int:
    value = _field(msg, name, int, "an integer >= 0", default)
    if not isinstance(value, int) or value < 0:
        raise MessageError("bad_field", f"{msg['type']}.{name} must be an integer >= 0, got {value!r}")
    return value


def _flag(msg: dict, name: str, default: object = ...) -> bool:
    return bool(_field(msg, name, bool, "true or false", default))


def _input(msg: dict) -> SetInput:
    keys = _field(msg, "steer_keys", int, "-1, 0 or 1", 0)
    if keys not in (-1, 0, 1):
        raise MessageError("bad_field", f"input.steer_keys must be -1, 0 or 1, got {keys!r}")
    axis = _field(msg, "steer_axis", (int, float, type(None)), "a number in [-1, 1] or null", None)
    if axis is not None:
        axis = _number(msg, "steer_axis", -1.0, 1.0)
    hands = ManualInput(int(keys), axis, _number(msg, "throttle", 0.0, 1.0), _number(msg, "brake", 0.0, 1.0))  # type: ignore[arg-type]
    return SetInput(hands, _count(msg, "seq", 0))


def _event(msg: dict) -> ModeEvent:
    name = _field(msg, "event", str, "train, engage, take_over or hand_back")
    try:
        return ModeEvent(Event(name))
    except ValueError:
        raise MessageError("bad_field", f"event.event must be one of {', '.join(e.value for e in Event)}, got {name!r}") from None


def _world(msg: dict) -> ChooseWorld:
    scenario = _field(msg, "scenario", str, "a scenario name or 'none'", "none")
    return ChooseWorld(
        track=_count(msg, "track"),
        scenario=None if scenario == "none" else str(scenario),
        scenario_seed=_count(msg, "scenario_seed", 0),
        scenery=_flag(msg, "scenery", True),
        shadows=_flag(msg, "shadows", False),
        vary_lighting=_flag(msg, "vary_lighting", False),
        vary_palette=_flag(msg, "vary_palette", False),
    )


def _view(msg: dict) -> View:
    cameras = _field(msg, "cameras", list, "a list of camera names")
    if not all(isinstance(c, str) for c in cameras):  # type: ignore[union-attr]
        raise MessageError("bad_field", f"view.cameras must be camera names, got {cameras!r}")
    return View(tuple(cameras))  # type: ignore[arg-type]


_PARSERS = {
    "input": _input,
    "event": _event,
    "pause": lambda m: Pause(_flag(m, "paused")),
    "reset": lambda m: ResetToLane(),
    "record": lambda m: Record(_flag(m, "on")),
    "pilot": lambda m: ChoosePilot(str(_field(m, "name", str, "a pilot's name"))),
    "world": _world,
    "view": _view,
    "drawn": lambda m: Drawn(),
}


def parse_command(message: str | bytes) -> Command:
    """One websocket message from the page -> its command; :class:`MessageError` names what is wrong."""
    if isinstance(message, bytes):
        raise MessageError("binary", f"a binary message of {len(message)} bytes (commands are JSON text)")
    try:
        msg = json.loads(message)
    except ValueError as e:
        raise MessageError("bad_json", f"a message that is not JSON ({e}): {message[:80]!r}") from None
    if not isinstance(msg, dict) or not isinstance(msg.get("type"), str):
        raise MessageError("no_type", f"a message that is not a JSON object with a 'type': {message[:80]!r}")
    parser = _PARSERS.get(msg["type"])
    if parser is None:
        raise MessageError("unknown_type", f"an unknown message type {msg['type']!r} (known: {', '.join(_PARSERS)})")
    return parser(msg)


def encode_frame(header: dict, images: dict[str, bytes]) -> bytes:
    """One step for the page: the JSON header (with each image's name and size added) and the JPEGs after it."""
    head = json.dumps({**header, "images": [[name, len(data)] for name, data in images.items()]}, separators=(",", ":")).encode()
    return b"".join((struct.pack("<I", len(head)), head, *images.values()))


def decode_frame(message: bytes) -> tuple[dict, dict[str, bytes]]:
    """The inverse of :func:`encode_frame` (tests and benchmarks read frames as the page does)."""
    (n,) = struct.unpack_from("<I", message)
    header = json.loads(message[4 : 4 + n])
    images, at = {}, 4 + n
    for name, size in header.pop("images"):
        images[name] = message[at : at + size]
        at += size
    return header, images
