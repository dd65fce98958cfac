"""The Udacity simulator's wire dialect as pure functions: exact packets, telemetry validation, steer encoding; fuzzed with hypothesis."""

from __future__ import annotations

import base64
import json
import math

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from drivelab._net import is_loopback
from drivelab.bridge import protocol as p
from drivelab.driving.speed import PIController, SpeedLimitController
from drivelab.types import Controls

# deterministic (the same examples every run) and nothing written to the work tree
FUZZ = settings(max_examples=300, deadline=None, derandomize=True, database=None, suppress_health_check=[HealthCheck.too_slow])


def _telemetry(image_b64: str, **fields: object) -> dict:
    base = {"steering_angle": "-0.0000", "throttle": "0.0000", "speed": "0.0000", "image": image_b64}
    base.update(fields)
    return base


def _jpeg(width: int = 320, height: int = 160) -> bytes:
    rng = np.random.default_rng(0)
    return p.encode_image(rng.integers(0, 255, (height, width, 3), dtype=np.uint8))


# --- exact packets ----------------------------------------------------------------------------


def test_engine_and_socket_packets_of_both_dialects():
    assert p.decode_packet("2") == p.Packet(p.EngineType.PING, data="")
    assert p.decode_packet("2probe").data == "probe"
    assert p.decode_packet("3").engine == p.EngineType.PONG
    assert p.decode_packet("1").engine == p.EngineType.CLOSE
    connect = p.decode_packet("40")  # python-socketio 5's CONNECT
    assert (connect.socket, connect.namespace, connect.data) == (p.SocketType.CONNECT, "/", None)
    assert p.decode_packet('40{"token":"x"}').data == {"token": "x"}
    admin = p.decode_packet('40/admin,{"a":1}')
    assert (admin.namespace, admin.data) == ("/admin", {"a": 1})
    assert p.decode_packet("41/admin").namespace == "/admin"
    ack = p.decode_packet('4217["steer",{}]')
    assert ack.ack_id == 17 and p.event_of(ack) == ("steer", [{}])
    ev = p.decode_packet('42["telemetry",{"speed":"1.0"}]')
    assert ev.is_event and p.event_of(ev) == ("telemetry", [{"speed": "1.0"}])


def test_encoders_write_the_exact_text_the_simulator_and_socketio5_expect():
    assert p.encode_steer(-0.25, 0.3) == '42["steer",{"steering_angle":"-0.250000","throttle":"0.300000"}]'
    assert p.encode_steer(3.0, -0.5) == '42["steer",{"steering_angle":"1.000000","throttle":"-0.500000"}]'  # clamped like the sim
    assert p.encode_manual() == '42["manual",{}]'
    assert p.encode_connect("abc") == '40{"sid":"abc"}'
    assert p.encode_connect_error("no", "/x") == '44/x,{"message":"no"}'
    assert p.encode_pong("probe") == "3probe"
    assert p.encode_disconnect() == "41"
    opened = p.decode_packet(p.encode_open("sid1", 25000, 20000))
    info = json.loads(opened.data)
    assert opened.engine == p.EngineType.OPEN and info["sid"] == "sid1" and info["pingInterval"] == 25000
    assert info["pingTimeout"] == 20000 and info["upgrades"] == []
    with pytest.raises(ValueError, match="finite"):
        p.encode_steer(float("nan"), 0.0)


def test_numbers_are_fixed_point_strings_without_exponent_or_negative_zero():
    assert p.format_number(2.707887e-06) == "0.000003"
    assert p.format_number(-1e-9) == "0.000000"
    assert p.format_number(0.15, decimal_comma=True) == "0,150000"
    assert p.format_number(-3.14159, 4) == "-3.1416"


