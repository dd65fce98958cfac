"""drivelab: camera-based autonomous driving on an ordinary computer.

An embedded simulator (procedural tracks, a bicycle-model car, a three-camera rig) exposed as
gymnasium environments, Udacity-format recordings, behavioral cloning and deep RL.
"""

from __future__ import annotations

from typing import Any

__version__ = "0.2.0"

ENV_ID = "drivelab/Drive-v0"
LANE_FOLLOW_ID = "drivelab/LaneFollow-v0"
#: every registered id: (id, entry point, max_episode_steps)
ENV_IDS = ((ENV_ID, "drivelab.envs.drive:DriveEnv", 6000), (LANE_FOLLOW_ID, "drivelab.envs.lane_follow:LaneFollowEnv", None))


def _register() -> None:
    import gymnasium

    for env_id, entry_point, max_steps in ENV_IDS:  # LaneFollow-v0 truncates itself (time_limit_s, in simulated seconds)
        if env_id not in gymnasium.registry:
            gymnasium.register(id=env_id, entry_point=entry_point, max_episode_steps=max_steps)


def make(env_id: str = ENV_ID, **kwargs: Any) -> Any:
    """``gymnasium.make`` for drivelab's environments, e.g. ``drivelab.make(track=3)``."""
    import gymnasium

    _register()
    return gymnasium.make(env_id, **kwargs)


_register()
