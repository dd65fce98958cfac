"""``drivelab connect``: the embedded simulator as a Unity-dialect client, against ``drivelab serve`` and against
drive.py-style scripts (well- and ill-behaved ones) over real loopback sockets."""

from __future__ import annotations

import asyncio
import base64
import json
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Awaitable, Callable

import numpy as np
import pytest
from websockets.asyncio.server import serve

from drivelab.bridge import protocol as p
from drivelab.bridge.client import RemoteError, RemotePilot
from drivelab.types import MPH_TO_MPS, Observation

OPEN = p.encode_open("script-sid")
CLOSED = "<the client closed the websocket>"


class ScriptServer:
    """A little drive.py-like server written for one test (``script(ws, received)``), on a free loopback port."""

    def __init__(self, script: Callable[[object, list], Awaitable[None]]) -> None:
        self.script, self.received, self.port = script, [], 0
        self._ready = threading.Event()
        self._thread = threading.Thread(target=lambda: asyncio.run(self._main()), daemon=True)

    async def _main(self) -> None:
        self._stop = asyncio.Event()
        self._loop = asyncio.get_running_loop()
        async with serve(lambda ws: self.script(ws, self.received), "127.0.0.1", 0, compression=None) as server:
            self.port = server.sockets[0].getsockname()[1]
            self._ready.set()
            await self._stop.wait()

    def __enter__(self) -> ScriptServer:
        self._thread.start()
        assert self._ready.wait(5)
        return self

    def __exit__(self, *exc: object) -> None:
        self._loop.call_soon_threadsafe(self._stop.set)
        self._thread.join(5)


def _obs(speed_mph: float = 7.0, value: int = 90) -> Observation:
    return Observation(frames={"center": np.full((160, 320, 3), value, np.uint8)}, speed_mps=speed_mph * MPH_TO_MPS, time_s=0.0)


async def drive_py_like(ws, received: list) -> None:
    """python-socketio 4 + drive.py: open, 40, the greeting steer at connect; then steering n/1000 for the n-th telemetry."""
    await ws.send(OPEN)
    await ws.send("40")
    await ws.send(p.encode_event("steer", {"steering_angle": "0", "throttle": "0"}))
    n = 0
    async for message in ws:
        received.append(message)
        if message == "2":
            await ws.send("3")
        elif message.startswith('42["telemetry"'):
            n += 1
            throttle = "-0.5" if n == 5 else "0.3"
            await ws.send(p.encode_event("steer", {"steering_angle": str(n / 1000), "throttle": throttle}))
    received.append(CLOSED)


def test_remote_pilot_speaks_the_unity_dialect_in_lock_step():
    with ScriptServer(drive_py_like) as srv:
        pilot = RemotePilot(port=srv.port, timeout_s=5)
        pilot.reset()
        try:
            controls = [pilot.act(_obs()) for _ in range(20)]
        finally:
            pilot.close()
        for _ in range(100):
            if CLOSED in srv.received:
                break
            time.sleep(0.05)
        received = srv.received[:-1]
    # one reply per frame, no lag: the greeting steer was taken as the initial command, not as frame 1's reply
    assert [round(c.steering, 6) for c in controls] == [round(k / 1000, 6) for k in range(1, 21)]
    assert controls[4].throttle == 0.0 and controls[4].brake == 0.5 and controls[3].throttle == pytest.approx(0.3)
    assert received[0] == "2"  # the simulator pings as soon as it is connected
    assert not any(m.startswith("40") for m in received)  # and never sends CONNECT
    frames = [m for m in received if m.startswith('42["telemetry"')]
    assert len(frames) == 20
    for k, message in enumerate(frames):
        name, payload = json.loads(message[2:])
        assert set(payload) == {"steering_angle", "throttle", "speed", "image"}
        assert all(isinstance(v, str) for v in payload.values())
        assert re.fullmatch(r"-?\d+\.\d{4}", payload["speed"]) and float(payload["speed"]) == pytest.approx(7.0, abs=1e-4)
        # the wheel angle in degrees: the command the car was given (k/1000 after frame k) times 25
        assert float(payload["steering_angle"]) == pytest.approx(25.0 * k / 1000, abs=1e-4)
        jpeg = base64.b64decode(payload["image"], validate=True)
        assert p.jpeg_size(jpeg) == (320, 160)
        assert abs(int(p.decode_image(jpeg).mean()) - 90) <= 2
    assert received[-2:] == ["41", "1"]  # leaves like the simulator: Socket.IO disconnect, Engine.IO close


async def numbers_server(ws, received: list) -> None:
    await ws.send(OPEN)
    async for message in ws:
        if message.startswith("42"):
            await ws.send('42["steer",{"steering_angle":0.1,"throttle":0.2}]')


async def silent_server(ws, received: list) -> None:
    """python-socketio 5: accepts the websocket, sends its open packet, then waits for a CONNECT that never comes."""
    await ws.send(OPEN)
    async for message in ws:
        received.append(message)


async def mute_server(ws, received: list) -> None:
    async for message in ws:
        received.append(message)


async def no_pong_server(ws, received: list) -> None:
    await ws.send(OPEN)
    async for message in ws:
        if message.startswith("42"):
            await ws.send(p.encode_steer(0.0, 0.1))


async def manual_server(ws, received: list) -> None:
    await ws.send(OPEN)
    first = True
    async for message in ws:
        if message == "2":
            await ws.send("3")
        elif message.startswith("42"):
            await ws.send(p.encode_steer(0.2, 0.4) if first else p.encode_manual())
            first = False


