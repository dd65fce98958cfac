"""The trainer's shortcuts — DQN's lean predict and gradient step, the copy-light vectorised env — compute what
Stable-Baselines3's own code computes, to the bit (timings: benchmarks/rl_speed.py)."""

import copy

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from stable_baselines3 import DQN
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

from drivelab.rl.agents import DQNConfig, agent_spec
from drivelab.rl.dqn import build_model
from drivelab.rl.envs import env_factory, in_process_vec_env
from drivelab.sim.world import WorldConfig

SPEC = agent_spec("dqn-avoid")  # waypoints, obstacles and state: the vector observations the shortcuts apply to
SMALL = DQNConfig(buffer_size=2_000, learning_starts=50, net_arch=(64, 64), learning_rate=1e-3, train_freq=1)


@pytest.fixture(autouse=True)
def one_torch_thread():
    """As the trainer runs its learner (two threads on two shared cores are many times slower)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def _model(steps: int = 200):
    env = in_process_vec_env([env_factory(SPEC, None, 0, 0, world=WorldConfig(scenery=False))])
    model = build_model(SPEC, env, 0, SMALL)
    model.learn(steps)
    return model, env


def _same(a, b) -> bool:
    if isinstance(a, dict):  # Monitor's episode record holds its wall time ("t"): not a result
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a if k != "t")
    if isinstance(a, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, np.ndarray):
        return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()
    return a == b


def test_lean_predict_draws_and_acts_as_sb3s_dqn_predict():
    model, env = _model()
    obs = env.reset()
    for deterministic, eps in ((True, 0.0), (False, 0.0), (False, 0.5), (False, 1.0)):
        model.exploration_rate = eps
        runs = []
        for predict in (model.predict, lambda o, deterministic: DQN.predict(model, o, deterministic=deterministic)):
            np.random.seed(1)
            model.action_space.seed(1)
            runs.append([predict(obs, deterministic=deterministic)[0] for _ in range(40)])
        assert _same(runs[0], runs[1])
    unbatched = {k: v[0] for k, v in obs.items()}  # not a batch: SB3's own predict
    assert model.predict(unbatched, deterministic=True)[0].shape == ()


def _sb3_gradient_steps(model, n: int, batch_size: int = 32) -> None:
    """DoubleDQN.train as it was: SB3's replay sample and networks, torch's clip_grad_norm_."""
    model.policy.set_training_mode(True)
    for _ in range(n):
        data = model.replay_buffer.sample(batch_size)
        with torch.no_grad():
            next_a = model.q_net(data.next_observations).argmax(dim=1, keepdim=True)
            next_q = torch.gather(model.q_net_target(data.next_observations), 1, next_a)
            target = data.rewards + (1 - data.dones) * model.gamma * next_q
        q = torch.gather(model.q_net(data.observations), 1, data.actions.long())
        loss = F.smooth_l1_loss(q, target)
        model.policy.optimizer.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.policy.parameters(), model.max_grad_norm)
        model.policy.optimizer.step()


def test_lean_gradient_steps_equal_sb3s_to_the_bit():
    model, _ = _model()
    assert model._vector_replay() is not None  # the fast sampling applies to these observations
    weights, moments = copy.deepcopy(model.policy.state_dict()), copy.deepcopy(model.policy.optimizer.state_dict())
    rng = np.random.get_state()
    model.max_grad_norm = 0.12  # about half the steps clip (norms 0.02-0.5 here): both branches of clip_grad_norm
    after = []
    for steps in (lambda: model.train(60, 32), lambda: _sb3_gradient_steps(model, 60)):
        model.policy.load_state_dict(weights)
        model.policy.optimizer.load_state_dict(copy.deepcopy(moments))  # load_state_dict adopts the tensors it is given
        np.random.set_state(rng)
        steps()
        after.append([p.detach().clone() for p in model.policy.parameters()] + [np.random.randint(1 << 30)])
    assert all(torch.equal(a, b) if isinstance(a, torch.Tensor) else a == b for a, b in zip(*after, strict=True))
    assert not torch.equal(after[0][0], weights["q_net.q_net.0.weight"])  # it did train


@pytest.mark.parametrize("other", ["dummy", "subprocesses"])
def test_in_process_vec_env_steps_as_sb3s(other):
    fns = [env_factory(SPEC, None, 5, i, world=WorldConfig(scenery=False)) for i in range(2)]
    if other == "dummy":
        lean, sb3 = in_process_vec_env(fns), DummyVecEnv(fns)
    else:  # several envs of ground truth run in this process, their rewards in float64 as SubprocVecEnv's
        lean, sb3 = in_process_vec_env(fns, np.float64), SubprocVecEnv(fns, start_method="forkserver")
    try:
        assert _same(lean.reset(), sb3.reset())
        rng = np.random.default_rng(0)
        ended = 0
        for _ in range(300):
            actions = rng.integers(0, SPEC_ACTIONS, size=2)
            a, b = lean.step(actions), sb3.step(actions)
            assert _same(list(a), list(b))
            ended += int(a[2].sum())
        assert ended >= 2  # episodes ended, so terminal observations and resets were compared too
    finally:
        sb3.close()


SPEC_ACTIONS = 18  # dqn-avoid's 9 steering values x 2 cruise speeds


def test_greedy_action_of_one_observation_is_the_online_networks_argmax():
    model, env = _model()
    rng = np.random.default_rng(0)
    for _ in range(30):
        obs = {k: (v[0] + rng.normal(0, 0.5, v[0].shape)).astype(np.float32) for k, v in env.reset().items()}
        with torch.no_grad():
            tensor, _ = model.policy.obs_to_tensor(obs)
            assert model.greedy_action(obs) == int(model.q_net(tensor).argmax(dim=1)[0])
