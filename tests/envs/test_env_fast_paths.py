"""LaneFollow-v0's step, with its shortcuts (obstacles worked out once a ground truth, lazy worlds, cheaper clips and
action indices), repeats itself by seed and observes what a fresh observation of the same ground truth sees."""

import numpy as np

from drivelab.envs.actions import CruiseAction, DiscreteAction
from drivelab.envs.observations import STATE_HIGH, StateObservation, WaypointsObservation, observe
from drivelab.rl.agents import agent_spec
from drivelab.rl.envs import make_lane_follow
from drivelab.sim import avoidance


def _same(a, b) -> bool:
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, (tuple, list)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, np.ndarray):
        return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()
    return a == b or (a != a and b != b)  # NaN == NaN here


def _rollout(steps: int, check_observations: bool = False) -> tuple[list, int]:
    env = make_lane_follow(agent_spec("dqn-avoid"))  # waypoints, obstacles and state; scenarios, the passing zone
    u = env.unwrapped
    out, seen_obstacles = [env.reset(seed=3)], 0
    env.action_space.seed(3)
    for _ in range(steps):
        step = env.step(env.action_space.sample())
        out.append(step)
        if check_observations:  # a fresh observation of the same ground truth: obstacles_ahead worked out again
            avoidance._LAST_AHEAD = None
            fresh = observe(u.observation_type, {}, u.sim.ground_truth, u.sim.track, u.sim.scenario)
            assert _same(step[0], fresh)
            seen_obstacles += int(step[0]["obstacles"][0] == 1.0)
        if step[2] or step[3]:
            out.append(env.reset())
    return out, seen_obstacles


def test_seeded_rollouts_repeat_and_observe_what_a_fresh_observation_sees():
    a, seen = _rollout(700, check_observations=True)
    b, _ = _rollout(700)
    assert seen > 20  # obstacles were in view, so the passing zone's answer was the observation's
    assert len(a) == len(b) and _same(a, b)


def test_cheap_clips_and_action_indices_equal_numpys():
    rng = np.random.default_rng(0)
    for v in ([1.0, -25.0, 4.0], [np.nan, 0.0, -np.inf], [-0.0, 19.999, 3.2]):

        class GT:
            speed_mps, lateral_offset_m, heading_error_rad = v

        s = np.array(v, np.float32)
        assert _same(StateObservation().observe({}, GT, None), np.clip(s, -STATE_HIGH, STATE_HIGH))

    class Track:
        def waypoints(self, *a):
            return rng.normal(0, 150, (10, 2))

    class G:
        x_m = y_m = yaw_rad = s_m = 0.0

    wp = WaypointsObservation()
    for _ in range(5):
        state = rng.bit_generator.state
        got = wp.observe({}, G, Track())
        rng.bit_generator.state = state
        assert _same(got, np.clip(Track().waypoints().reshape(-1), -100.0, 100.0).astype(np.float32))
    for act in (DiscreteAction(), CruiseAction(speeds_mps=(2.0, 4.0))):
        for i in range(act.n):
            assert act.to_controls(np.int64(i), 3.0) == act.to_controls(np.array([i]), 3.0) == act.to_controls(i, 3.0)
