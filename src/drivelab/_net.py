"""What the servers share (the Udacity bridge, the cockpit): loopback by default, and the life of an asyncio server."""

from __future__ import annotations

import asyncio
import contextlib
import ipaddress
import signal
import threading
from collections.abc import Callable
from typing import Self

from drivelab.errors import ConfigError


def is_loopback(host: str) -> bool:
    """Whether ``host`` (an address or ``localhost``) is reachable only from this machine."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


class ServerLife:
    """How an asyncio server runs: :meth:`run` blocks until Ctrl-C or SIGTERM (the command line); :meth:`start` serves on
    a background thread and returns once it listens (tests, benchmarks); :meth:`stop` ends it.

    A server writes :meth:`_serve`: bind, call :meth:`_listening`, then ``await self._stop.wait()`` and clean up.
    """

    def __init__(self, host: str, port: int, thread_name: str) -> None:
        if not 0 <= port <= 65535:
            raise ConfigError(f"port must be in [0, 65535], got {port}")
        self.host, self.port, self.thread_name = host, port, thread_name  #: ``port`` 0 becomes the bound one
        self.on_listening: Callable[[], None] | None = None  #: called once the socket is bound (the port is then known)
        self._thread: threading.Thread | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stop = asyncio.Event()
        self._ready = threading.Event()
        self._error: BaseException | None = None

    async def _serve(self) -> None:
        raise NotImplementedError

    def _listening(self) -> None:
        self._ready.set()
        if self.on_listening is not None:
            self.on_listening()

    def run(self) -> None:
        """Serve until Ctrl-C or SIGTERM; :meth:`_serve`'s clean-up runs either way."""
        with contextlib.suppress(KeyboardInterrupt):
            asyncio.run(self._main(handle_signals=True))

    def start(self, timeout_s: float = 10.0) -> Self:
        """Serve on a background thread; returns once listening."""
        self._thread = threading.Thread(target=lambda: asyncio.run(self._main()), name=self.thread_name, daemon=True)
        self._thread.start()
        if not self._ready.wait(timeout_s) or self._error is not None:
            raise RuntimeError(f"{self.thread_name} did not start on {self.host}:{self.port}") from self._error
        return self

    def stop(self, timeout_s: float = 10.0) -> None:
        if self._loop is not None:
            with contextlib.suppress(RuntimeError):  # the loop has already ended
                self._loop.call_soon_threadsafe(self._stop.set)
        if self._thread is not None:
            self._thread.join(timeout_s)

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    async def _main(self, handle_signals: bool = False) -> None:
        self._loop, self._stop = asyncio.get_running_loop(), asyncio.Event()
        if handle_signals:
            for sig in (signal.SIGINT, signal.SIGTERM):
                with contextlib.suppress(NotImplementedError, RuntimeError, ValueError):  # not on every platform
                    self._loop.add_signal_handler(sig, self._stop.set)
        try:
            await self._serve()
        except BaseException as e:
            self._error = e
            self._ready.set()
            raise
