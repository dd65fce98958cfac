"""Ray, imported and started the one way drivelab does it: a local instance on loopback only, or a cluster joined.

Ray is an extra (``pip install -e '.[ray]'``), imported only here and where a backend or a sweep runs on it. A local
instance is Ray's single-machine mode: its processes talk over 127.0.0.1 and none listens on the machine's network
address (Ray has no authentication: a process that reaches its ports can run code). Ray reads that mode from the
environment when it is first imported, so a local start sets it then, and for a Ray imported earlier with clusters on,
switches it in Ray's constants before starting.
"""

from __future__ import annotations

import logging
import os
import sys
from typing import Any

RAY_HINT = "pip install -e '.[ray]'"
#: Ray's single-machine mode: its nodes use 127.0.0.1, not the machine's network address (read when ray is imported)
RAY_LOOPBACK_ENV = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"


def local_cpus() -> int:
    """The CPUs this process may run on (a local instance's default)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def import_ray(local: bool = False) -> Any:
    """Ray, or an ImportError that says how to install it. ``local``: for a local instance (kept on loopback)."""
    if local and "ray" not in sys.modules:
        os.environ[RAY_LOOPBACK_ENV] = "0"
    try:
        import ray
    except ImportError as e:
        raise ImportError(f"Ray is not installed ({e}): {RAY_HINT}") from None
    return ray


def init_ray(address: str | None = None, num_cpus: int | None = None) -> Any:
    """Join the cluster at ``address``, or start a local instance of ``num_cpus`` (default: this process's CPUs) on
    loopback, never joining a cluster someone else started on this machine; quiet (no dashboard, workers' logs kept to
    them). Returns the ray module."""
    ray = import_ray(local=not address)
    kwargs: dict[str, Any] = {"logging_level": logging.WARNING, "log_to_driver": False}
    if address:
        ray.init(address=address, **kwargs)
        return ray
    from ray._private import ray_constants

    was = ray_constants.ENABLE_RAY_CLUSTER
    ray_constants.ENABLE_RAY_CLUSTER = False  # a ray imported before this call, with clusters on: loopback all the same
    try:
        ray.init(address="local", num_cpus=num_cpus or local_cpus(), include_dashboard=False, **kwargs)
    finally:
        ray_constants.ENABLE_RAY_CLUSTER = was  # the instance has its addresses; a later join in this process is not bent
    return ray
