"""The wire dialect of the Udacity simulator: Engine.IO + Socket.IO framing, telemetry and steer messages.

Pure functions, no sockets. The simulator speaks an old dialect that no maintained Socket.IO
library accepts any more (see ``shared/reference/udacity.md``): it opens a plain websocket on
``/socket.io/?EIO=4&transport=websocket`` and then sends Socket.IO events (``42[...]``) without
the CONNECT packet ``40``, pings the server itself (``2`` -> ``3``) and sends every number as a
string. A current Socket.IO client (python-socketio 5) sends ``40`` and waits for
``40{"sid": ...}``, and expects the server to ping. This module encodes and decodes both.

Text packets: one digit of Engine.IO type, then for a MESSAGE (``4``) one digit of Socket.IO
type, an optional ``/namespace,``, an optional numeric ack id and a JSON payload. Anything that
does not fit raises :class:`ProtocolError` whose ``kind`` names the class of problem (a server
logs each kind once per connection) and whose message says what was wrong.
"""

from __future__ import annotations

import base64
import binascii
import json
import math
import re
from dataclasses import dataclass
from enum import IntEnum
from typing import Any

import cv2
import numpy as np

from drivelab.errors import DrivelabError

MAX_MESSAGE_BYTES = 8 * 1024 * 1024  #: larger websocket messages are refused (a 320x160 JPEG is ~10-40 kB)
IMAGE_WIDTH_PX, IMAGE_HEIGHT_PX = 320, 160  #: the simulator's center camera
STEERING_ANGLE_MAX_DEG = 25.0  #: steering 1.0 = 25 degrees of wheel angle (telemetry reports degrees)
TELEMETRY_FIELDS = ("steering_angle", "throttle", "speed", "image")


class EngineType(IntEnum):
    OPEN = 0
    CLOSE = 1
    PING = 2
    PONG = 3
    MESSAGE = 4
    UPGRADE = 5
    NOOP = 6


class SocketType(IntEnum):
    CONNECT = 0
    DISCONNECT = 1
    EVENT = 2
    ACK = 3
    CONNECT_ERROR = 4
    BINARY_EVENT = 5
    BINARY_ACK = 6


class ProtocolError(DrivelabError, ValueError):
    """A message that does not follow the dialect. ``kind``: a short tag of the problem class (for once-per-kind logging)."""

    def __init__(self, kind: str, message: str) -> None:
        super().__init__(message)
        self.kind = kind


@dataclass(frozen=True)
class Packet:
    """One decoded text packet. ``data``: the raw text after the type digit for Engine.IO packets
    (``"probe"`` of ``2probe``, the JSON of ``0{...}``), the decoded JSON for Socket.IO ones (None if absent)."""

    engine: EngineType
    socket: SocketType | None = None
    namespace: str = "/"
    ack_id: int | None = None
    data: Any = None

    @property
    def is_event(self) -> bool:
        return self.engine == EngineType.MESSAGE and self.socket == SocketType.EVENT


@dataclass(frozen=True)
class Telemetry:
    """One frame from the simulator: the car's state and its center camera (JPEG bytes, not yet decoded)."""

    steering_angle_deg: float  #: current wheel angle, + = right (normalised command x 25)
    throttle: float  #: applied throttle
    speed_mph: float
    image_jpeg: bytes
    decimal_comma: bool = False  #: the numbers came as '0,1234' (a comma-decimal locale: replies must use commas too)


@dataclass(frozen=True)
class SteerCommand:
    """A reply of the server: steering in [-1, 1] (+ = right); throttle > 0 accelerates, < 0 brakes."""

    steering: float
    throttle: float


# --- decoding ---------------------------------------------------------------------------------


def _no_constants(name: str) -> float:
    raise ValueError(f"{name} is not valid JSON")


def loads(text: str) -> Any:
    """Strict JSON: no NaN/Infinity literals; nesting too deep for the parser is an error like any other."""
    try:
        return json.loads(text, parse_constant=_no_constants)
    except (ValueError, RecursionError) as e:  # JSONDecodeError is a ValueError; so are over-long integers
        raise ProtocolError("json", f"invalid JSON payload: {_short(str(e))} in {_short(text)!r}") from None


def _short(text: str, limit: int = 80) -> str:
    return text if len(text) <= limit else text[:limit] + f"... ({len(text)} chars)"


