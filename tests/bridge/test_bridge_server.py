"""``drivelab serve`` over real loopback sockets: the Unity simulator's exact dialect (raw websocket frames), a current
Socket.IO client, every kind of malformed input, abrupt disconnects, recording."""

from __future__ import annotations

import base64
import csv
import json
import logging
import os
import queue
import socket
import time

import cv2
import numpy as np
import pytest
from websockets.exceptions import ConnectionClosed, InvalidStatus
from websockets.sync.client import connect

from drivelab.bridge import protocol as p
from drivelab.bridge.server import BridgeServer
from drivelab.types import MPH_TO_MPS, Observation

SPEED_MPH = 5.0


def unity(port: int, path: str = "/socket.io/?EIO=4&transport=websocket"):
    """A websocket opened the way the simulator opens it: plain websocket, no compression, no Socket.IO library."""
    return connect(f"ws://127.0.0.1:{port}{path}", compression=None, proxy=None, open_timeout=5)


def telemetry(jpeg: bytes, speed_mph: float = SPEED_MPH, angle_deg: float = 0.0) -> str:
    return p.encode_telemetry(angle_deg, 0.0, speed_mph, jpeg)


def steer_of(message: str) -> tuple[float, float]:
    """The reply must be ``42["steer",{...}]`` whose two values are JSON strings that parse as floats."""
    assert isinstance(message, str) and message.startswith('42["steer",'), message[:80]
    name, payload = json.loads(message[2:])
    assert set(payload) == {"steering_angle", "throttle"}
    assert all(isinstance(v, str) for v in payload.values()), payload
    steering, throttle = float(payload["steering_angle"]), float(payload["throttle"])
    assert -1.0 <= steering <= 1.0
    return steering, throttle


def opened(ws) -> dict:
    first = ws.recv(timeout=5)
    assert first.startswith("0{"), first
    info = json.loads(first[1:])
    assert info["sid"] and info["pingInterval"] > 0 and info["pingTimeout"] > 0
    return info


def pi_throttle(frame: int) -> float:
    """drive.py's PI controller at a constant speed: frame 1, 2, ... (integral summed per frame), clipped to 1."""
    error = 9.0 - SPEED_MPH
    return min(0.1 * error + 0.002 * error * frame, 1.0)


def test_unity_dialect_lock_step_over_120_frames(server, jpegs, model_dir):
    from drivelab.driving import PilotOptions, pilot_spec

    local = pilot_spec(str(model_dir), PilotOptions()).build()  # the same model, to check what the server computed
    replies = []
    with unity(server.port) as ws:
        opened(ws)
        ws.send("2")  # the simulator's ping thread pings at once; no CONNECT packet ever
        assert ws.recv(timeout=5) == "3"
        ws.send(telemetry(jpegs[0]))  # its "open" handler fires twice: two frames in flight at the start
        ws.send(telemetry(jpegs[1]))
        replies += [ws.recv(timeout=5), ws.recv(timeout=5)]
        for i in range(2, 120):
            ws.send(telemetry(jpegs[i % len(jpegs)]))
            replies.append(ws.recv(timeout=5))
        with pytest.raises(TimeoutError):  # strict lock-step: nothing nobody asked for
            ws.recv(timeout=0.3)
    steerings = []
    for i, reply in enumerate(replies):
        steering, throttle = steer_of(reply)
        bgr = cv2.imdecode(np.frombuffer(jpegs[i % len(jpegs)], np.uint8), cv2.IMREAD_COLOR)  # decoded independently of the server
        rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        expected = local.act(Observation(frames={"center": rgb}, speed_mps=SPEED_MPH * MPH_TO_MPS, time_s=0.0)).steering
        assert steering == pytest.approx(expected, abs=1e-6), f"frame {i}"
        assert throttle == pytest.approx(pi_throttle(i + 1), abs=1e-6), f"frame {i}"
        steerings.append(steering)
    assert len(set(steerings)) > 3  # different frames, different answers
    assert server.stats.frames == server.stats.steers == 120


