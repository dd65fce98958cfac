"""``drivelab cockpit``'s server: the page over HTTP, the session over one websocket per tab, in real time.

The simulation runs on its own thread at the simulator's rate (30 steps per simulated second, one
per real 1/30 s), whatever the browsers do: each tick applies the commands that came in, steps
the session once, renders the views the viewers show, encodes each once as JPEG and hands every
viewer the newest frame. A viewer that cannot keep up skips frames instead of queueing them (it
says which it has drawn: :data:`~drivelab.cockpit.protocol.FRAMES_IN_FLIGHT`), so it never slows
the car or the other viewers, and what it shows is never old. The asyncio event loop only moves bytes.

The first tab to connect drives; the others watch (their commands are ignored, except which views
they show) until the driving tab goes, when the longest-watching one drives. When the driving tab
goes, the recording is finished and the person's hands let go; with nobody connected the clock
stops. Malformed messages are logged once per kind and connection and ignored, never fatal. It
binds to 127.0.0.1 unless told otherwise, refuses websockets opened by pages of other origins and,
on loopback, requests for any other host name (a page whose name was rebound to 127.0.0.1).
"""

from __future__ import annotations

import asyncio
import base64
import contextlib
import itertools
import json
import logging
import queue
import threading
import time
from collections import Counter, deque
from dataclasses import dataclass, field
from http import HTTPStatus
from importlib import resources
from urllib.parse import urlsplit

import cv2
import numpy as np
from websockets.asyncio.server import ServerConnection, serve
from websockets.datastructures import Headers
from websockets.exceptions import ConnectionClosed
from websockets.http11 import Request, Response

from drivelab._net import ServerLife, is_loopback
from drivelab.cockpit import protocol as p
from drivelab.cockpit.manual import NEUTRAL
from drivelab.cockpit.session import TOPDOWN, CockpitSession
from drivelab.errors import ConfigError

log = logging.getLogger("drivelab.cockpit")

STATIC = {
    "/": ("index.html", "text/html; charset=utf-8"),
    "/cockpit.js": ("cockpit.js", "text/javascript"),
    "/cockpit.css": ("cockpit.css", "text/css"),
}


@dataclass
class ServerStats:
    ticks: int = 0
    late_ticks: int = 0  #: ticks that started more than a step late (the machine could not keep up)
    problems: Counter = field(default_factory=Counter)  #: malformed or refused messages, by kind


class _Viewer:
    """One tab: its role, the views it shows, the newest frame waiting for it and the texts it must get."""

    def __init__(self, number: int, ws: ServerConnection) -> None:
        self.number, self.ws = number, ws
        self.peer = "{}:{}".format(*ws.remote_address[:2]) if ws.remote_address else "?"
        self.views: tuple[str, ...] = ("center", TOPDOWN)
        self.frame: bytes | None = None  # the newest step not yet sent
        self.in_flight = 0  # frames sent and not yet drawn (the page says ``drawn``)
        self.texts: deque[str] = deque()
        self.wake = asyncio.Event()
        self.problems: Counter = Counter()

    def problem(self, kind: str, message: str, stats: ServerStats) -> None:
        if not self.problems[kind]:
            log.warning("viewer %d (%s): %s; ignored", self.number, self.peer, message)
        self.problems[kind] += 1
        stats.problems[kind] += 1


