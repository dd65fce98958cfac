"""The ``drivelab`` command line: one module per stage of the pipeline, each adding its sub-commands.

Handlers import what they need when they run, so ``drivelab --help`` starts in a fraction of a second.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from collections.abc import Sequence

from drivelab.cli import agv, bridge, cloning, cockpit, data, demo, driving, rl, sim
from drivelab.errors import DrivelabError

#: in the order of the pipeline: simulator, data, driving and evaluation, learning, applications
MODULES = (sim, data, driving, cloning, rl, agv, demo, bridge, cockpit)


def build_parser() -> argparse.ArgumentParser:
    from drivelab import __version__

    parser = argparse.ArgumentParser(prog="drivelab", description="Camera-based autonomous driving on an ordinary computer.")
    parser.add_argument("--version", action="version", version=f"drivelab {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for module in MODULES:
        module.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    previous = _exit_on_sigterm()
    try:
        return int(args.handler(args) or 0)
    except ModuleNotFoundError as e:  # an optional stage whose extra is not installed
        extra = {"stable_baselines3": "rl", "ray": "ray", "websockets": "cockpit" if args.command == "cockpit" else "bridge"}.get(
            (e.name or "").split(".")[0]
        )
        hint = f"pip install 'drivelab[{extra}]'" if extra else "reinstall drivelab with its extras (make install-test)"
        print(f"drivelab {args.command}: error: this needs the Python package {e.name!r}, which is not installed: {hint}", file=sys.stderr)
        return 2
    except (DrivelabError, ValueError, OSError) as e:
        print(f"drivelab {args.command}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"drivelab {args.command}: interrupted", file=sys.stderr)
        return 130
    finally:
        if previous is not _NOT_INSTALLED:
            signal.signal(signal.SIGTERM, signal.SIG_DFL if previous is None else previous)


_NOT_INSTALLED = object()


def _exit_on_sigterm() -> object:
    """``kill`` raises SystemExit(143) in the main thread, so that ``finally`` blocks run (worker pools are
    terminated, partial files closed) instead of the process vanishing; returns the handler it replaced
    (None: one not installed from Python), or ``_NOT_INSTALLED`` off the main thread, where signals cannot be handled."""

    def handler(signum: int, frame: object) -> None:
        raise SystemExit(128 + signum)

    if threading.current_thread() is not threading.main_thread():
        return _NOT_INSTALLED
    return signal.signal(signal.SIGTERM, handler)
