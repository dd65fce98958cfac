"""Stable-Baselines3 feature extractors: the paper's DQN-CNN trunk, a cloned PilotNet's trunk, and vectors.

SB3 hands an extractor its observation already preprocessed: images (uint8, HWC at the env)
as float CHW in [0, 1], other Boxes as float. Each extractor sizes its output with a dummy
forward pass, so no layer size is hard-coded.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn

from drivelab.errors import ConfigError

#: divisors that bring each vector part to about [-1, 1]: state (v m/s, d m, φ rad), waypoints (m), curvature (1/m)
#: obstacles: per obstacle (present, ahead m, lateral m, half width m, speed m/s), repeated for each one
VECTOR_SCALES = {"state": (10.0, 1.0, 0.5), "waypoints": 20.0, "flatten": 1.0, "curvature": 0.05, "obstacles": (1.0, 20.0, 2.0, 1.0, 5.0)}


def _vector_keys(space: gym.spaces.Dict) -> list[str]:
    return [k for k, s in space.spaces.items() if len(s.shape) == 1]


class _Scaled(nn.Module):
    """Concatenate the vector parts of a Dict observation, each divided by its scale."""

    def __init__(self, space: gym.spaces.Dict) -> None:
        super().__init__()
        self.keys = _vector_keys(space)
        scales = []
        for k in self.keys:
            n = space.spaces[k].shape[0]
            s = VECTOR_SCALES.get(k, 1.0)
            per = np.asarray(s, np.float32).reshape(-1)
            if n % per.size:
                raise ConfigError(f"the scales of {k!r} ({per.size} values) do not divide its {n} values")
            scales.append(np.tile(per, n // per.size))  # one value for all, or one per item of a repeated record
        self.register_buffer("scale", torch.as_tensor(np.concatenate(scales) if scales else np.zeros(0, np.float32)))
        self.size = int(self.scale.numel())

    def forward(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        if not self.keys:
            return next(iter(obs.values())).new_zeros((next(iter(obs.values())).shape[0], 0))
        return torch.cat([obs[k].float().flatten(1) for k in self.keys], dim=1) / self.scale


class VectorExtractor(BaseFeaturesExtractor):
    """Waypoints / flattened image / state, scaled and concatenated (the fully connected layers follow in the policy)."""

    def __init__(self, observation_space: gym.spaces.Dict) -> None:
        if not isinstance(observation_space, gym.spaces.Dict):
            raise ConfigError(f"VectorExtractor needs a Dict observation space, got {observation_space}")
        scaled = _Scaled(observation_space)
        super().__init__(observation_space, features_dim=scaled.size)
        self.vectors = scaled

    def forward(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        return self.vectors(obs)


def paper_cnn_strides(height_px: int, width_px: int) -> tuple[int, int, int]:
    """Strides of the three convolutions (7×7, 5×5, 3×3) for an input size (the paper gives no strides).

    ≤ 320 px on the short side: (4, 2, 1), the first stride of Nature DQN: 84×84 → 20 → 8 → 6,
    avg-pooled to 3×3×64 (a DQN step with batch 32 takes 157 ms on one busy core; (2, 2, 1), 8×8×64,
    took 593 ms); dqn-cnn's 64×64 → 15 → 6 → 4 → 2×2×64 (38 ms vs 53 ms at 84×84, benchmarks/cnn_step_cost.py);
    larger (the paper's 640×480): (4, 4, 2) → 480×640 → 118×159 → 29×39 → 14×19 → 7×9.
    """
    short = min(height_px, width_px)
    if short <= 320:
        return (4, 2, 1)
    return (4, 4, 2)


class PaperCNN(BaseFeaturesExtractor):
    """The paper's DQN-CNN trunk: 3 conv layers of 64 filters 7×7, 5×5, 3×3, ReLU, 2×2 average pooling,
    flattened and concatenated with the driving features (v, d, φ) (and any other vector part).

    Takes a Dict with ``image`` (and ``state``), or a bare image Box (CarRacing-v3).
    """

    def __init__(self, observation_space: gym.spaces.Space) -> None:
        dict_space = observation_space if isinstance(observation_space, gym.spaces.Dict) else None
        img_space = dict_space.spaces["image"] if dict_space is not None else observation_space
        if len(img_space.shape) != 3:
            raise ConfigError(f"PaperCNN needs an image observation (C, H, W), got {img_space}")
        c, h, w = img_space.shape
        s1, s2, s3 = paper_cnn_strides(h, w)
        cnn = nn.Sequential(
            nn.Conv2d(c, 64, 7, stride=s1),
            nn.ReLU(),
            nn.Conv2d(64, 64, 5, stride=s2),
            nn.ReLU(),
            nn.Conv2d(64, 64, 3, stride=s3),
            nn.ReLU(),
            nn.AvgPool2d(2),
            nn.Flatten(),
        )
        with torch.no_grad():
            n_flat = int(cnn(torch.zeros(1, c, h, w)).shape[1])
        vectors = _Scaled(dict_space) if dict_space is not None else None
        super().__init__(observation_space, features_dim=n_flat + (vectors.size if vectors else 0))
        self.cnn, self.vectors, self.strides = cnn, vectors, (s1, s2, s3)

    def forward(self, obs: torch.Tensor | dict[str, torch.Tensor]) -> torch.Tensor:
        if isinstance(obs, dict):
            return torch.cat([self.cnn(obs["image"]), self.vectors(obs)], dim=1)  # type: ignore[misc]
        return self.cnn(obs)


class PilotNetTrunk(BaseFeaturesExtractor):
    """A cloned PilotNet's convolutional trunk (1152 features) on its own input (66×200 YUV, see
    :class:`drivelab.rl.envs.PilotNetInput`), concatenated with the driving features.

    ``pretrained``: a model folder from ``drivelab train`` whose trunk weights are loaded (None: the
    weights come from a checkpoint). ``freeze``: keep the trunk fixed (eval mode, no gradients) or fine-tune it.
    """

    def __init__(self, observation_space: gym.spaces.Dict, pretrained: str | None = None, freeze: bool = True) -> None:
        from drivelab.cloning.model import PilotNet
        from drivelab.cloning.train import load_model

        net = load_model(pretrained)[0] if pretrained else PilotNet()
        trunk = net.features
        c, h, w = observation_space.spaces["image"].shape
        with torch.no_grad():
            n_flat = int(torch.flatten(trunk.eval()(torch.zeros(1, c, h, w)), 1).shape[1])
        vectors = _Scaled(observation_space)
        super().__init__(observation_space, features_dim=n_flat + vectors.size)
        self.trunk, self.vectors, self.freeze = trunk, vectors, freeze
        if freeze:
            for p in self.trunk.parameters():
                p.requires_grad_(False)

    def train(self, mode: bool = True) -> PilotNetTrunk:
        super().train(mode)
        if self.freeze:
            self.trunk.eval()  # dropout off: a frozen trunk gives the same features in training and driving
        return self

    def forward(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        x = obs["image"] * 2.0 - 1.0  # SB3 gives [0, 1]; PilotNet normalises x / 127.5 − 1
        return torch.cat([torch.flatten(self.trunk(x), 1), self.vectors(obs)], dim=1)


EXTRACTORS: dict[str, type[BaseFeaturesExtractor]] = {"vector": VectorExtractor, "paper_cnn": PaperCNN, "pilotnet": PilotNetTrunk}