class CockpitServer(ServerLife):
    """Serves ``session`` to browsers. ``start()`` runs it on background threads (tests, benchmarks); ``run()`` blocks."""

    def __init__(self, session: CockpitSession, host: str = "127.0.0.1", port: int = 8000, jpeg_quality: int = 80) -> None:
        if not 1 <= jpeg_quality <= 100:
            raise ConfigError(f"jpeg_quality must be in [1, 100], got {jpeg_quality}")
        super().__init__(host, port, "drivelab-cockpit")
        self.session, self.jpeg_quality = session, jpeg_quality
        self.stats = ServerStats()
        self._viewers: dict[int, _Viewer] = {}  # by number, in the order they came
        self._driver: int | None = None
        self._numbers = itertools.count(1)
        self._commands: queue.Queue[tuple[int, p.Command]] = queue.Queue()
        self._lock = threading.Lock()  # the viewers' table, shared by the event loop and the simulation thread
        self._halt = threading.Event()  # tells the simulation thread to end
        self._map_png: tuple[int, str | None] = (-1, None)  # (world version, the track map as base64 PNG)

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{host}:{self.port}/"

    async def _serve(self) -> None:
        if not is_loopback(self.host):
            log.warning("binding to %s, not loopback: anyone who can reach this port can drive the car and record", self.host)
        sim_thread = threading.Thread(target=self._simulate, name="drivelab-cockpit-sim", daemon=True)
        try:
            async with serve(
                self._handle,
                self.host,
                self.port,
                max_size=p.MAX_MESSAGE_BYTES,
                compression=None,  # JPEGs do not compress, and deflate would cost latency
                process_request=self._http,
                server_header="drivelab-cockpit",
                close_timeout=2.0,  # a tab that does not answer the close must not hold the server's end up
            ) as server:
                self.port = server.sockets[0].getsockname()[1]
                sim_thread.start()
                self._listening()
                try:
                    await self._stop.wait()
                finally:  # the car stops and the log is finished before the tabs are closed, whatever ended the server
                    await self._end_simulation(sim_thread)
        finally:
            await self._end_simulation(sim_thread)

    async def _end_simulation(self, sim_thread: threading.Thread) -> None:
        self._halt.set()
        if sim_thread.is_alive():
            await asyncio.to_thread(sim_thread.join, 10.0)
        if not sim_thread.is_alive():  # never under the feet of a simulation thread still stepping
            self.session.close()

    # --- HTTP: the page ------------------------------------------------------------------------
    def _http(self, connection: ServerConnection, request: Request) -> Response | None:
        path = urlsplit(request.path).path
        hosts = request.headers.get_all("Host")
        if len(hosts) != 1:
            return connection.respond(HTTPStatus.BAD_REQUEST, "drivelab cockpit: a request needs exactly one Host header\n")
        asked_for = urlsplit("//" + hosts[0]).hostname
        if is_loopback(self.host) and (asked_for is None or not is_loopback(asked_for)):
            # served on loopback, asked for by another name: a page whose name was rebound to 127.0.0.1 (DNS rebinding)
            log.warning("refused a request for host %r (the cockpit serves loopback only)", asked_for)
            return connection.respond(HTTPStatus.FORBIDDEN, "drivelab cockpit: served on loopback; open it as 127.0.0.1 or localhost\n")
        if path == "/ws":
            foreign = [o for o in request.headers.get_all("Origin") if urlsplit(o).netloc != hosts[0]]
            if foreign:
                log.warning("refused a websocket from a page of another origin (%s)", foreign[0])
                return connection.respond(HTTPStatus.FORBIDDEN, "drivelab cockpit: only its own page may connect\n")
            return None  # the websocket handshake goes on
        if path not in STATIC:
            return connection.respond(HTTPStatus.NOT_FOUND, f"drivelab cockpit: no page {path}\n")
        name, kind = STATIC[path]
        body = (resources.files("drivelab.cockpit") / "static" / name).read_bytes()
        headers = Headers(
            [
                ("Content-Type", kind),
                ("Content-Length", str(len(body))),
                ("Cache-Control", "no-store"),
                # no other site may frame the page (and click its buttons), and the page loads nothing from elsewhere
                ("X-Frame-Options", "DENY"),
                ("Content-Security-Policy", "default-src 'self'; img-src 'self' data: blob:; frame-ancestors 'none'"),
            ]
        )
        return Response(HTTPStatus.OK, "OK", headers, body)

    # --- websockets: one tab ------------------------------------------------------------------
    async def _handle(self, ws: ServerConnection) -> None:
        v = _Viewer(next(self._numbers), ws)
        with self._lock:
            self._viewers[v.number] = v
            if self._driver is None:
                self._driver = v.number
        log.info("viewer %d (%s) connected, %s", v.number, v.peer, "driving" if self._driver == v.number else "watching")
        self._commands.put((v.number, _Joined()))
        sender = asyncio.create_task(self._send_loop(v))
        try:
            async for message in ws:
                self._on_message(v, message)
        except ConnectionClosed:
            pass
        finally:
            sender.cancel()
            self._commands.put((v.number, _Left()))
            log.info("viewer %d (%s) left", v.number, v.peer)

    def _on_message(self, v: _Viewer, message: str | bytes) -> None:
        try:
            command = p.parse_command(message)
        except p.MessageError as e:
            v.problem(e.kind, str(e), self.stats)
            return
        if isinstance(command, p.Drawn):
            v.in_flight = max(0, v.in_flight - 1)
            v.wake.set()
            return
        if not isinstance(command, p.View) and v.number != self._driver:
            v.problem("watcher", f"a {type(command).__name__} from a watching tab (only the driving tab controls the car)", self.stats)
            return
        self._commands.put((v.number, command))

    async def _send_loop(self, v: _Viewer) -> None:
        try:
            while True:
                await v.wake.wait()
                v.wake.clear()
                while v.texts:
                    await v.ws.send(v.texts.popleft())
                if v.frame is not None and v.in_flight < p.FRAMES_IN_FLIGHT:
                    frame, v.frame = v.frame, None
                    v.in_flight += 1
                    await v.ws.send(frame)
        except ConnectionClosed:
            pass

    def _deliver(self, frames: dict[int, bytes], texts: dict[int, list[str]]) -> None:
        """On the event loop: the newest frame replaces an unsent one; texts queue."""
        for number, viewer in list(self._viewers.items()):
            frame, extra = frames.get(number), texts.get(number, ())
            if frame is not None:
                viewer.frame = frame
            viewer.texts.extend(extra)
            if frame is not None or extra:
                viewer.wake.set()

    # --- the simulation thread ----------------------------------------------------------------
    def _simulate(self) -> None:
        dt = self.session.sim.config.dt_s
        next_t = time.perf_counter()
        world_version: int | None = None
        while not self._halt.is_set():
            try:
                world_version = self._tick(world_version)
            except Exception:  # noqa: BLE001 - the session already survives its own failures; this is the last net
                log.exception("a tick of the cockpit failed")
            self.stats.ticks += 1
            now = time.perf_counter()
            next_t += dt
            if now - next_t > dt:
                self.stats.late_ticks += 1
                if now - next_t > 0.25:  # far behind (a track being built): start the clock again, do not rush
                    next_t = now
            wait = next_t - time.perf_counter()
            if wait > 0:
                self._halt.wait(wait)

    def _tick(self, world_version: int | None) -> int:
        """One tick: the commands, a step (none while nobody watches), and what each viewer is sent."""
        s = self.session
        texts: dict[int, list[str]] = {}
        changed = self._apply_commands(texts)
        with self._lock:  # the event loop adds tabs as they come
            viewers = dict(self._viewers)
        step = s.tick() if viewers else None
        if s.world_version != world_version:
            for number in viewers:
                texts.setdefault(number, []).append(self._hello(number))
            changed = True
        for notice in s.notices:
            for number in viewers:
                texts.setdefault(number, []).append(_json({"type": "notice", "message": notice}))
        s.notices.clear()
        frames = self._encode_frames(viewers) if (step is not None or changed) and viewers else {}
        if (frames or texts) and self._loop is not None:
            with contextlib.suppress(RuntimeError):  # the event loop closed: the server is stopping
                self._loop.call_soon_threadsafe(self._deliver, frames, texts)
        return s.world_version

    def _apply_commands(self, texts: dict[int, list[str]]) -> bool:
        """The commands that came in since the last tick, in order; True when something the viewers see changed."""
        s, changed, views_changed = self.session, False, False
        while True:
            try:
                number, command = self._commands.get_nowait()
            except queue.Empty:
                break
            changed = True
            if isinstance(command, _Joined):
                texts.setdefault(number, []).append(self._hello(number))
                views_changed = True
            elif isinstance(command, _Left):
                views_changed = True
                with self._lock:
                    self._viewers.pop(number, None)
                    if self._driver == number:
                        self._driver = next(iter(self._viewers), None)
                        s.stop_recording()  # the driving tab went: its log is complete
                        s.manual.input, s.ack = NEUTRAL, 0  # its hands let go; the next tab counts its inputs from 1
                        if self._driver is not None:
                            log.info("viewer %d drives now", self._driver)
                            texts.setdefault(self._driver, []).append(self._hello(self._driver))
            elif isinstance(command, p.View):
                viewer = self._viewers.get(number)
                if viewer is not None:
                    viewer.views = tuple(c for c in command.cameras if c in {*s.cameras, TOPDOWN})
                views_changed = True
            else:
                s.handle(command)
        if views_changed:
            with self._lock:
                shown = {c for viewer in self._viewers.values() for c in viewer.views}
            s.set_views(sorted(shown))
        return changed

    def _hello(self, number: int) -> str:
        s = self.session
        if self._map_png[0] != s.world_version:  # encoded once per track, not per tab
            ok, png = cv2.imencode(".png", cv2.cvtColor(s.minimap, cv2.COLOR_RGB2BGR))
            self._map_png = (s.world_version, base64.b64encode(png.tobytes()).decode() if ok else None)
        role = "driver" if number == self._driver else "watcher"
        return _json({"type": "hello", **s.hello(), "map_png": self._map_png[1], "role": role, "viewer": number})

    def _encode_frames(self, viewers: dict[int, _Viewer]) -> dict[int, bytes]:
        """Each view encoded once; one message per viewer with the views it shows and the telemetry."""
        s = self.session
        views = s.frames()
        params = [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality]
        jpegs = {}
        for name, rgb in views.items():
            ok, buf = cv2.imencode(".jpg", cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2BGR), params)
            if ok:
                jpegs[name] = buf.tobytes()
        header = {"type": "frame", "telemetry": s.telemetry()}  # its ack: the input the step applied
        out, by_views = {}, {}
        for number, viewer in viewers.items():
            key = viewer.views
            if key not in by_views:
                by_views[key] = p.encode_frame(header, {n: jpegs[n] for n in key if n in jpegs})
            out[number] = by_views[key]
        return out


class _Joined:
    """A tab connected (queued to the simulation thread, which owns the session)."""


class _Left:
    """A tab went."""


def _json(msg: dict) -> str:
    return json.dumps(msg, separators=(",", ":"))
