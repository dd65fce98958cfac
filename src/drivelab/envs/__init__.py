"""Gymnasium environments (registered as ``drivelab/...`` when :mod:`drivelab` is imported).

- :mod:`~drivelab.envs.config`: :class:`EnvConfig`, one frozen dataclass per env;
- :mod:`~drivelab.envs.actions`: action types → :class:`drivelab.types.Controls`;
- :mod:`~drivelab.envs.observations`: observation types (camera, flatten, state, waypoints);
- :mod:`~drivelab.envs.rewards`: the reward as named, weighted terms;
- :mod:`~drivelab.envs.drive` (``drivelab/Drive-v0``) and :mod:`~drivelab.envs.lane_follow` (``drivelab/LaneFollow-v0``).
"""

from drivelab.envs.actions import ContinuousAction, DiscreteAction
from drivelab.envs.config import EnvConfig
from drivelab.envs.drive import DriveEnv
from drivelab.envs.lane_follow import LaneFollowEnv, lane_follow_config
from drivelab.envs.rewards import RewardConfig

__all__ = ["ContinuousAction", "DiscreteAction", "DriveEnv", "EnvConfig", "LaneFollowEnv", "RewardConfig", "lane_follow_config"]