def test_telemetry_as_the_simulator_sends_it():
    jpeg = _jpeg()
    tel = p.parse_telemetry(_telemetry(base64.b64encode(jpeg).decode(), steering_angle="-6.2500", throttle="0.1234", speed="8.9999"))
    assert tel == p.Telemetry(-6.25, 0.1234, 8.9999, jpeg, False)
    # C#'s default float format, whitespace, JSON numbers from a hand-written client
    tel = p.parse_telemetry(_telemetry(base64.b64encode(jpeg).decode(), steering_angle="2.707887E-06", speed=" 12 ", throttle=0.5))
    assert (tel.steering_angle_deg, tel.speed_mph, tel.throttle) == (2.707887e-06, 12.0, 0.5)
    # a comma-decimal locale: read, and remembered so that the reply uses commas too
    tel = p.parse_telemetry(_telemetry(base64.b64encode(jpeg).decode(), speed="9,5000"))
    assert tel.speed_mph == 9.5 and tel.decimal_comma
    # someone drives by hand: {} (drive.py's check) or null (what the simulator's empty JSONObject prints)
    assert p.parse_telemetry({}) is None and p.parse_telemetry(None) is None


def test_image_decoding_is_rgb_and_refuses_other_sizes_without_decoding_them():
    rgb = np.zeros((160, 320, 3), np.uint8)
    rgb[..., 0] = 200  # red
    out = p.decode_image(p.encode_image(rgb, 95))
    assert out.shape == (160, 320, 3) and out[..., 0].mean() > 190 and out[..., 2].mean() < 10
    with pytest.raises(p.ProtocolError, match="640x320, expected 320x160") as e:
        p.decode_image(_jpeg(640, 320))
    assert e.value.kind == "image_size"
    # a forged frame header claiming 65000x65000 pixels is refused from the header alone
    data = bytearray(_jpeg())
    i = data.find(b"\xff\xc0")
    data[i + 5 : i + 9] = (65000).to_bytes(2, "big") * 2
    assert p.jpeg_size(bytes(data)) == (65000, 65000)
    with pytest.raises(p.ProtocolError, match="65000x65000"):
        p.decode_image(bytes(data))


@pytest.mark.parametrize(
    "payload, kind, words",
    [
        ('42["telemetry",{', "json", "invalid JSON"),
        ('42["telemetry",{"speed":NaN}]', "json", "NaN is not valid JSON"),
        ("42" + "[" * 5000 + "]" * 5000, "json", "invalid JSON"),
        ("42[1" + "0" * 5000 + "]", "json", "invalid JSON"),
        ("9", "engine_type", "unknown Engine.IO packet type"),
        ("", "empty", "empty"),
        ("4x", "socket_type", "Socket.IO packet type"),
        ('451-["telemetry",{"_placeholder":true,"num":0}]', "binary", "binary"),
    ],
)
def test_malformed_packets_name_the_problem(payload, kind, words):
    with pytest.raises(p.ProtocolError, match=words) as e:
        p.decode_packet(payload)
    assert e.value.kind == kind


def test_binary_messages_are_refused():
    with pytest.raises(p.ProtocolError, match="binary websocket message") as e:
        p.decode_packet(b"\x00\x01")
    assert e.value.kind == "binary"


@pytest.mark.parametrize(
    "fields, kind, words",
    [
        ({"speed": "fast"}, "number", "'speed' is not a number: 'fast'"),
        ({"speed": "NaN"}, "number", "not a number"),
        ({"throttle": "inf"}, "number", "not a number"),
        ({"steering_angle": "1e999"}, "number", "not finite"),
        ({"speed": "1_000"}, "number", "not a number"),
        ({"speed": "0x10"}, "number", "not a number"),
        ({"speed": ""}, "number", "not a number"),
        ({"speed": True}, "field_type", "must be a string"),
        ({"speed": None}, "field_type", "must be a string"),
        ({"speed": [1]}, "field_type", "must be a string"),
        ({"steering_angle": "400"}, "range", "outside"),
        ({"speed": "-1e6"}, "range", "outside"),
        ({"image": "not base64!"}, "base64", "not valid base64"),
        ({"image": 12}, "field_type", "base64 string"),
    ],
)
def test_bad_telemetry_fields_name_the_field_and_value(fields, kind, words):
    payload = _telemetry(base64.b64encode(_jpeg()).decode(), **fields)
    with pytest.raises(p.ProtocolError, match=words) as e:
        p.parse_telemetry(payload)
    assert e.value.kind == kind