def test_current_socketio5_client(model_pilot, jpegs):
    import socketio

    srv = BridgeServer(model_pilot, port=0, ping_interval_s=0.2, ping_timeout_s=3.0).start()
    got: queue.Queue = queue.Queue()
    sio = socketio.Client(reconnection=False)
    sio.on("steer", lambda data: got.put(("steer", data)))
    sio.on("manual", lambda data: got.put(("manual", data)))
    try:
        sio.connect(f"http://127.0.0.1:{srv.port}", transports=["websocket"], wait_timeout=5)
        assert sio.connected and sio.get_sid() is not None  # our 40{"sid":...} answered its CONNECT
        for i in range(100):
            sio.emit(
                "telemetry",
                {
                    "steering_angle": "0.0000",
                    "throttle": "0.0000",
                    "speed": "5.0000",
                    "image": base64.b64encode(jpegs[i % len(jpegs)]).decode(),
                },
            )
            name, data = got.get(timeout=5)
            assert name == "steer" and all(isinstance(v, str) for v in data.values())
            assert -1.0 <= float(data["steering_angle"]) <= 1.0 and float(data["throttle"]) == pytest.approx(pi_throttle(i + 1), abs=1e-6)
        deadline = time.monotonic() + 5.0
        while srv.stats.pongs < 2 and time.monotonic() < deadline:  # the server pings it every 0.2 s (Engine.IO 4)
            time.sleep(0.05)
        assert srv.stats.pongs >= 2 and sio.connected
        sio.emit("telemetry", {})
        assert got.get(timeout=5) == ("manual", {})
    finally:
        sio.disconnect()
        srv.stop()


# --- malformed input ------------------------------------------------------------------------


def _b64(data: bytes) -> str:
    return base64.b64encode(data).decode()


def _fields(**kw: object) -> dict:
    out = {"steering_angle": "0.0000", "throttle": "0.0000", "speed": "5.0000"}
    out.update(kw)
    return out


def _malformed_cases(jpeg: bytes, big_jpeg: bytes) -> list[tuple[str, str | bytes, bool, str, str]]:
    """(id, message, answered 'manual'?, problem kind, words in the log line)."""
    ev = p.encode_event
    return [
        ("invalid json", '42["telemetry",{"speed":', True, "json", "invalid JSON"),
        ("nan literal", '42["telemetry",{"speed":NaN}]', True, "json", "NaN is not valid JSON"),
        ("not an event list", '42{"telemetry":1}', True, "event", 'not ["name"'),
        ("missing fields", ev("telemetry", {"speed": "1.0"}), True, "missing_field", "lacks steering_angle, throttle, image"),
        ("non-numeric string", ev("telemetry", _fields(speed="fast", image=_b64(jpeg))), True, "number", "'speed' is not a number"),
        ("nan string", ev("telemetry", _fields(steering_angle="NaN", image=_b64(jpeg))), True, "number", "not a number: 'NaN'"),
        ("infinity", ev("telemetry", _fields(throttle="1e999", image=_b64(jpeg))), True, "number", "not finite"),
        ("invalid base64", ev("telemetry", _fields(image="@@@@")), True, "base64", "not valid base64"),
        ("not a jpeg", ev("telemetry", _fields(image=_b64(b"GIF89a...."))), True, "jpeg", "not a JPEG"),
        ("truncated jpeg", ev("telemetry", _fields(image=_b64(jpeg[:1500]))), True, "jpeg", "truncated"),
        ("wrong size", ev("telemetry", _fields(image=_b64(big_jpeg))), True, "image_size", "640x320, expected 320x160"),
        ("unknown event", ev("hello", {"x": 1}), False, "unknown_event", "unknown event 'hello'"),
        ("binary frame", b"\x04\x00\x01", False, "binary", "binary websocket message"),
        ("empty message", "", False, "empty", "empty websocket message"),
        ("unknown packet type", "9hello", False, "engine_type", "unknown Engine.IO packet type '9'"),
        ("other namespace", '42/chat,["telemetry",{}]', False, "namespace", "namespace '/chat'"),
        ("ack packet", '43["x"]', False, "socket_type", "type ACK"),
        ("open from a client", "0{}", False, "unexpected", "open packet"),
    ]


CASE_IDS = [c[0] for c in _malformed_cases(b"", b"")]


@pytest.mark.parametrize("case", CASE_IDS)
def test_malformed_input_is_logged_once_and_the_connection_goes_on(case, server, jpegs, bridge_log):
    big = p.encode_image(np.zeros((320, 640, 3), np.uint8))
    _, message, manual, kind, words = next(c for c in _malformed_cases(jpegs[0], big) if c[0] == case)
    with unity(server.port) as ws:
        opened(ws)
        for _ in range(3):
            ws.send(message)
        ws.send(telemetry(jpegs[0]))
        if manual:
            for _ in range(3):
                assert ws.recv(timeout=5) == '42["manual",{}]'
        steer_of(ws.recv(timeout=5))  # in order: an ignored message got no reply, and the next frame is served
    assert server.stats.problems[kind] == 3
    lines = [r.getMessage() for r in bridge_log.records if r.levelno == logging.WARNING and r.name == "drivelab.bridge"]
    assert len(lines) == 1, lines  # once per connection, not three times
    assert words in lines[0] and "\n" not in lines[0]