def test_a_server_that_answers_numbers_is_named_as_such():
    with ScriptServer(numbers_server) as srv, RemotePilot(port=srv.port, timeout_s=5) as pilot:
        pilot.reset()
        with pytest.raises(RemoteError, match="JSON float 0.1.*needs a JSON string"):
            pilot.act(_obs())


def test_a_server_that_never_answers_times_out_with_a_hint():
    with ScriptServer(silent_server) as srv, RemotePilot(port=srv.port, timeout_s=0.5) as pilot:
        pilot.reset()
        with pytest.raises(RemoteError, match=r"did not send a reply to telemetry frame 1 within 0.5 s.*CONNECT packet"):
            pilot.act(_obs())
    with ScriptServer(mute_server) as srv, RemotePilot(port=srv.port, timeout_s=0.5) as pilot:
        with pytest.raises(RemoteError, match="did not send the Engine.IO open packet"):
            pilot.reset()


def test_a_server_that_never_pongs_is_dropped_as_the_simulator_drops_it():
    with ScriptServer(no_pong_server) as srv, RemotePilot(port=srv.port, timeout_s=5, ping_timeout_s=0.2) as pilot:
        pilot.reset()
        with pytest.raises(RemoteError, match=r"did not answer the Engine.IO ping \(2\) with a pong \(3\) within 0.2 s"):
            for _ in range(2000):
                pilot.act(_obs())


def test_manual_keeps_the_last_command_and_endless_manual_is_an_error():
    with ScriptServer(manual_server) as srv, RemotePilot(port=srv.port, timeout_s=5, max_manual_in_row=5) as pilot:
        pilot.reset()
        first = pilot.act(_obs())
        assert (first.steering, first.throttle) == (pytest.approx(0.2), pytest.approx(0.4))
        for _ in range(4):
            c = pilot.act(_obs())
            assert (c.steering, c.throttle) == (pytest.approx(0.2), pytest.approx(0.4))
        with pytest.raises(RemoteError, match="'manual' to 5 telemetry frames in a row"):
            pilot.act(_obs())


def test_nothing_listening_is_a_clear_error():
    with socket.socket() as s:  # a port that was free a moment ago
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with pytest.raises(RemoteError, match=f"cannot connect to ws://127.0.0.1:{port}/socket.io/.*is drive.py or drivelab serve running"):
        RemotePilot(port=port, timeout_s=2).reset()


def test_connect_against_serve_completes_a_lap(model_dir, tmp_path, capsys):
    """The two commands end to end: ``drivelab serve`` in its own process, ``drivelab connect`` on a 20 m circle (one lap, ~35 s)."""
    from drivelab.cli import main

    serve_proc = subprocess.Popen(
        [sys.executable, "-m", "drivelab", "serve", str(model_dir), "--port", "0"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        first = serve_proc.stdout.readline()
        m = re.search(r"on ws://127\.0\.0\.1:(\d+)/socket\.io/\?EIO=4&transport=websocket", first)
        assert m, (first, serve_proc.stderr.read() if serve_proc.poll() is not None else "")
        out_json = tmp_path / "eval.json"
        code = main(["connect", "--port", m.group(1), "--track", "0", "--circle-radius", "20", "--json", str(out_json), "--no-scenery"])
        printed = capsys.readouterr().out
    finally:
        serve_proc.send_signal(signal.SIGINT)
        try:
            rest, err = serve_proc.communicate(timeout=20)
        except subprocess.TimeoutExpired:
            serve_proc.kill()
            rest, err = serve_proc.communicate()
    assert code == 0, printed
    doc = json.loads(out_json.read_text())
    track = doc["pilots"][0]["per_track"][0]
    assert track["laps_completed"] == 1 and track["elapsed_s"] > 25  # a whole lap of the ~120 m circle at 9 mph
    assert 7.0 < track["mean_speed_mph"] < 10.0  # serve's PI speed control held the set speed through the socket
    assert doc["intervention_offset_m"] == 1.0 and doc["penalty_s"] == 6.0  # the evaluator's rule
    assert "autonomy %" in printed and "RMSE m" in printed  # the evaluator's table
    frames = int(re.search(r"protocol: (\d+) telemetry frames, (\d+) steer and 0 manual", printed).group(1))
    assert frames == track["steps"]  # every simulated step went over the socket
    assert re.search(rf"1 connections, {frames} frames \({frames} steer, 0 manual\)", rest), rest + err
    assert re.search(r"frames/s +speed +[\d.]+ mph +steering [-+][\d.]+ .*latency median", rest)  # the console line per second


def test_serve_refuses_pilots_that_need_ground_truth(capsys):
    from drivelab.cli import main

    assert main(["serve", "expert", "--port", "0"]) == 2
    err = capsys.readouterr().err
    assert "drives from the simulator's ground truth" in err and "serve a model folder" in err


def test_connect_films_the_drive(server, tmp_path, capsys):
    import av

    from drivelab.cli import main

    video = tmp_path / "drive.mp4"
    assert main(["connect", "--port", str(server.port), "--track", "3", "--max-seconds", "1", "--video", str(video), "--no-scenery"]) == 0
    assert f"wrote {video}" in capsys.readouterr().out
    with av.open(str(video)) as f:
        assert sum(1 for _ in f.decode(video=0)) == 30  # one dashboard frame per simulated step at 30 fps
    assert server.stats.steers == 30
