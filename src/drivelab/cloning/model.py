"""PilotNet, as in the Udacity behavioral-cloning projects: 252,219 parameters on 66×200×3 YUV.

Normalisation (x / 127.5 − 1) is inside the model, so it takes uint8 images (N, 3, 66, 200)
as they come from preprocessing. ELU activations, dropout 0.5 after the convolutions, valid
padding; an optional second output for throttle.
"""

from __future__ import annotations

import torch
from torch import nn

INPUT_SHAPE = (3, 66, 200)


class PilotNet(nn.Module):
    def __init__(self, outputs: int = 1, dropout: float = 0.5) -> None:
        super().__init__()
        if outputs not in (1, 2):
            raise ValueError(f"outputs must be 1 (steering) or 2 (steering, throttle), got {outputs}")
        self.outputs = outputs
        self.features = nn.Sequential(
            nn.Conv2d(3, 24, 5, stride=2),
            nn.ELU(),
            nn.Conv2d(24, 36, 5, stride=2),
            nn.ELU(),
            nn.Conv2d(36, 48, 5, stride=2),
            nn.ELU(),
            nn.Conv2d(48, 64, 3),
            nn.ELU(),
            nn.Conv2d(64, 64, 3),
            nn.ELU(),
            nn.Dropout(dropout),
        )
        self.head = nn.Sequential(
            nn.Flatten(),
            nn.Linear(64 * 1 * 18, 100),
            nn.ELU(),
            nn.Linear(100, 50),
            nn.ELU(),
            nn.Linear(50, 10),
            nn.ELU(),
            nn.Linear(10, outputs),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x: (N, 3, 66, 200), uint8 or float in [0, 255] -> (N, outputs)."""
        x = x.float() / 127.5 - 1.0
        return self.head(self.features(x))

    def feature_vector(self, x: torch.Tensor) -> torch.Tensor:
        """The 1152 convolutional features (for agents that reuse a cloned network's features)."""
        return torch.flatten(self.features(x.float() / 127.5 - 1.0), 1)


def parameter_count(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())
