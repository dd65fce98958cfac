"""The cockpit's server over real sockets: the page, the roles of several tabs, bad input, real time, and a kill while recording."""

from __future__ import annotations

import json
import logging
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request

import pytest
from websockets.exceptions import InvalidStatus
from websockets.sync.client import ClientConnection, connect

from drivelab.cockpit.protocol import decode_frame
from drivelab.data.reader import read_logs


def ws_url(server) -> str:
    return f"ws://127.0.0.1:{server.port}/ws"


def next_text(ws: ClientConnection, kind: str) -> dict:
    while True:
        m = ws.recv(timeout=10)
        if isinstance(m, str) and json.loads(m)["type"] == kind:
            return json.loads(m)


def next_frame(ws: ClientConnection) -> tuple[dict, dict[str, bytes]]:
    while True:
        m = ws.recv(timeout=10)
        if isinstance(m, bytes):
            ws.send('{"type": "drawn"}')  # as the page does: the next frame comes once this one is drawn
            return decode_frame(m)


def latest_frame(ws: ClientConnection, seconds: float) -> dict:
    """The telemetry of the last frame that comes within ``seconds``."""
    end, header = time.monotonic() + seconds, None
    while time.monotonic() < end or header is None:
        header, _ = next_frame(ws)
    return header["telemetry"]


def send(ws: ClientConnection, **msg) -> None:
    ws.send(json.dumps(msg))


def test_the_page_and_its_files_are_served_and_nothing_else(server):
    for path, kind in (("", "text/html"), ("cockpit.js", "text/javascript"), ("cockpit.css", "text/css")):
        with urllib.request.urlopen(server.url + path, timeout=5) as r:
            assert r.status == 200 and r.headers["Content-Type"].startswith(kind) and r.read()
    for path in ("session.py", "static/cockpit.js", "..%2Fserver.py"):
        with pytest.raises(urllib.error.HTTPError) as e:
            urllib.request.urlopen(server.url + path, timeout=5)
        e.value.close()
        assert e.value.code == 404
    assert server.host == "127.0.0.1"


def test_a_websocket_opened_by_another_sites_page_is_refused(server):
    with pytest.raises(InvalidStatus) as e:
        connect(ws_url(server), origin="http://example.org")
    assert e.value.response.status_code == 403
    with connect(ws_url(server), origin=f"http://127.0.0.1:{server.port}") as ws:  # the cockpit's own page
        assert next_text(ws, "hello")["role"] == "driver"
    # a site whose name was rebound to 127.0.0.1 asks for its own name: refused, page and websocket alike
    rebound = urllib.request.Request(server.url, headers={"Host": f"attacker.example:{server.port}"})
    with pytest.raises(urllib.error.HTTPError) as e:
        urllib.request.urlopen(rebound, timeout=5)
    e.value.close()
    assert e.value.code == 403
    handshake = (
        f"GET /ws HTTP/1.1\r\nHost: attacker.example:{server.port}\r\nOrigin: http://attacker.example:{server.port}\r\n"
        "Upgrade: websocket\r\nConnection: Upgrade\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n\r\n"
    )
    with socket.create_connection(("127.0.0.1", server.port), timeout=5) as sock:
        sock.sendall(handshake.encode())
        assert sock.recv(100).startswith(b"HTTP/1.1 403")


def test_one_tab_drives_the_others_watch_and_the_next_drives_when_it_goes(server):
    # a reads everything it is sent (like a browser tab), so that closing it is quick
    with connect(ws_url(server), max_queue=None) as a, connect(ws_url(server)) as b:
        assert next_text(a, "hello")["role"] == "driver"
        assert next_text(b, "hello")["role"] == "watcher"
        send(b, type="view", cameras=["left", "center"])  # a watcher chooses what it shows
        send(b, type="input", seq=1, throttle=1.0)  # but does not drive
        t = latest_frame(b, 1.0)
        assert t["speed_mph"] == 0.0 and t["ack"] == 0
        _, images = next_frame(b)
        assert set(images) == {"left", "center"}
        a.close()
        assert next_text(b, "hello")["role"] == "driver"
        send(b, type="input", seq=2, throttle=1.0)
        t = latest_frame(b, 1.0)
        assert t["speed_mph"] > 2 and t["ack"] == 2  # the new driver's inputs count from its own first
    assert server.stats.problems["watcher"] == 1


