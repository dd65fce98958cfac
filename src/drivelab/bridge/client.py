"""``drivelab connect``: the embedded simulator as a client that speaks exactly what the Unity simulator speaks.

:class:`RemotePilot` is a pilot whose ``act()`` sends one ``telemetry`` frame — the center camera
as a 320x160 JPEG in base64, the wheel angle in degrees, throttle and speed in mph, every number a
string in C#'s "N4" format — and waits for the server's ``steer`` (or ``manual``). On the wire it
is the Unity simulator: the URL ``/socket.io/?EIO=4&transport=websocket``, no CONNECT packet, an
Engine.IO ping ``2`` on connecting and every 25 s after (a server that never pongs is an error,
as the simulator drops it), pongs to a server's pings. So any drive.py-compatible server (drive.py
with a Keras model, a student's script, ``drivelab serve``) drives drivelab's tracks, and the
project's own drive loop and intervention rule give it the evaluator's table.

Two deliberate differences from the Unity simulator, both for a deterministic evaluation: the
simulator waits for no one (its frames come in real time), the embedded one steps once per reply;
and the Unity simulator fires its "open" handler twice (socket open and Engine.IO open packet),
starting two telemetry chains, while RemotePilot keeps exactly one frame in flight. A greeting
``steer`` that drive.py sends on connect is taken as the initial command.

Reply semantics are the simulator's: steering is clamped to [-1, 1]; a throttle above 0
accelerates, below 0 brakes (drivelab's car does not reverse); ``manual`` keeps the last command.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass

from drivelab.bridge import protocol as p
from drivelab.errors import DrivelabError
from drivelab.types import MPH_TO_MPS, Controls, Observation

log = logging.getLogger("drivelab.bridge")


class RemoteError(DrivelabError, ConnectionError):
    """The remote server cannot be reached, does not answer, or answers outside the dialect."""


@dataclass
class RemoteStats:
    frames: int = 0  #: telemetry frames sent
    steers: int = 0
    manuals: int = 0
    pings: int = 0
    pongs: int = 0
    round_trip_s: float = 0.0  #: summed telemetry -> reply wall time

    @property
    def mean_round_trip_ms(self) -> float:
        return self.round_trip_s / max(self.steers + self.manuals, 1) * 1e3


class RemotePilot:
    """A pilot on the other end of a socket. ``reset()`` (re)connects; ``close()`` disconnects as the simulator does."""

    cameras: tuple[str, ...] = ("center",)

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = 4567,
        timeout_s: float = 10.0,
        ping_interval_s: float = 25.0,
        ping_timeout_s: float = 20.0,
        jpeg_quality: int = 75,
        max_manual_in_row: int = 300,
        greeting_s: float = 0.1,
        name: str | None = None,
    ) -> None:
        if not (math.isfinite(timeout_s) and timeout_s > 0):
            raise ValueError(f"timeout_s must be positive, got {timeout_s}")
        self.host, self.port = host, int(port)
        host_part = f"[{host}]" if ":" in host else host
        self.url = f"ws://{host_part}:{self.port}/socket.io/?EIO=4&transport=websocket"
        self.timeout_s, self.ping_interval_s, self.ping_timeout_s = timeout_s, ping_interval_s, ping_timeout_s
        self.jpeg_quality, self.max_manual_in_row, self.greeting_s = jpeg_quality, max_manual_in_row, greeting_s
        self.name = name or f"remote {host_part}:{self.port}"
        self.ws = None
        self.stats = RemoteStats()
        self._command = p.SteerCommand(0.0, 0.0)
        self._manual_in_row = 0
        self._ping_sent_at: float | None = None  # awaiting a pong since then
        self._last_ping = 0.0
        self._unknown_events: set[str] = set()

    # --- connection ---------------------------------------------------------------------------
    def reset(self) -> None:
        from websockets.sync.client import connect

        self.close()
        self._command = p.SteerCommand(0.0, 0.0)
        self._manual_in_row = 0
        try:
            # no proxy (loopback and named hosts only), no compression (the simulator's websocket-sharp offers none)
            # entered as a context manager: the only form every websockets version >= 15 accepts without a warning
            self.ws = connect(
                self.url, open_timeout=self.timeout_s, compression=None, proxy=None, max_size=p.MAX_MESSAGE_BYTES, user_agent_header=None
            ).__enter__()
        except (OSError, TimeoutError) as e:
            raise RemoteError(f"cannot connect to {self.url}: {e} (is drive.py or drivelab serve running there?)") from None
        except Exception as e:  # websockets' InvalidStatus (a 404, 400), InvalidHandshake ...
            raise RemoteError(f"{self.url} refused the websocket: {e}") from None
        self._await_open()
        self._send_ping()  # the simulator's ping thread pings as soon as the socket is up

    def _await_open(self) -> None:
        """The Engine.IO open packet first (drive.py and drivelab serve send it at once), then a short look for a greeting."""
        deadline = time.monotonic() + self.timeout_s
        while True:
            pkt = self._recv(deadline, "the Engine.IO open packet (0{...})")
            if pkt.engine == p.EngineType.OPEN:
                break
            self._handle_other(pkt)
        end = time.monotonic() + self.greeting_s
        while time.monotonic() < end:
            try:
                message = self.ws.recv(timeout=max(end - time.monotonic(), 0.0))  # type: ignore[union-attr]
            except TimeoutError:
                break
            except Exception as e:
                raise RemoteError(f"{self.url} closed the connection right after opening it ({e})") from None
            pkt = self._decode(message)
            if pkt.is_event and p.event_of(pkt)[0] == "steer":
                self._command = self._steer_of(pkt)  # drive.py's send_control(0, 0) on connect
            else:
                self._handle_other(pkt)

    def close(self) -> None:
        """Disconnect as the simulator does: Socket.IO DISCONNECT, Engine.IO CLOSE, then the websocket close."""
        if self.ws is None:
            return
        try:
            self.ws.send(p.encode_disconnect())
            self.ws.send("1")
            self.ws.close()
        except Exception:  # already gone
            pass
        self.ws = None

    def __enter__(self) -> RemotePilot:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- one frame ----------------------------------------------------------------------------
    def act(self, observation: Observation) -> Controls:
        if self.ws is None:
            raise RemoteError("RemotePilot: reset() (connect) before act()")
        rgb = observation.frame("center")
        now = time.monotonic()
        if self._ping_sent_at is None and now - self._last_ping >= self.ping_interval_s:
            self._send_ping()
        # what the simulator reports: the wheel angle it was told (x 25 deg), the accelerator input (>= 0), the speed
        angle_deg = min(max(self._command.steering, -1.0), 1.0) * p.STEERING_ANGLE_MAX_DEG
        message = p.encode_telemetry(
            angle_deg, max(self._command.throttle, 0.0), observation.speed_mps / MPH_TO_MPS, p.encode_image(rgb, self.jpeg_quality)
        )
        t0 = time.perf_counter()
        try:
            self.ws.send(message)
        except Exception as e:
            raise RemoteError(f"{self.url} closed the connection ({e})") from None
        self.stats.frames += 1
        deadline = time.monotonic() + self.timeout_s
        while True:
            pkt = self._recv(deadline, f"a reply to telemetry frame {self.stats.frames}")
            if pkt.is_event:
                name, _ = p.event_of(pkt)
                if name == "steer":
                    self._command = self._steer_of(pkt)
                    self.stats.steers += 1
                    self._manual_in_row = 0
                    break
                if name == "manual":
                    self.stats.manuals += 1
                    self._manual_in_row += 1
                    if self.stats.manuals == 1:
                        log.warning(
                            "%s answered 'manual' to telemetry frame %d: the car keeps its last command", self.url, self.stats.frames
                        )
                    if self._manual_in_row >= self.max_manual_in_row:
                        raise RemoteError(
                            f"{self.url} answered 'manual' to {self._manual_in_row} telemetry frames in a row: it does not "
                            "drive this car (see the server's log for why it refuses the frames)"
                        )
                    break
            self._handle_other(pkt)
        self.stats.round_trip_s += time.perf_counter() - t0
        if self._ping_sent_at is not None and time.monotonic() - self._ping_sent_at > self.ping_timeout_s:
            raise RemoteError(
                f"{self.url} did not answer the Engine.IO ping (2) with a pong (3) within {self.ping_timeout_s:g} s; "
                "the Unity simulator closes the socket then"
            )
        return self.controls()

    def controls(self) -> Controls:
        """The last command as drivelab controls: steering clamped; negative throttle is brake."""
        steering = min(max(self._command.steering, -1.0), 1.0)
        t = self._command.throttle
        if t >= 0:
            return Controls(throttle=min(t, 1.0), steering=steering)
        return Controls(throttle=0.0, steering=steering, brake=min(-t, 1.0))

    # --- plumbing -----------------------------------------------------------------------------
    def _send_ping(self) -> None:
        assert self.ws is not None
        self.ws.send(p.encode_ping())
        self._last_ping = self._ping_sent_at = time.monotonic()
        self.stats.pings += 1

    def _recv(self, deadline: float, what: str) -> p.Packet:
        assert self.ws is not None
        remaining = deadline - time.monotonic()
        try:
            if remaining <= 0:
                raise TimeoutError
            message = self.ws.recv(timeout=remaining)
        except TimeoutError:
            hint = ""
            if not self.stats.steers:
                hint = (
                    " A python-socketio 5 / python-engineio 4 server ignores clients that, like the Unity simulator, send no "
                    "CONNECT packet; use drivelab serve, or python-socketio 4.6.1 with python-engineio 3.13.2."
                )
            raise RemoteError(f"{self.url} did not send {what} within {self.timeout_s:g} s.{hint}") from None
        except Exception as e:  # ConnectionClosed
            raise RemoteError(f"{self.url} closed the connection while we waited for {what} ({e})") from None
        return self._decode(message)

    def _decode(self, message: str | bytes) -> p.Packet:
        try:
            return p.decode_packet(message)
        except p.ProtocolError as e:
            raise RemoteError(f"{self.url} sent a message outside the simulator's dialect: {e}") from None

    def _steer_of(self, pkt: p.Packet) -> p.SteerCommand:
        _, args = p.event_of(pkt)
        try:
            cmd = p.parse_steer(args[0] if args else None)
        except p.ProtocolError as e:
            raise RemoteError(f"{self.url}: {e}") from None
        return cmd

    def _handle_other(self, pkt: p.Packet) -> None:
        """Everything but the reply: pings, pongs, the open and connect packets, a disconnect."""
        assert self.ws is not None
        if pkt.engine == p.EngineType.PING:
            self.ws.send(p.encode_pong(pkt.data))  # an Engine.IO 4 server's heartbeat
        elif pkt.engine == p.EngineType.PONG:
            self._ping_sent_at = None
            self.stats.pongs += 1
        elif pkt.engine == p.EngineType.CLOSE or pkt.socket == p.SocketType.DISCONNECT:
            raise RemoteError(f"{self.url} ended the session (Engine.IO close or Socket.IO disconnect)")
        elif pkt.socket == p.SocketType.CONNECT_ERROR:
            raise RemoteError(f"{self.url} refused the Socket.IO connection: {pkt.data}")
        elif pkt.is_event:
            name, _ = p.event_of(pkt)
            if name not in self._unknown_events:
                self._unknown_events.add(name)
                log.warning("%s sent an event %r the simulator does not know: ignored", self.url, name)
        # OPEN (a repeat), CONNECT (40 of an old server), NOOP, ACK: nothing to do


def connect_drive(
    pilot: RemotePilot,
    tracks: list[int],
    laps: int | None = 1,
    max_seconds: float | None = None,
    sim_config=None,  # noqa: ANN001
    circle_radius_m: float | None = None,
    video: str | None = None,
    progress: bool = True,
) -> list:
    """Drive each track with the remote pilot under the evaluator's intervention rule; returns the DriveResults.

    ``circle_radius_m``: drive a circular track of that radius instead (a short lap, e.g. for tests)."""
    from drivelab.driving import InterventionRule
    from drivelab.driving.backends import InProcess, run_episodes
    from drivelab.driving.episodes import BuiltPilot, Episode, EpisodeRunner
    from drivelab.driving.parts import VideoRecipe
    from drivelab.sim.track import Track

    results = []
    backend = InProcess(EpisodeRunner())  # the remote pilot is an object of this process: its episodes drive here
    recipe = BuiltPilot(pilot)
    try:
        for i, track in enumerate(tracks):
            geometry = None
            if circle_radius_m is not None:
                geometry = Track.circle(circle_radius_m, sim_config.track if sim_config is not None else None)
            parts = () if video is None else (VideoRecipe(video if len(tracks) == 1 else _numbered(video, track, i)),)
            episode = Episode(recipe, track, pilot.name, sim_config, laps, max_seconds, InterventionRule(), parts=parts, geometry=geometry)
            (done,) = run_episodes([episode], backend, progress=progress, desc=f"track {track}")
            results.append(done.drive)
            pilot.close()  # the remote end sees one connection per track, as from the Udacity simulator's menu
    finally:
        pilot.close()
    return results


def _numbered(path: str, track: int, index: int) -> str:
    from pathlib import Path

    p_ = Path(path)
    return str(p_.with_name(f"{p_.stem}_track{track}{p_.suffix}"))
