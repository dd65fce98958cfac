"""``drivelab serve``: a drive.py for the Udacity simulator, on a maintained websocket library.

The simulator connects to ``ws://HOST:PORT/socket.io/?EIO=4&transport=websocket`` and sends one
``telemetry`` event per frame; the server answers each with one ``steer`` event (strings) or
``manual`` (empty telemetry, or one it cannot use), in strict lock-step: it never sends a steer
nobody asked for (the simulator starts the exchange itself when the socket opens).

Two dialects on one endpoint (both get the Engine.IO open packet ``0{...}`` first):

- the simulator's old one: no CONNECT packet, the client pings (``2``) and the server pongs;
- a current Socket.IO client (python-socketio 5): it sends ``40``, gets ``40{"sid":...}``, and the
  server pings it every ``ping_interval_s`` (Engine.IO 4), closing it when no pong comes.

Per frame: base64 + JPEG decode (size read from the header first, 320x160 required) ->
:class:`~drivelab.types.Observation` -> ``pilot.act`` -> the pilot's steering, and a throttle
from the bridge's speed control: ``pi`` (drive.py's PI controller, the default), ``limit``
(``1 - steering^2 - (speed/limit)^2``) or ``pilot`` (the pilot's own throttle - brake). A
negative throttle makes the simulator brake (or reverse below 5 mph).

Malformed input never ends the server: each kind of problem is logged once per connection
(``drivelab.bridge`` logger), an unusable telemetry is answered ``manual``, anything else is
ignored, and the connection goes on; messages over ``max_size`` bytes close it (code 1009).
"""

from __future__ import annotations

import asyncio
import logging
import math
import secrets
import time
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass, field
from http import HTTPStatus
from typing import TYPE_CHECKING
from urllib.parse import parse_qs, urlsplit

from websockets.asyncio.server import ServerConnection, serve
from websockets.exceptions import ConnectionClosed, ConnectionClosedError
from websockets.http11 import Request, Response

from drivelab._net import ServerLife, is_loopback
from drivelab.bridge import protocol as p
from drivelab.driving.speed import speed_controller
from drivelab.errors import ConfigError
from drivelab.types import MPH_TO_MPS, Observation, Pilot

if TYPE_CHECKING:
    from drivelab.bridge.record import DriveLogWriter

log = logging.getLogger("drivelab.bridge")


class _OneLine(logging.Filter):
    """The websocket library logs a failed handshake with a traceback; here it is one line naming the problem."""

    def filter(self, record: logging.LogRecord) -> bool:
        if record.exc_info and record.exc_info[1] is not None:
            e = record.exc_info[1]
            cause = f" ({type(e.__cause__).__name__}: {e.__cause__})" if e.__cause__ else ""
            record.msg, record.args = f"{record.getMessage()}: {type(e).__name__}: {e}{cause}", ()
            record.exc_info = record.exc_text = None
        return True


_transport_log = logging.getLogger("drivelab.bridge.transport")
_transport_log.addFilter(_OneLine())
_transport_log.setLevel(logging.WARNING)  # not every open and close: the session log says those


# --- statistics -------------------------------------------------------------------------------


@dataclass
class ServerStats:
    """Counters over the server's life; ``latencies_s``: receive -> reply sent for the last frames (newest last)."""

    connections: int = 0
    frames: int = 0
    steers: int = 0
    manuals: int = 0
    pongs: int = 0  #: answers to the server's pings (Socket.IO 5 clients)
    problems: Counter = field(default_factory=Counter)
    latencies_s: deque = field(default_factory=lambda: deque(maxlen=100_000))


class _Session:
    """One client connection: its dialect, controller, once-per-kind problem log."""

    def __init__(self, server: BridgeServer, ws: ServerConnection) -> None:
        self.server, self.ws = server, ws
        self.sid = secrets.token_urlsafe(15)
        self.peer = "{}:{}".format(*ws.remote_address[:2]) if ws.remote_address else "?"
        self.controller = speed_controller(server.speed_control, server.speed_mph)
        self.socketio5 = False  # sent CONNECT: Engine.IO 4 semantics, the server pings
        self.pong = asyncio.Event()
        self.problems: Counter = Counter()
        self.started = time.monotonic()
        self.last_frame: float | None = None
        self.frames = 0
        self.decimal_comma = False

    def problem(self, kind: str, message: str, level: int = logging.WARNING) -> None:
        """Log the first problem of each kind (one line), count the rest."""
        if not self.problems[kind]:
            log.log(level, "client %s: %s", self.peer, message)
        self.problems[kind] += 1
        self.server.stats.problems[kind] += 1