def test_empty_telemetry_is_answered_manual_without_complaint(server, jpegs, bridge_log):
    with unity(server.port) as ws:
        opened(ws)
        ws.send('42["telemetry",{}]')  # drive.py's manual mode: someone holds W or S
        assert ws.recv(timeout=5) == '42["manual",{}]'
        ws.send('42["telemetry",null]')  # what the simulator's empty JSONObject prints
        assert ws.recv(timeout=5) == '42["manual",{}]'
        ws.send(telemetry(jpegs[0]))
        steer_of(ws.recv(timeout=5))
    assert not [r for r in bridge_log.records if r.levelno >= logging.WARNING]


def test_a_message_over_8_mib_closes_that_connection_and_the_next_client_is_served(server, jpegs, bridge_log):
    with unity(server.port) as ws:
        opened(ws)
        payload = p.encode_event("telemetry", _fields(image="A" * (8 * 1024 * 1024)))
        try:
            ws.send(payload)
        except ConnectionClosed:
            pass
        with pytest.raises(ConnectionClosed) as e:
            ws.recv(timeout=5)
        assert e.value.rcvd is not None and e.value.rcvd.code == 1009  # "message too big"
    with unity(server.port) as ws:
        opened(ws)
        ws.send(telemetry(jpegs[0]))
        steer_of(ws.recv(timeout=5))
    deadline = time.monotonic() + 10
    while not server.stats.problems["too_big"] and time.monotonic() < deadline:  # the first session ends on the server's own time
        time.sleep(0.05)
    assert any("over the 8388608-byte limit" in r.getMessage() for r in bridge_log.records)


def _raw_websocket(port: int) -> socket.socket:
    """A websocket handshake by hand, to be able to stop in the middle of a frame."""
    s = socket.create_connection(("127.0.0.1", port), timeout=5)
    key = base64.b64encode(os.urandom(16)).decode()
    s.sendall(
        (
            f"GET /socket.io/?EIO=4&transport=websocket HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\n"
            f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n"
        ).encode()
    )
    head = b""
    while b"\r\n\r\n" not in head:
        chunk = s.recv(4096)
        assert chunk, "server closed during the handshake"
        head += chunk
    assert head.startswith(b"HTTP/1.1 101"), head
    return s


def test_client_gone_mid_frame_and_many_connect_disconnect_cycles(server, jpegs, bridge_log):
    # a frame header announcing 100 kB, 1 kB of it, then the TCP connection drops
    s = _raw_websocket(server.port)
    s.sendall(bytes([0x81, 0x80 | 127]) + (100_000).to_bytes(8, "big") + b"\x01\x02\x03\x04" + b"x" * 1000)
    s.close()
    for i in range(40):
        if i % 2:
            ws = unity(server.port).__enter__()
            opened(ws)
            ws.send(telemetry(jpegs[i % len(jpegs)]))
            ws.socket.close()  # gone without a close frame, maybe before the reply
        else:
            with unity(server.port) as ws:
                opened(ws)
                ws.send(telemetry(jpegs[i % len(jpegs)]))
                steer_of(ws.recv(timeout=5))
    with unity(server.port) as ws:
        opened(ws)
        ws.send(telemetry(jpegs[0]))
        steer_of(ws.recv(timeout=5))
    assert server.stats.connections == 42
    assert not [r for r in bridge_log.records if r.levelno >= logging.ERROR], "an abrupt client is not a server error"


@pytest.mark.parametrize(
    "path, status",
    [
        ("/drive", 404),
        ("/socket.io/?EIO=5&transport=websocket", 400),
        ("/socket.io/?EIO=4&transport=polling", 400),
    ],
)
def test_wrong_endpoints_are_refused_with_http_errors(server, path, status):
    with pytest.raises(InvalidStatus) as e:
        unity(server.port, path)
    assert e.value.response.status_code == status


@pytest.mark.parametrize("goodbye", ["41", "1"])
def test_socketio_disconnect_or_engineio_close_ends_the_session_cleanly(server, goodbye):
    with unity(server.port) as ws:
        opened(ws)
        ws.send(goodbye)
        with pytest.raises(ConnectionClosed) as e:
            ws.recv(timeout=5)
        assert e.value.rcvd is not None and e.value.rcvd.code == 1000


