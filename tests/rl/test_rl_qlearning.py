import numpy as np
import pytest

from drivelab.rl.agents import QLearningConfig
from drivelab.rl.qlearning import QTable, StateGrid, bellman_update, epsilon


def test_bellman_update_moves_q_towards_the_target_and_masks_terminations_only():
    q = np.array([[0.0, 1.0], [2.0, 4.0]])
    td = bellman_update(q, s=0, a=0, r=1.0, s_next=1, terminated=False, alpha=0.5, gamma=0.9)
    assert td == pytest.approx(1.0 + 0.9 * 4.0) and q[0, 0] == pytest.approx(0.5 * (1.0 + 3.6))
    q2 = np.array([[0.0, 1.0], [2.0, 4.0]])
    bellman_update(q2, s=0, a=0, r=1.0, s_next=1, terminated=True, alpha=0.5, gamma=0.9)
    assert q2[0, 0] == pytest.approx(0.5)  # no bootstrap from a terminal state


def test_q_learning_converges_to_the_known_q_star_of_a_tiny_deterministic_mdp():
    # a chain 0 -> 1 -> 2 (terminal): action 1 moves right (reward 0, or 10 on reaching 2), action 0 stays (reward 1)
    gamma = 0.9

    def step(s, a):
        if a == 1:
            return s + 1, (10.0 if s + 1 == 2 else 0.0), s + 1 == 2
        return s, 1.0, False

    # Q*(1, 1) = 10; Q*(1, 0) = 1 + γ·10 = 10; Q*(0, 1) = 0 + γ·10 = 9; Q*(0, 0) = 1 + γ·Q*(0,·)max = 1 + 0.9·9.1 ...
    # solve the fixed point exactly: V(1) = max(10, 1 + γV(1)) = 10; V(0) = max(γV(1), 1 + γV(0)) = max(9, 1/(1-γ)=10) = 10
    q_star = np.array([[1 + gamma * 10, gamma * 10], [1 + gamma * 10, 10.0]])
    rng = np.random.default_rng(0)
    table = QTable(3, 2)
    for _ in range(20000):
        s = int(rng.integers(2))
        a = int(rng.integers(2))  # uniform behaviour: off-policy learning of Q*
        s2, r, term = step(s, a)
        bellman_update(table.q, s, a, r, s2, term, alpha=0.1, gamma=gamma)
    assert np.allclose(table.q[:2], q_star, atol=1e-3)


def test_state_grid_and_epsilon_schedule():
    cfg = QLearningConfig()
    grid = StateGrid.of(cfg)
    assert grid.shape == (8, 8, 7, 3) and grid.n_states == 8 * 8 * 7 * 3  # (d, φ, κ ahead, v)
    a = grid.index(np.array([6.0, 0.05, -0.01]))
    assert a != grid.index(np.array([6.0, -0.05, -0.01])) and 0 <= a < grid.n_states
    assert grid.index(np.array([6.0, 0.05, -0.01])) == a
    left, right = grid.index(np.array([4.0, 0.0, 0.0]), 0.03), grid.index(np.array([4.0, 0.0, 0.0]), -0.03)
    assert len({left, right, grid.index(np.array([4.0, 0.0, 0.0]))}) == 3  # a bend ahead is another state
    assert grid.index_obs({"state": np.array([4.0, 0.0, 0.0]), "curvature": np.array([0.03], np.float32)}) == left
    with pytest.raises(KeyError, match="curvature"):
        grid.index_obs({"state": np.array([4.0, 0.0, 0.0])})
    flat = StateGrid(cfg.d_edges_m, cfg.phi_edges_rad, cfg.v_edges_mps)  # without κ bins: the paper's (d, φ, v)
    assert flat.n_states == 8 * 8 * 3 and flat.index_obs({"state": np.array([4.0, 0.0, 0.0])}) == flat.index(np.array([4.0, 0.0, 0.0]))
    assert epsilon(cfg, 0, 1000) == 1.0 and epsilon(cfg, 500, 1000) == pytest.approx(0.05)
    assert epsilon(cfg, 250, 1000) == pytest.approx(0.525)


def test_greedy_ties_are_broken_at_random_with_an_rng_and_by_the_first_action_without():
    table = QTable(2, 18)
    table.q[1, [4, 9]] = 1.0
    rng = np.random.default_rng(0)
    picks = {table.greedy(0, rng) for _ in range(200)}
    assert len(picks) > 10  # an unvisited state does not default to action 0 (hard left)
    assert {table.greedy(1, rng) for _ in range(100)} == {4, 9} and table.greedy(0) == 0