def test_missing_fields_and_non_objects():
    with pytest.raises(p.ProtocolError, match="lacks throttle, speed, image") as e:
        p.parse_telemetry({"steering_angle": "0"})
    assert e.value.kind == "missing_field"
    with pytest.raises(p.ProtocolError, match="must be an object"):
        p.parse_telemetry(["x"])


@pytest.mark.parametrize(
    "data, words",
    [
        (b"hello", "not a JPEG"),
        (b"", "not a JPEG"),
        (b"\xff\xd8\xff\xe0\x00\x10JFIF", "truncated or corrupt"),
        (b"\xff\xd8\x00\x00\x00\x00", "corrupt JPEG"),
    ],
)
def test_images_that_are_not_jpegs(data, words):
    with pytest.raises(p.ProtocolError, match=words) as e:
        p.decode_image(data)
    assert e.value.kind == "jpeg"


def test_a_truncated_jpeg_is_refused_not_filled_with_gray():
    data = _jpeg()
    with pytest.raises(p.ProtocolError, match="truncated JPEG"):
        p.decode_image(data[: len(data) // 2])


def test_steer_replies_must_hold_strings_as_the_simulator_parses_them():
    assert p.parse_steer({"steering_angle": "-0.1", "throttle": "0.2"}) == p.SteerCommand(-0.1, 0.2)
    with pytest.raises(p.ProtocolError, match="JSON float 0.1.*needs a JSON string") as e:
        p.parse_steer({"steering_angle": 0.1, "throttle": "0.2"})
    assert e.value.kind == "steer_numbers"
    with pytest.raises(p.ProtocolError, match="lacks 'throttle'"):
        p.parse_steer({"steering_angle": "0"})


def test_telemetry_encoding_is_the_simulators_n4_strings():
    jpeg = _jpeg()
    pkt = p.decode_packet(p.encode_telemetry(-6.25, 0.5, 9.123456, jpeg))
    name, (payload,) = p.event_of(pkt)
    assert name == "telemetry"
    assert payload == {"steering_angle": "-6.2500", "throttle": "0.5000", "speed": "9.1235", "image": base64.b64encode(jpeg).decode()}


def test_speed_controllers():
    pi = PIController(set_mph=9.0)
    none = Controls(0.0, 0.0)
    assert pi(5.0, 0.0, none) == pytest.approx(0.1 * 4 + 0.002 * 4)
    assert pi(5.0, 0.0, none) == pytest.approx(0.1 * 4 + 0.002 * 8)  # the integral sums per frame, as drive.py
    lim = SpeedLimitController()
    assert lim(20.0, 0.2, none) == pytest.approx(1 - 0.04 - (20 / 25) ** 2)
    assert lim(26.0, 0.0, none) == pytest.approx(1 - (26 / 10) ** 2)  # above 25 mph: the limit drops to 10
    assert lim(12.0, 0.0, none) == pytest.approx(1 - (12 / 10) ** 2)  # still above the (now 10 mph) limit
    assert lim(9.0, 0.0, none) == pytest.approx(1 - (9 / 25) ** 2)  # back under it: 25 again


def test_loopback_detection_for_the_bind_warning():
    assert all(is_loopback(h) for h in ("127.0.0.1", "127.3.2.1", "::1", "localhost"))
    assert not any(is_loopback(h) for h in ("0.0.0.0", "192.168.1.5", "::", "example.org"))


# --- fuzzing ----------------------------------------------------------------------------------

json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False) | st.text(max_size=20),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=10), inner, max_size=4),
    max_leaves=20,
)


@FUZZ
@given(st.text(max_size=200))
def test_fuzz_any_text_decodes_or_raises_protocol_error(text):
    try:
        pkt = p.decode_packet(text)
    except p.ProtocolError as e:
        assert e.kind and str(e)
        return
    assert isinstance(pkt.engine, p.EngineType)