class BridgeServer(ServerLife):
    """Serves ``pilot`` to Udacity-simulator clients. ``start()`` runs it on a background thread (tests, benchmarks);
    ``run()`` blocks (the command line). ``status``: called with a one-line summary once a second while frames flow.

    Clients may come and go, several at once: each gets its own speed controller and problem log; all share the
    pilot, which is reset when a client connects (the simulator is one client; a pilot with memory serves one at a time).
    Frames run on the event loop itself — decoding and inference take a few milliseconds, and a thread hop would add to that.
    """

    def __init__(
        self,
        pilot: Pilot,
        host: str = "127.0.0.1",
        port: int = 4567,
        speed_control: str = "pi",
        speed_mph: float = 9.0,
        record_dir: str | None = None,
        status: Callable[[str], None] | None = None,
        image_size: tuple[int, int] = (p.IMAGE_WIDTH_PX, p.IMAGE_HEIGHT_PX),
        max_size: int = p.MAX_MESSAGE_BYTES,
        ping_interval_s: float = 25.0,
        ping_timeout_s: float = 20.0,
        status_interval_s: float = 1.0,
    ) -> None:
        speed_controller(speed_control, speed_mph)  # validates
        if not (math.isfinite(speed_mph) and 0 < speed_mph <= 100):
            raise ConfigError(f"set speed must be in (0, 100] mph, got {speed_mph}")
        super().__init__(host, port, "drivelab-bridge")
        self.pilot = pilot
        self.speed_control, self.speed_mph = speed_control, speed_mph
        self.record_dir = record_dir
        self.status, self.status_interval_s = status, status_interval_s
        self.image_size, self.max_size = image_size, max_size
        self.ping_interval_s, self.ping_timeout_s = ping_interval_s, ping_timeout_s
        self.stats = ServerStats()
        self.recorder: DriveLogWriter | None = None
        self._window: list[tuple[float, float, float]] = []  # (latency_s, speed_mph, steering) in the current second
        self._window_start = time.monotonic()

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"ws://{host}:{self.port}/socket.io/?EIO=4&transport=websocket"

    async def _serve(self) -> None:
        if not is_loopback(self.host):
            log.warning("binding to %s, not loopback: anyone who can reach this port can connect and get the pilot's commands", self.host)
        if self.record_dir is not None:
            from drivelab.bridge.record import DriveLogWriter

            self.recorder = DriveLogWriter(self.record_dir)
        try:
            # no compression: a base64 JPEG barely compresses and deflate would cost latency; websockets' own keepalive
            # (websocket-level pings, answered by every client library) finds dead peers
            async with serve(
                self._handle,
                self.host,
                self.port,
                max_size=self.max_size,
                compression=None,
                process_request=self._check_request,
                server_header="drivelab-bridge",
                logger=_transport_log,
            ) as server:
                self.port = server.sockets[0].getsockname()[1]
                self._listening()
                await self._stop.wait()
        finally:
            if self.recorder is not None:
                self.recorder.close()

    def _check_request(self, connection: ServerConnection, request: Request) -> Response | None:
        url = urlsplit(request.path)
        if url.path.rstrip("/") != "/socket.io":
            return connection.respond(HTTPStatus.NOT_FOUND, f"drivelab bridge: use /socket.io/?EIO=4&transport=websocket, not {url.path}\n")
        query = parse_qs(url.query)
        eio = query.get("EIO", ["4"])[0]
        if eio not in ("3", "4"):
            return connection.respond(HTTPStatus.BAD_REQUEST, f"drivelab bridge: unsupported Engine.IO version {eio!r} (3 or 4)\n")
        if query.get("transport", ["websocket"])[0] != "websocket":
            return connection.respond(HTTPStatus.BAD_REQUEST, "drivelab bridge: only the websocket transport (no polling)\n")
        return None

    # --- one connection -----------------------------------------------------------------------
    async def _handle(self, ws: ServerConnection) -> None:
        s = _Session(self, ws)
        self.stats.connections += 1
        log.info("client %s connected (sid %s)", s.peer, s.sid)
        self.pilot.reset()
        pinger: asyncio.Task | None = None
        try:
            await ws.send(p.encode_open(s.sid, round(self.ping_interval_s * 1000), round(self.ping_timeout_s * 1000), self.max_size))
            async for message in ws:
                t0 = time.perf_counter()
                reply = self._on_message(s, message)
                if reply is _CLOSE:
                    await ws.close(1000, "client closed the session")
                    break
                if reply is _CONNECT:
                    if not s.socketio5:
                        log.info(
                            "client %s sent CONNECT (a current Socket.IO client): answered, and pinged every %g s",
                            s.peer,
                            self.ping_interval_s,
                        )
                    s.socketio5 = True
                    await ws.send(p.encode_connect(s.sid))
                    if pinger is None:
                        pinger = asyncio.create_task(self._ping_loop(s))
                    continue
                if reply is not None:
                    await ws.send(reply)
                if isinstance(reply, _FrameReply):
                    self._frame_done(s, reply, time.perf_counter() - t0)
        except ConnectionClosedError as e:
            if e.sent is not None and e.sent.code == 1009:
                s.problem("too_big", f"a message over the {self.max_size}-byte limit: connection closed (1009)")
            else:
                log.info("client %s went away without closing (%s)", s.peer, e.rcvd or "no close frame")
        except ConnectionClosed:
            pass
        finally:
            if pinger is not None:
                pinger.cancel()
            extra = "; problems: " + ", ".join(f"{k} x{n}" for k, n in sorted(s.problems.items())) if s.problems else ""
            log.info("client %s disconnected after %d frames%s", s.peer, s.frames, extra)

    async def _ping_loop(self, s: _Session) -> None:
        """Engine.IO 4: the server pings; a client that does not pong within ping_timeout is closed."""
        try:
            while True:
                await asyncio.sleep(self.ping_interval_s)
                s.pong.clear()
                await s.ws.send(p.encode_ping())
                try:
                    await asyncio.wait_for(s.pong.wait(), self.ping_timeout_s)
                except TimeoutError:
                    s.problem("ping_timeout", f"no pong within {self.ping_timeout_s:g} s: closing")
                    await s.ws.close(1000, "ping timeout")
                    return
        except ConnectionClosed:
            pass

    def _on_message(self, s: _Session, message: str | bytes) -> str | object | None:
        """One websocket message -> the text to send back (None: nothing), _CONNECT or _CLOSE."""
        try:
            pkt = p.decode_packet(message)
        except p.ProtocolError as e:
            s.problem(e.kind, str(e))
            # an event with a broken payload may be a telemetry: keep a lock-step client going
            return p.encode_manual() if isinstance(message, str) and message.startswith("42") else None
        if pkt.engine == p.EngineType.PING:
            return p.encode_pong(pkt.data)  # the simulator's keepalive; '2probe' -> '3probe'
        if pkt.engine == p.EngineType.PONG:
            s.pong.set()
            self.stats.pongs += 1
            return None
        if pkt.engine == p.EngineType.CLOSE:
            return _CLOSE
        if pkt.engine in (p.EngineType.NOOP, p.EngineType.UPGRADE):
            return None
        if pkt.engine == p.EngineType.OPEN:
            s.problem("unexpected", "a client sent an Engine.IO open packet (only servers do): ignored")
            return None
        if pkt.socket == p.SocketType.CONNECT:
            if pkt.namespace != "/":
                s.problem("namespace", f"CONNECT to namespace {pkt.namespace!r}: only '/' is served")
                return p.encode_connect_error(f"namespace {pkt.namespace} is not served (only /)", pkt.namespace)
            return _CONNECT
        if pkt.socket == p.SocketType.DISCONNECT:
            return _CLOSE
        if pkt.socket != p.SocketType.EVENT:
            s.problem("socket_type", f"an unexpected Socket.IO packet of type {pkt.socket.name if pkt.socket else '?'}: ignored")
            return None
        if pkt.namespace != "/":
            s.problem("namespace", f"an event on namespace {pkt.namespace!r}: only '/' is served; ignored")
            return None
        try:
            name, args = p.event_of(pkt)
        except p.ProtocolError as e:
            s.problem(e.kind, str(e))
            return p.encode_manual()
        if name != "telemetry":
            s.problem("unknown_event", f"an unknown event {name!r} (only 'telemetry' is understood): ignored")
            return None
        return self._on_telemetry(s, args[0] if args else None)

    def _on_telemetry(self, s: _Session, payload: object) -> str:
        now = time.monotonic()
        dt_s = min(max(now - s.last_frame, 1e-3), 1.0) if s.last_frame is not None else 1.0 / 30.0
        s.last_frame = now
        s.frames += 1
        self.stats.frames += 1
        try:
            tel = p.parse_telemetry(payload)
            if tel is None:
                self.stats.manuals += 1
                return _FrameReply(p.encode_manual(), None, 0.0, 0.0)
            rgb = p.decode_image(tel.image_jpeg, *self.image_size)
        except p.ProtocolError as e:
            s.problem(e.kind, str(e))
            self.stats.manuals += 1
            return _FrameReply(p.encode_manual(), None, 0.0, 0.0)
        if tel.decimal_comma and not s.decimal_comma:
            s.decimal_comma = True
            log.warning(
                "client %s sends numbers with a decimal comma (a comma-decimal locale): replying with commas so that its "
                "float.Parse reads them right",
                s.peer,
            )
        obs = Observation(
            frames={"center": rgb},
            speed_mps=tel.speed_mph * MPH_TO_MPS,
            time_s=now - s.started,
            dt_s=dt_s,
            extras={"steering_angle_deg": tel.steering_angle_deg, "throttle": tel.throttle, "speed_mph": tel.speed_mph},
        )
        try:
            controls = self.pilot.act(obs)
            steering = min(max(float(controls.steering), -1.0), 1.0)
            throttle = float(s.controller(tel.speed_mph, steering, controls))
            if not math.isfinite(throttle):
                raise ValueError(f"speed control gave a non-finite throttle {throttle}")
            throttle = min(max(throttle, -1.0), 1.0)
        except Exception as e:  # a pilot that fails on one frame must not take the server down
            s.problem("pilot", f"the pilot failed on a frame: {type(e).__name__}: {e}", logging.ERROR)
            self.stats.manuals += 1
            return _FrameReply(p.encode_manual(), None, 0.0, 0.0)
        self.stats.steers += 1
        if self.recorder is not None:
            self.recorder.add(tel.image_jpeg, steering, throttle, tel.speed_mph)
        return _FrameReply(p.encode_steer(steering, throttle, s.decimal_comma), tel, steering, throttle)

    def _frame_done(self, s: _Session, reply: _FrameReply, latency_s: float) -> None:
        self.stats.latencies_s.append(latency_s)
        if reply.telemetry is None:
            return
        now = time.monotonic()
        if not self._window:
            self._window_start = now - latency_s
        self._window.append((latency_s, reply.telemetry.speed_mph, reply.steering))
        if now - self._window_start >= self.status_interval_s:
            if self.status is not None and self._window:
                lat = sorted(w[0] for w in self._window)
                last = self._window[-1]
                self.status(
                    f"{len(self._window) / (now - self._window_start):6.1f} frames/s  speed {last[1]:5.1f} mph  "
                    f"steering {last[2]:+.3f}  throttle {reply.throttle:+.3f}  latency median {lat[len(lat) // 2] * 1e3:.1f} ms, "
                    f"max {lat[-1] * 1e3:.1f} ms"
                )
            self._window.clear()
            self._window_start = now


class _FrameReply(str):
    """The reply text to a telemetry, carrying what the status line and stats need."""

    telemetry: p.Telemetry | None
    steering: float
    throttle: float

    def __new__(cls, text: str, telemetry: p.Telemetry | None, steering: float, throttle: float) -> _FrameReply:
        obj = super().__new__(cls, text)
        obj.telemetry, obj.steering, obj.throttle = telemetry, steering, throttle
        return obj


_CLOSE, _CONNECT = object(), object()
