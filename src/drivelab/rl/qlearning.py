"""Tabular Q-learning (the paper's §5.1) on a discretised (d, φ, κ, v) state.

The state is the paper's driving features (v, d, φ) plus the lane's curvature κ a few metres
ahead (the ``curvature`` observation): without κ one state holds both a straight and a bend,
and no single action is right for both.

The Bellman update, for a transition (s, a, r, s', terminated)::

    target = r                                 if s' is terminal (off the lane, off the road, a collision, the lap done)
           = r + γ · max_a' Q(s', a')          otherwise (a time-limit truncation is not terminal)
    Q(s, a) ← Q(s, a) + α · (target − Q(s, a))
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from drivelab.rl.agents import QLearningConfig


def bellman_update(q: np.ndarray, s: int, a: int, r: float, s_next: int, terminated: bool, alpha: float, gamma: float) -> float:
    """One Q-learning update of ``q`` (states × actions) in place; returns the TD error."""
    target = r if terminated else r + gamma * float(q[s_next].max())
    td = target - float(q[s, a])
    q[s, a] += alpha * td
    return td


def epsilon(config: QLearningConfig, step: int, total_steps: int) -> float:
    """ε of the linear schedule at ``step`` of ``total_steps``."""
    frac = min(step / max(config.eps_fraction * total_steps, 1.0), 1.0)
    return config.eps_start + frac * (config.eps_final - config.eps_start)


@dataclass(frozen=True)
class StateGrid:
    """Discretises the driving features (v, d, φ) and the curvature ahead κ by bin edges into one state index."""

    d_edges_m: tuple[float, ...]
    phi_edges_rad: tuple[float, ...]
    v_edges_mps: tuple[float, ...]
    kappa_edges_inv_m: tuple[float, ...] = ()  #: () = κ not in the state

    @classmethod
    def of(cls, config: QLearningConfig) -> StateGrid:
        return cls(tuple(config.d_edges_m), tuple(config.phi_edges_rad), tuple(config.v_edges_mps), tuple(config.kappa_edges_inv_m))

    @property
    def shape(self) -> tuple[int, int, int, int]:
        """Bins of (d, φ, κ, v)."""
        return (len(self.d_edges_m) + 1, len(self.phi_edges_rad) + 1, len(self.kappa_edges_inv_m) + 1, len(self.v_edges_mps) + 1)

    @property
    def n_states(self) -> int:
        return int(np.prod(self.shape))

    def index(self, state: np.ndarray, curvature: float = 0.0) -> int:
        """State index of (v m/s, d m, φ rad) and the curvature ahead (1/m, left +; ignored without κ bins)."""
        v, d, phi = (float(x) for x in np.asarray(state).reshape(-1)[:3])
        i = int(np.searchsorted(self.d_edges_m, d))
        j = int(np.searchsorted(self.phi_edges_rad, phi))
        c = int(np.searchsorted(self.kappa_edges_inv_m, curvature)) if self.kappa_edges_inv_m else 0
        k = int(np.searchsorted(self.v_edges_mps, v))
        _, nj, nc, nk = self.shape
        return ((i * nj + j) * nc + c) * nk + k

    def index_obs(self, obs: Mapping[str, Any]) -> int:
        """State index of a LaneFollow-v0 observation (``state`` and, when the grid bins κ, ``curvature``)."""
        if self.kappa_edges_inv_m and "curvature" not in obs:
            raise KeyError("this Q-learning grid bins the curvature ahead: the observation needs a 'curvature' part")
        kappa = float(np.asarray(obs["curvature"]).reshape(-1)[0]) if self.kappa_edges_inv_m else 0.0
        return self.index(obs["state"], kappa)


class QTable:
    """The Q-table and ε-greedy action choice.

    Ties between greedy actions are broken at random when given an RNG (training, and the RL pilot
    with its own seeded RNG), so a state never visited in training does not default to action 0
    (hard left); without an RNG the first best action is taken.
    """

    def __init__(self, n_states: int, n_actions: int) -> None:
        self.q = np.zeros((n_states, n_actions), np.float64)

    def greedy(self, s: int, rng: np.random.Generator | None = None) -> int:
        row = self.q[s]
        best = np.flatnonzero(row == row.max())
        return int(best[0] if rng is None or len(best) == 1 else rng.choice(best))

    def act(self, s: int, eps: float, rng: np.random.Generator) -> int:
        if rng.random() < eps:
            return int(rng.integers(self.q.shape[1]))
        return self.greedy(s, rng)
