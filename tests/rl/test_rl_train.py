import json
import shutil

import numpy as np
import pytest

from drivelab.errors import ConfigError, FileFormatError, IncompatibleModelError, MissingFileError, UnknownNameError
from drivelab.rl.agents import agent_spec
from drivelab.rl.envs import make_lane_follow
from drivelab.rl.learning_curve import read_curve
from drivelab.rl.options import TrainOptions
from drivelab.rl.pilot import PILOT_KIND, RLPilot
from drivelab.rl.qlearning import StateGrid
from drivelab.rl.train import train
from drivelab.sim.simulator import Simulator
from drivelab.sim.world import WorldConfig
from drivelab.types import Observation

EASY = (("track", 3), ("world", WorldConfig(scenery=False)))


def pilot_checkpoint(run):
    from drivelab.rl.runfolder import default_checkpoint

    return default_checkpoint(run)


def _greedy_return(pilot_fn, episodes=3):
    env = make_lane_follow(agent_spec("qlearning"), track=3, world=WorldConfig(scenery=False))
    total = []
    for ep in range(episodes):
        obs, _ = env.reset(seed=100 + ep)
        ret, done = 0.0, False
        while not done:
            obs, r, term, trunc, _ = env.step(pilot_fn(obs))
            ret, done = ret + r, term or trunc
        total.append(ret)
    return float(np.mean(total))


def test_short_qlearning_run_beats_a_random_policy_and_drives_in_the_evaluator(tmp_path):
    out = tmp_path / "q"
    state = train(
        TrainOptions(
            agent="qlearning",
            out=out,
            steps=12_000,
            n_envs=1,
            seed=0,
            progress=False,
            env_overrides=EASY,
            eval_every=6_000,
            val_tracks=(9990,),
            val_max_seconds=3.0,
        )
    )
    assert state["num_timesteps"] == 12_000
    assert (out / "best" / "qtable.safetensors").is_file() and pilot_checkpoint(out) == "best"  # validated at 6k and 12k
    rows = read_curve(out / "learning_curve.csv")
    assert rows and (out / "learning_curve.png").stat().st_size > 10_000
    rng = np.random.default_rng(0)
    random_return = _greedy_return(lambda obs: int(rng.integers(18)))
    pilot = RLPilot(out)
    assert PILOT_KIND.recognizes(out) and pilot.name == "q"

    sim = Simulator(3)

    def pilot_fn(obs):  # drive the env through the pilot's own observation path
        return pilot._policy(obs)

    learned_return = _greedy_return(pilot_fn)
    assert learned_return > random_return + 20, (learned_return, random_return)
    gt = sim.reset(s_m=10.0)
    c = pilot.act(Observation(frames={}, speed_mps=gt.speed_mps, time_s=0.0, ground_truth=gt, track=sim.track))
    assert 0.0 <= c.throttle <= 1.0 and -1.0 <= c.steering <= 1.0

    from safetensors.numpy import save_file  # an untrained table: the pilot breaks the ties at random, not always action 0

    save_file({"q": np.zeros((StateGrid.of(pilot.spec.hyper).n_states, 18))}, str(out / "checkpoint" / "qtable.safetensors"))
    blank = RLPilot(out, checkpoint="checkpoint")
    obs = {"state": np.array([4.0, 0.0, 0.0], np.float32), "curvature": np.array([0.0], np.float32)}
    assert len({int(blank._policy(obs)) for _ in range(30)}) > 5


def test_checkpoint_resume_keeps_the_step_count_and_the_exploration_schedule(tmp_path, monkeypatch):
    import tempfile

    import torch._dynamo  # noqa: F401 - torch's first optimizer imports it, which makes its cache folder in the temp dir

    system_tmp = tmp_path / "system_tmp"  # where SB3's default logger would create SB3-<date> folders
    system_tmp.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(system_tmp))
    monkeypatch.delenv("SB3_LOGDIR", raising=False)
    out = tmp_path / "dqn"
    kw = dict(
        agent="dqn-waypoints",
        out=out,
        steps=1200,
        n_envs=1,
        seed=1,
        progress=False,
        buffer_size=2000,
        checkpoint_every=500,
        env_overrides=EASY,
        eval_every=0,
    )
    state = train(TrainOptions(**kw, stop_after=500))
    assert state["num_timesteps"] == 500
    saved = json.loads((out / "checkpoint" / "state.json").read_text())
    assert saved["num_timesteps"] == 500 and saved["n_calls"] == 500 and (out / "checkpoint" / "replay.npz").exists()
    # linear ε from 1.0 to 0.05 over 30 % of the 1200 steps; measured after step 500 of 1200 it is at its floor
    expected = 1.0 + (0.05 - 1.0) * min(499 / (0.3 * 1200), 1.0)
    assert saved["exploration_rate"] == pytest.approx(expected, abs=0.01)
    with pytest.raises(ConfigError, match="already holds a run; use --resume"):
        train(TrainOptions(**kw))
    state = train(TrainOptions(**kw, resume=True))
    assert state["num_timesteps"] == 1200
    saved = json.loads((out / "checkpoint" / "state.json").read_text())
    assert saved["n_calls"] == 1200 and saved["exploration_rate"] == pytest.approx(0.05)
    steps = [int(r["env_steps"]) for r in read_curve(out / "learning_curve.csv")]
    assert steps == sorted(steps) and steps[-1] > 500  # one curve across the interruption
    assert list(system_tmp.iterdir()) == []  # nothing written outside the run folder

    # a checkpoint whose observation space does not match the agent is refused clearly
    meta = json.loads((out / "run.json").read_text())
    meta["env_kwargs"]["waypoints"] = 5
    (out / "run.json").write_text(json.dumps(meta))
    with pytest.raises(IncompatibleModelError, match="observation space"):
        RLPilot(out)
    with pytest.raises(IncompatibleModelError, match="cannot resume: the run was trained with env_kwargs"):
        train(TrainOptions(**{**kw, "steps": 1500}, resume=True))


