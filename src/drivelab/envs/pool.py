"""A pool of prebuilt simulators, so that a random training track per episode costs no world build.

Building a track's world takes 0.4–2 s and ~170 MB; an RL env resets every few seconds. The
pool keeps ``size`` simulators of random training tracks (seeds 0–9989) and, every
``refresh_episodes`` draws, replaces the oldest by a new one — one build per
``refresh_episodes`` episodes instead of one per episode. Draws come from the env's
``np_random``, so a seeded env sees the same tracks in the same order.

The last ten training seeds, :data:`VALIDATION_TRACKS` (9990–9999), are never drawn: ``drivelab rl
train`` validates its policy on them to keep the best checkpoint, so they must be unseen by the
agent and yet not the held-out tracks (>= 10000) that the final evaluation reports.
"""

from __future__ import annotations

from collections import OrderedDict

import numpy as np

from drivelab.sim.simulator import SimConfig, Simulator
from drivelab.sim.track import TRAIN_SEED_LIMIT

#: training-range track seeds reserved for validation during RL training (never in the training pool)
VALIDATION_TRACKS: tuple[int, ...] = tuple(range(TRAIN_SEED_LIMIT - 10, TRAIN_SEED_LIMIT))
#: the training pool draws its tracks from seeds [0, POOL_SEED_LIMIT)
POOL_SEED_LIMIT = VALIDATION_TRACKS[0]


class SimulatorPool:
    def __init__(self, config: SimConfig, size: int, refresh_episodes: int, cache: int = 2) -> None:
        self.config, self.size, self.refresh_episodes = config, size, refresh_episodes
        self._pool: list[Simulator] = []
        self._draws = 0
        self._fixed: OrderedDict[int, Simulator] = OrderedDict()  # explicitly asked tracks, least recently used first
        self._cache = cache

    def random_training(self, rng: np.random.Generator) -> Simulator:
        """A simulator of a random training track."""
        self._draws += 1
        if len(self._pool) < max(self.size, 1):
            sim = Simulator(int(rng.integers(POOL_SEED_LIMIT)), self.config)
            self._pool.append(sim)
            return sim
        if self._draws % self.refresh_episodes == 0:
            self._pool.pop(0)
            self._pool.append(Simulator(int(rng.integers(POOL_SEED_LIMIT)), self.config))
        if self.size == 0:
            return self._pool[-1]
        return self._pool[int(rng.integers(len(self._pool)))]

    def track(self, seed: int) -> Simulator:
        """The simulator of track ``seed`` (the last few stay built)."""
        for sim in self._pool:
            if sim.track_seed == seed:
                return sim
        if seed in self._fixed:
            self._fixed.move_to_end(seed)
            return self._fixed[seed]
        sim = Simulator(seed, self.config)
        self._fixed[seed] = sim
        while len(self._fixed) > self._cache:
            self._fixed.popitem(last=False)
        return sim