def test_connect_to_another_namespace_gets_a_connect_error(server):
    with unity(server.port) as ws:
        opened(ws)
        ws.send("40/admin,")
        reply = ws.recv(timeout=5)
        assert reply.startswith('44/admin,{"message":')


def test_socketio5_client_that_stops_ponging_is_closed(model_pilot, bridge_log):
    with BridgeServer(model_pilot, port=0, ping_interval_s=0.1, ping_timeout_s=0.3) as srv, unity(srv.port) as ws:
        opened(ws)
        ws.send("40")
        assert json.loads(ws.recv(timeout=5)[2:])["sid"]
        assert ws.recv(timeout=5) == "2"  # Engine.IO 4: the server pings
        with pytest.raises(ConnectionClosed):
            ws.recv(timeout=5)
    assert any("no pong within 0.3 s" in r.getMessage() for r in bridge_log.records)


def test_pilot_errors_are_logged_once_and_answered_manual(jpegs, bridge_log):
    from drivelab.driving import ExpertPilot

    # the expert needs the simulator's ground truth, which no socket carries: a real failure of a real pilot
    with BridgeServer(ExpertPilot(), port=0) as srv, unity(srv.port) as ws:
        opened(ws)
        for _ in range(3):
            ws.send(telemetry(jpegs[0]))
            assert ws.recv(timeout=5) == '42["manual",{}]'
    errors = [r.getMessage() for r in bridge_log.records if r.levelno == logging.ERROR]
    assert len(errors) == 1 and "ground truth" in errors[0]


def test_decimal_comma_clients_get_decimal_comma_replies(server, jpegs):
    with unity(server.port) as ws:
        opened(ws)
        ws.send(p.encode_event("telemetry", _fields(speed="5,0000", image=_b64(jpegs[0]))))
        name, payload = json.loads(ws.recv(timeout=5)[2:])
        assert name == "steer" and "," in payload["throttle"] and "." not in payload["throttle"]
        assert float(payload["throttle"].replace(",", ".")) == pytest.approx(pi_throttle(1), abs=1e-6)


def test_speed_limit_control(model_pilot, jpegs):
    with BridgeServer(model_pilot, port=0, speed_control="limit") as srv, unity(srv.port) as ws:
        opened(ws)
        for speed in (20.0, 26.0, 12.0):
            ws.send(telemetry(jpegs[0], speed_mph=speed))
            steering, throttle = steer_of(ws.recv(timeout=5))
            limit = 25.0 if speed == 20.0 else 10.0
            assert throttle == pytest.approx(max(1.0 - steering**2 - (speed / limit) ** 2, -1.0), abs=1e-5)


def test_status_line_and_recording(model_pilot, jpegs, tmp_path):
    from drivelab.data.reader import read_logs

    lines: list[str] = []
    sent, replies = [], []
    with BridgeServer(model_pilot, port=0, record_dir=str(tmp_path / "rec"), status=lines.append, status_interval_s=0.05) as srv:
        with unity(srv.port) as ws:
            opened(ws)
            for i in range(30):
                jpeg = jpegs[i % len(jpegs)]
                ws.send(telemetry(jpeg, speed_mph=4.0 + i * 0.1))
                replies.append(steer_of(ws.recv(timeout=5)))
                sent.append(jpeg)
                if i in (10, 20):
                    time.sleep(0.06)
    assert lines and all("frames/s" in x and "mph" in x and "steering" in x and "latency" in x for x in lines)
    rows = list(csv.reader(open(tmp_path / "rec" / "driving_log.csv", newline="")))
    assert len(rows) == 30 and all(len(r) == 7 for r in rows)
    for i, row in enumerate(rows):
        assert os.path.isabs(row[0]) and row[0].endswith(".jpg") and os.path.basename(row[0]).startswith("center_")
        assert row[1] == row[2] == ""
        with open(row[0], "rb") as f:
            assert f.read() == sent[i]  # the simulator's own JPEG, not re-encoded
        steering, throttle = replies[i]
        assert float(row[3]) == pytest.approx(steering, abs=1e-6)
        assert float(row[4]) == pytest.approx(max(throttle, 0.0), abs=1e-6)
        assert float(row[5]) == pytest.approx(max(-throttle, 0.0), abs=1e-6)
        assert float(row[6]) == pytest.approx(4.0 + i * 0.1, abs=1e-4)
    assert len({r[0] for r in rows}) == 30  # unique image names even at hundreds of frames per second
    log = read_logs([tmp_path / "rec"], strict=True)  # the project's own reader takes it
    assert len(log) == 30