def test_bad_agent_missing_and_foreign_run_folders_give_clear_errors(tmp_path):
    with pytest.raises(UnknownNameError, match="unknown agent 'dqn-lidar'; valid: .*dqn-cnn, dqn-flatten, dqn-pre-cnn"):
        train(TrainOptions(agent="dqn-lidar", out=tmp_path / "x"))
    with pytest.raises(MissingFileError, match="no such RL run folder"):
        RLPilot(tmp_path / "nothing")
    with pytest.raises(MissingFileError, match="no such RL run folder"):
        train(TrainOptions(agent="qlearning", out=tmp_path / "nothing", resume=True))
    foreign = tmp_path / "model"
    foreign.mkdir()
    (foreign / "model.json").write_text("{}")
    with pytest.raises(MissingFileError, match="not an RL run folder: run.json is missing"):
        RLPilot(foreign)
    assert not PILOT_KIND.recognizes(foreign)
    (foreign / "run.json").write_text(json.dumps({"format": "something-else"}))
    with pytest.raises(FileFormatError, match="not a drivelab RL run"):
        RLPilot(foreign)
    with pytest.raises(ConfigError, match="needs --pretrained MODEL_DIR"):
        train(TrainOptions(agent="dqn-pre-cnn", out=tmp_path / "p"))
    shutil.rmtree(foreign)


def _tiny_cloned_model(folder):
    import torch
    from safetensors.torch import save_file

    from drivelab.cloning.model import PilotNet
    from drivelab.data.preprocess import PreprocessConfig

    folder.mkdir()
    torch.manual_seed(0)
    save_file(PilotNet().state_dict(), str(folder / "model.safetensors"))
    card = {
        "format": "drivelab-pilotnet",
        "format_version": 1,
        "architecture": {"name": "PilotNet", "outputs": 1},
        "label": "steering",
        "preprocess": PreprocessConfig().to_dict(),
        "camera": None,
    }
    (folder / "model.json").write_text(json.dumps(card))
    return folder


def test_pre_cnn_with_a_frozen_trunk_stores_its_features_and_the_pilot_computes_the_same(tmp_path):
    model = _tiny_cloned_model(tmp_path / "cloned")
    out = tmp_path / "pre"
    kw = dict(
        agent="dqn-pre-cnn",
        out=out,
        steps=120,
        n_envs=1,
        seed=0,
        progress=False,
        buffer_size=500,
        checkpoint_every=60,
        env_overrides=EASY,
        eval_every=0,
    )
    state = train(TrainOptions(**kw, pretrained=str(model), stop_after=60))
    meta = json.loads((out / "run.json").read_text())
    assert meta["observation_space"]["pilotnet"]["shape"] == [1152] and "image" not in meta["observation_space"]
    assert state["replay_bytes"] < 500 * 2 * 1152 * 4 * 1.1  # features, not 66×200 images
    shutil.rmtree(model)  # the run keeps its own copy of the trunk
    assert train(TrainOptions(**kw, resume=True))["num_timesteps"] == 120
    pilot = RLPilot(out)
    env = make_lane_follow(agent_spec("dqn-pre-cnn"), features_from=str(out / "pretrained"), track=3, world=WorldConfig(scenery=False))
    obs, _ = env.reset(seed=0)
    sim = env.unwrapped.sim
    frame = sim.render_camera("center")
    gt = sim.ground_truth
    rebuilt = pilot._trunk.observe({"image": frame, "state": obs["state"]})
    assert np.allclose(rebuilt["pilotnet"], obs["pilotnet"], atol=1e-5)
    c = pilot.act(Observation(frames={"center": frame}, speed_mps=gt.speed_mps, time_s=0.0, ground_truth=gt, track=sim.track))
    assert -1.0 <= c.steering <= 1.0
