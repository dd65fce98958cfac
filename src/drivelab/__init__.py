"""drivelab: camera-based autonomous driving on an ordinary computer.

An embedded simulator (procedural tracks, a bicycle-model car, a three-camera rig) exposed as
gymnasium environments, Udacity-format recordings, behavioral cloning and deep RL.
"""

from __future__ import annotations

from typing import Any

__version__ = "0.1.0"

ENV_ID = "drivelab/Drive-v0"


def _register() -> None:
    import gymnasium

    if ENV_ID not in gymnasium.registry:
        gymnasium.register(id=ENV_ID, entry_point="drivelab.envs.drive:DriveEnv", max_episode_steps=6000)


def make(env_id: str = ENV_ID, **kwargs: Any) -> Any:
    """``gymnasium.make`` for drivelab's environments, e.g. ``drivelab.make(track=3)``."""
    import gymnasium

    _register()
    return gymnasium.make(env_id, **kwargs)


_register()