@FUZZ
@given(st.sampled_from(["4", "42", "40", "42/x,", "421", "2", "3", "43"]), json_values)
def test_fuzz_packets_with_any_json_payload(prefix, value):
    text = prefix + json.dumps(value)
    try:
        pkt = p.decode_packet(text)
        if pkt.is_event:
            name, args = p.event_of(pkt)
            p.parse_telemetry(args[0] if args else None)
    except p.ProtocolError:
        pass


telemetry_fields = st.one_of(
    st.text(max_size=12),
    st.floats(),
    st.integers(),
    st.none(),
    st.booleans(),
    st.sampled_from(["NaN", "-inf", "Infinity", "1e400", "0,5", "1.5E-07", " 3 ", "+.5", "-0.0000"]),
)


@FUZZ
@given(st.dictionaries(st.sampled_from(list(p.TELEMETRY_FIELDS) + ["extra"]), telemetry_fields, max_size=5))
def test_fuzz_telemetry_fields_parse_to_finite_values_or_raise(payload):
    if "image" in payload:
        payload["image"] = base64.b64encode(b"\xff\xd8").decode() if payload["image"] is None else payload["image"]
    try:
        tel = p.parse_telemetry(payload)
    except p.ProtocolError as e:
        assert e.kind in ("missing_field", "field_type", "number", "range", "base64", "telemetry")
        return
    if tel is not None:
        assert all(math.isfinite(v) for v in (tel.steering_angle_deg, tel.throttle, tel.speed_mph))


@FUZZ
@given(st.binary(max_size=600))
def test_fuzz_any_bytes_as_an_image(data):
    try:
        img = p.decode_image(b"\xff\xd8" + data)
    except p.ProtocolError as e:
        assert e.kind in ("jpeg", "image_size")
        return
    assert img.shape == (160, 320, 3)


@settings(FUZZ, max_examples=60)
@given(st.integers(0, 40_000), st.binary(min_size=1, max_size=64))
def test_fuzz_corrupted_real_jpegs_never_crash_the_decoder(pos, junk):
    data = bytearray(_jpeg())
    pos = pos % len(data)
    data[pos : pos + len(junk)] = junk
    try:
        img = p.decode_image(bytes(data))
    except p.ProtocolError:
        return
    assert img.shape == (160, 320, 3) and img.dtype == np.uint8


@FUZZ
@given(
    st.floats(allow_nan=False, allow_infinity=False, min_value=-1e6, max_value=1e6),
    st.floats(allow_nan=False, allow_infinity=False, min_value=-1e6, max_value=1e6),
    st.booleans(),
)
def test_fuzz_steer_round_trip(steering, throttle, comma):
    name, (payload,) = p.event_of(p.decode_packet(p.encode_steer(steering, throttle, comma)))
    assert name == "steer" and all(isinstance(v, str) for v in payload.values())
    if comma:
        payload = {k: v.replace(",", ".") for k, v in payload.items()}
    cmd = p.parse_steer(payload)
    assert cmd.steering == pytest.approx(min(max(steering, -1.0), 1.0), abs=5e-7)
    assert cmd.throttle == pytest.approx(throttle, abs=5e-7)


@FUZZ
@given(st.floats(-25, 25), st.floats(0, 1), st.floats(0, 30))
def test_fuzz_telemetry_round_trip(angle, throttle, speed):
    jpeg = b"\xff\xd8\xff\xd9"
    name, (payload,) = p.event_of(p.decode_packet(p.encode_telemetry(angle, throttle, speed, jpeg)))
    tel = p.parse_telemetry(payload)
    assert tel.image_jpeg == jpeg
    assert (tel.steering_angle_deg, tel.throttle, tel.speed_mph) == pytest.approx((angle, throttle, speed), abs=5e-5)


def test_cv2_and_header_agree_on_real_frames(jpegs):
    for data in jpegs[:3]:
        w, h = p.jpeg_size(data)
        img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
        assert (h, w) == img.shape[:2] == (160, 320)