_NAMESPACE = re.compile(r"/[^,]*,")
_ACK_ID = re.compile(r"\d{1,15}")


def decode_packet(message: str | bytes) -> Packet:
    """A websocket text message -> :class:`Packet`. Binary messages, unknown types, a bad namespace or JSON raise ProtocolError."""
    if isinstance(message, (bytes, bytearray, memoryview)):
        raise ProtocolError("binary", f"a binary websocket message ({len(message)} bytes); this dialect sends text only")
    if not message:
        raise ProtocolError("empty", "an empty websocket message")
    head = message[0]
    if not ("0" <= head <= "6"):
        raise ProtocolError("engine_type", f"unknown Engine.IO packet type {head!r} in {_short(message)!r}")
    engine = EngineType(int(head))
    if engine != EngineType.MESSAGE:
        return Packet(engine, data=message[1:])
    if len(message) < 2 or not ("0" <= message[1] <= "6"):
        raise ProtocolError("socket_type", f"a MESSAGE without a valid Socket.IO packet type: {_short(message)!r}")
    socket = SocketType(int(message[1]))
    rest, pos = message, 2
    if socket in (SocketType.BINARY_EVENT, SocketType.BINARY_ACK):
        raise ProtocolError("binary", "a binary Socket.IO event (attachments are not part of this dialect)")
    namespace = "/"
    m = _NAMESPACE.match(rest, pos)
    if m:
        namespace = m.group()[:-1]
        pos = m.end()
    elif rest.startswith("/", pos):  # '41/chat' (a namespace without payload has no comma)
        namespace, pos = rest[pos:], len(rest)
    ack_id = None
    m = _ACK_ID.match(rest, pos)
    if m:
        ack_id, pos = int(m.group()), m.end()
    payload = rest[pos:]
    data = loads(payload) if payload else None
    return Packet(engine, socket, namespace, ack_id, data)


def event_of(packet: Packet) -> tuple[str, list[Any]]:
    """The name and arguments of an EVENT packet (``42["name", arg, ...]``)."""
    data = packet.data
    if not isinstance(data, list) or not data or not isinstance(data[0], str):
        raise ProtocolError("event", f'an EVENT whose payload is not ["name", ...]: {_short(json.dumps(data))}')
    return data[0], data[1:]


_NUMBER = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?")
_COMMA_NUMBER = re.compile(r"[+-]?\d+,\d+")


def parse_number(name: str, value: object) -> tuple[float, bool]:
    """A telemetry field -> (finite float, written with a decimal comma). Strings as the simulator sends them
    (``"-0.0000"``, ``"2.707887E-06"``, ``"0,1500"`` on a comma-decimal machine); plain JSON numbers are accepted too."""
    comma = False
    if isinstance(value, bool) or not isinstance(value, (str, int, float)):
        raise ProtocolError(
            "field_type",
            f"telemetry field {name!r} must be a string holding a number, got {type(value).__name__} {_short(json.dumps(value))}",
        )
    if isinstance(value, str):
        text = value.strip()
        if _COMMA_NUMBER.fullmatch(text):
            text, comma = text.replace(",", "."), True
        elif not _NUMBER.fullmatch(text):
            raise ProtocolError("number", f"telemetry field {name!r} is not a number: {_short(value)!r}")
        number = float(text)
    else:
        number = float(value)
    if not math.isfinite(number):
        raise ProtocolError("number", f"telemetry field {name!r} is not finite: {value!r}")
    return number, comma


