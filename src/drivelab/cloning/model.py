"""PilotNet, as in the Udacity behavioral-cloning projects: 252,219 parameters on 66×200×3 YUV.

Normalisation (x / 127.5 − 1) is inside the model, so it takes uint8 images (N, 3, 66, 200)
as they come from preprocessing. ELU activations, dropout 0.5 after the convolutions, valid
padding; an optional second output for throttle.

``branches > 1`` is the branched network of Conditional Imitation Learning (Codevilla et al., 2018):
the convolutional trunk is shared and each high-level command has its own fully-connected head;
``forward(x, command_index)`` gives each sample its command's head. With one branch the network,
its parameter names and its seeded initialisation are the plain PilotNet's.
"""

from __future__ import annotations

import torch
from torch import nn

INPUT_SHAPE = (3, 66, 200)


class PilotNet(nn.Module):
    def __init__(self, outputs: int = 1, dropout: float = 0.5, branches: int = 1) -> None:
        super().__init__()
        if outputs not in (1, 2):
            raise ValueError(f"outputs must be 1 (steering) or 2 (steering, throttle), got {outputs}")
        if not isinstance(branches, int) or branches < 1:
            raise ValueError(f"branches must be an integer >= 1 (one head per command), got {branches!r}")
        self.outputs, self.branches = outputs, branches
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
        if branches == 1:
            self.head = _head(outputs)  # today's parameter names ("head.1.weight", ...): existing weights load
        else:
            self.heads = nn.ModuleList(_head(outputs) for _ in range(branches))

    def forward(self, x: torch.Tensor, command_index: torch.Tensor | None = None) -> torch.Tensor:
        """x: (N, 3, 66, 200), uint8 or float in [0, 255] -> (N, outputs); ``command_index`` (N,) long selects each
        sample's branch (required with branches, ignored without)."""
        if self.branches == 1:
            return self.head(self.features(x.float() / 127.5 - 1.0))
        if command_index is None:
            raise ValueError(f"a PilotNet with {self.branches} branches needs each sample's command index")
        every = self.all_branches(x)
        pick = command_index.to(torch.long).view(-1, 1, 1).expand(-1, 1, self.outputs)
        return every.gather(1, pick).squeeze(1)

    def all_branches(self, x: torch.Tensor) -> torch.Tensor:
        """Every branch's outputs: (N, branches, outputs) (the ONNX export's, flattened to (N, branches · outputs))."""
        f = self.features(x.float() / 127.5 - 1.0)
        if self.branches == 1:
            return self.head(f)[:, None]
        return torch.stack([head(f) for head in self.heads], dim=1)

    def feature_vector(self, x: torch.Tensor) -> torch.Tensor:
        """The 1152 convolutional features (for agents that reuse a cloned network's features)."""
        return torch.flatten(self.features(x.float() / 127.5 - 1.0), 1)


def _head(outputs: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Flatten(),
        nn.Linear(64 * 1 * 18, 100),
        nn.ELU(),
        nn.Linear(100, 50),
        nn.ELU(),
        nn.Linear(50, 10),
        nn.ELU(),
        nn.Linear(10, outputs),
    )


def parameter_count(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())