def test_a_driving_tab_that_goes_lets_go_and_with_nobody_there_the_clock_stands(server):
    with connect(ws_url(server), max_queue=None) as a:
        next_text(a, "hello")
        send(a, type="input", seq=1, throttle=1.0, steer_keys=-1)
        assert latest_frame(a, 1.0)["speed_mph"] > 2
    deadline = time.monotonic() + 5
    while server.session.manual.input.throttle and time.monotonic() < deadline:
        time.sleep(0.05)
    assert server.session.manual.input.throttle == 0 and server.session.manual.input.steer_keys == 0  # hands off
    time.sleep(0.2)
    stood = server.session.loop.gt.time_s
    time.sleep(0.5)
    assert server.session.loop.gt.time_s == stood  # nobody connected: no step


def test_the_recording_of_a_driving_tab_that_goes_is_complete(server, tmp_path):
    with connect(ws_url(server), max_queue=None) as ws:
        next_text(ws, "hello")
        send(ws, type="record", on=True)
        send(ws, type="input", seq=1, throttle=1.0)
        while latest_frame(ws, 0.1)["recorded_frames"] < 15:
            pass
    deadline = time.monotonic() + 5
    while server.session.recording is not None and time.monotonic() < deadline:
        time.sleep(0.05)
    assert server.session.recording is None  # the tab went: its recording was finished
    log = read_logs([tmp_path / "rec"], strict=True)
    assert len(log) >= 15 and len(log) == len(log.ground_truth["track"])


def test_malformed_messages_are_logged_once_per_kind_and_the_server_goes_on(server, caplog):
    with caplog.at_level(logging.WARNING, logger="drivelab.cockpit"), connect(ws_url(server)) as ws:
        next_text(ws, "hello")
        huge = '{"type": "input", "throttle": 1' + "0" * 400 + "}"  # a JSON int of any size: refused, not a crash
        for bad in ("{", "{", '{"type": "warp"}', '{"type": "input", "throttle": "full"}', "[]", huge):
            ws.send(bad)
        ws.send(b"\x00" * 10)
        send(ws, type="world", track=3, scenario="moon")  # well formed, but no such scenario: a notice on the page
        assert "moon" in next_text(ws, "notice")["message"]
        send(ws, type="input", seq=5, throttle=1.0)
        t = latest_frame(ws, 1.0)
        assert t["speed_mph"] > 2 and t["ack"] == 5
    assert server.stats.problems == {"bad_json": 2, "unknown_type": 1, "bad_field": 2, "no_type": 1, "binary": 1}
    assert sum("not JSON" in r.getMessage() for r in caplog.records) == 1  # once per kind and connection


def test_the_simulation_runs_in_real_time_whatever_the_viewer_reads(server):
    with connect(ws_url(server)) as ws:
        first = next_frame(ws)[0]["telemetry"]["t"]
        start = time.monotonic()
        time.sleep(1.5)  # read nothing meanwhile: the server drops frames instead of queueing them
        last = latest_frame(ws, 0.5)["t"]
        wall = time.monotonic() - start
    assert 0.7 * wall < last - first <= wall * 1.05 + 0.1


def test_killing_the_server_leaves_a_valid_log(tmp_path):
    """SIGTERM finishes the log; kill -9 in the middle of a recording leaves every row it wrote readable."""
    rec = tmp_path / "rec"
    rows = []
    for sig in (signal.SIGTERM, signal.SIGKILL):
        cmd = [sys.executable, "-m", "drivelab", "cockpit", "--port", "0", "--track", "4", "--no-scenery", "--record", str(rec)]
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, env=env)
        try:
            line = proc.stdout.readline()
            port = int(line.split("http://127.0.0.1:")[1].split("/")[0])
            with connect(f"ws://127.0.0.1:{port}/ws") as ws:
                next_text(ws, "hello")
                send(ws, type="record", on=True)
                send(ws, type="input", seq=1, throttle=1.0)
                while (recorded := latest_frame(ws, 0.1)["recorded_frames"]) < 20:
                    pass
                proc.send_signal(sig)
                proc.wait(10)
                said = proc.stdout.read()
        finally:
            proc.kill()
            proc.wait()
        log = read_logs([rec], strict=True)  # a row is written only once its three images are on disk
        rows.append(len(log))
        assert log.ground_truth is not None
        if sig == signal.SIGTERM:  # a clean end: the log finished with every frame recorded, at least those last shown
            assert proc.returncode == 0 and "drivelab cockpit: stopped" in said and len(log) >= recorded
    assert proc.returncode == -signal.SIGKILL
    assert 20 <= rows[0] < rows[1]  # the second run appended to the first