def parse_telemetry(payload: object) -> Telemetry | None:
    """The payload of a ``telemetry`` event -> Telemetry, or None for an empty one (``{}`` or ``null``: someone is
    driving by hand, answer ``manual``). Missing fields, non-numbers, NaN/inf, implausible values or invalid base64 raise."""
    if payload is None or payload == {}:
        return None
    if not isinstance(payload, dict):
        raise ProtocolError("telemetry", f"telemetry payload must be an object, got {type(payload).__name__}")
    missing = [f for f in TELEMETRY_FIELDS if f not in payload]
    if missing:
        has = ", ".join(sorted(map(str, payload))) or "nothing"
        raise ProtocolError("missing_field", f"telemetry lacks {', '.join(missing)} (has {_short(has)})")
    angle, c1 = parse_number("steering_angle", payload["steering_angle"])
    throttle, c2 = parse_number("throttle", payload["throttle"])
    speed, c3 = parse_number("speed", payload["speed"])
    # a wheel cannot turn past a right angle and the simulator's car tops out at 30 mph
    if abs(angle) > 90.0:
        raise ProtocolError("range", f"telemetry steering_angle {angle} deg is outside [-90, 90]")
    if abs(throttle) > 10.0:
        raise ProtocolError("range", f"telemetry throttle {throttle} is outside [-10, 10]")
    if abs(speed) > 500.0:
        raise ProtocolError("range", f"telemetry speed {speed} mph is outside [-500, 500]")
    image = payload["image"]
    if not isinstance(image, str):
        raise ProtocolError("field_type", f"telemetry field 'image' must be a base64 string, got {type(image).__name__}")
    try:
        jpeg = base64.b64decode(image, validate=True)
    except (binascii.Error, ValueError) as e:
        raise ProtocolError("base64", f"telemetry image is not valid base64 ({e})") from None
    return Telemetry(angle, throttle, speed, jpeg, decimal_comma=c1 or c2 or c3)


def jpeg_size(data: bytes) -> tuple[int, int]:
    """(width, height) from a JPEG's frame header, read without decoding (so a forged header cannot make us allocate)."""
    if len(data) < 4 or data[0] != 0xFF or data[1] != 0xD8:
        raise ProtocolError("jpeg", f"telemetry image is not a JPEG (starts with {data[:4].hex() or 'nothing'})")
    pos = 2
    while pos + 4 <= len(data):
        if data[pos] != 0xFF:
            raise ProtocolError("jpeg", f"telemetry image: a corrupt JPEG (no marker at byte {pos})")
        marker = data[pos + 1]
        if marker == 0xFF:  # fill byte
            pos += 1
            continue
        if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:  # markers without a length
            pos += 2
            continue
        length = int.from_bytes(data[pos + 2 : pos + 4], "big")
        if length < 2:
            break
        # SOF0-15 except DHT (C4), JPG (C8) and DAC (CC) carry precision, height, width
        if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
            if pos + 9 > len(data):
                break
            height = int.from_bytes(data[pos + 5 : pos + 7], "big")
            width = int.from_bytes(data[pos + 7 : pos + 9], "big")
            return width, height
        if marker == 0xDA:  # start of scan before any frame header
            break
        pos += 2 + length
    raise ProtocolError("jpeg", "telemetry image: a truncated or corrupt JPEG (no frame header)")


def decode_image(jpeg: bytes, width_px: int = IMAGE_WIDTH_PX, height_px: int = IMAGE_HEIGHT_PX) -> np.ndarray:
    """JPEG bytes -> (height, width, 3) uint8 RGB, refusing other sizes (models are trained on the simulator's 320x160)."""
    w, h = jpeg_size(jpeg)
    if (w, h) != (width_px, height_px):
        raise ProtocolError("image_size", f"telemetry image is {w}x{h}, expected {width_px}x{height_px} (the simulator's center camera)")
    if not jpeg.rstrip(b"\0").endswith(b"\xff\xd9"):  # libjpeg would fill the missing rows with gray and only warn
        raise ProtocolError("jpeg", f"telemetry image: a truncated JPEG (no end-of-image marker, {len(jpeg)} bytes)")
    bgr = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
    if bgr is None or bgr.shape[:2] != (height_px, width_px):
        raise ProtocolError("jpeg", f"telemetry image: a JPEG that does not decode ({len(jpeg)} bytes)")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def parse_steer(payload: object) -> SteerCommand:
    """The payload of a ``steer`` reply, as strictly as the simulator reads it: both fields are JSON strings
    holding numbers (``float.Parse`` on a string; a JSON number leaves the simulator's car silently unresponsive)."""
    if not isinstance(payload, dict):
        raise ProtocolError("steer", f"steer payload must be an object, got {_short(json.dumps(payload))}")
    values = []
    for name in ("steering_angle", "throttle"):
        if name not in payload:
            raise ProtocolError("steer", f"steer reply lacks {name!r}: {_short(json.dumps(payload))}")
        value = payload[name]
        if not isinstance(value, str):
            raise ProtocolError(
                "steer_numbers",
                f"steer reply field {name!r} is the JSON {type(value).__name__} {json.dumps(value)}, "
                f"but the Udacity simulator needs a JSON string (float.Parse on a string; with a number "
                f"its car silently stops responding): send str(value)",
            )
        number, _ = parse_number(name, value)
        values.append(number)
    return SteerCommand(*values)


# --- encoding ---------------------------------------------------------------------------------


def encode_open(sid: str, ping_interval_ms: int = 25000, ping_timeout_ms: int = 20000, max_payload: int = MAX_MESSAGE_BYTES) -> str:
    """The Engine.IO open packet ``0{...}`` (websocket only: no upgrades)."""
    return "0" + json.dumps(
        {"sid": sid, "upgrades": [], "pingInterval": ping_interval_ms, "pingTimeout": ping_timeout_ms, "maxPayload": max_payload},
        separators=(",", ":"),
    )


def encode_ping(data: str = "") -> str:
    return f"{EngineType.PING:d}{data}"


def encode_pong(data: str = "") -> str:
    return f"{EngineType.PONG:d}{data}"


def _prefix(socket: SocketType, namespace: str) -> str:
    return f"4{socket:d}" + ("" if namespace == "/" else namespace + ",")


def encode_connect(sid: str | None = None, namespace: str = "/") -> str:
    """``40`` (the old dialect's bare form) or ``40{"sid":...}`` (the answer a Socket.IO 5 client waits for)."""
    return _prefix(SocketType.CONNECT, namespace) + ("" if sid is None else json.dumps({"sid": sid}, separators=(",", ":")))


def encode_connect_error(message: str, namespace: str = "/") -> str:
    return _prefix(SocketType.CONNECT_ERROR, namespace) + json.dumps({"message": message}, separators=(",", ":"))


def encode_disconnect(namespace: str = "/") -> str:
    return _prefix(SocketType.DISCONNECT, namespace).rstrip(",")


def encode_event(name: str, *args: Any, namespace: str = "/") -> str:
    """``42["name",arg,...]``."""
    return _prefix(SocketType.EVENT, namespace) + json.dumps([name, *args], separators=(",", ":"), allow_nan=False)


def format_number(value: float, decimals: int = 6, decimal_comma: bool = False) -> str:
    """A float as the string field the simulator parses: fixed point (no exponent), '.' or the client's ','."""
    text = f"{float(value):.{decimals}f}"
    if text.startswith("-") and float(text) == 0.0:
        text = text[1:]
    return text.replace(".", ",") if decimal_comma else text


def encode_steer(steering: float, throttle: float, decimal_comma: bool = False) -> str:
    """``42["steer",{"steering_angle":"<str>","throttle":"<str>"}]`` — strings, as the simulator needs; steering clamped to [-1, 1]."""
    if not (math.isfinite(steering) and math.isfinite(throttle)):
        raise ValueError(f"steer values must be finite, got steering {steering!r}, throttle {throttle!r}")
    steering = min(max(float(steering), -1.0), 1.0)
    return encode_event(
        "steer",
        {
            "steering_angle": format_number(steering, decimal_comma=decimal_comma),
            "throttle": format_number(throttle, decimal_comma=decimal_comma),
        },
    )


def encode_manual() -> str:
    """``42["manual",{}]``: nothing to steer (the answer to an empty or unusable telemetry)."""
    return encode_event("manual", {})


def encode_telemetry(steering_angle_deg: float, throttle: float, speed_mph: float, image_jpeg: bytes) -> str:
    """A telemetry frame exactly as the simulator sends it: strings in C#'s "N4" format, the JPEG in base64."""
    return encode_event(
        "telemetry",
        {
            "steering_angle": format_number(steering_angle_deg, 4),
            "throttle": format_number(throttle, 4),
            "speed": format_number(speed_mph, 4),
            "image": base64.b64encode(image_jpeg).decode("ascii"),
        },
    )


def encode_image(rgb: np.ndarray, quality: int = 75) -> bytes:
    """RGB (H, W, 3) uint8 -> JPEG bytes (75 is Unity's ``EncodeToJPG`` default quality)."""
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise ValueError(f"JPEG encoding of a {rgb.shape} frame failed")
    return buf.tobytes()
