"""``drivelab rl train --env CarRacing-v3``: the same dqn-cnn code on gymnasium's CarRacing, and ``drivelab rl score``."""

import json
import math

import numpy as np
import pytest

from drivelab.cli import main
from drivelab.errors import ConfigError, IncompatibleModelError, MissingFileError
from drivelab.rl import foreign
from drivelab.rl.foreign import CARRACING_FRAME_STACK, CARRACING_IMAGE_PX, make_foreign
from drivelab.rl.learning_curve import read_curve
from drivelab.rl.options import TrainOptions
from drivelab.rl.pilot import RLPilot
from drivelab.rl.train import train
from drivelab.rl.validate import ReturnScore, read_best


def test_car_racing_preprocessing_keeps_the_envs_own_return():
    pytest.importorskip("Box2D")
    env = make_foreign("CarRacing-v3", "dqn")
    assert env.observation_space.shape == (CARRACING_FRAME_STACK, CARRACING_IMAGE_PX, CARRACING_IMAGE_PX)
    assert env.observation_space.dtype == np.uint8 and env.action_space.n == 5
    obs, _ = env.reset(seed=7)
    assert obs.shape == env.observation_space.shape
    raw = __import__("gymnasium").make("CarRacing-v3", continuous=False)
    raw.reset(seed=7)
    # 10 held "gas" actions = 40 raw frames: the same summed reward (the frame skip hides no reward)
    wrapped_sum = sum(env.step(3)[1] for _ in range(10))
    raw_sum = sum(raw.step(3)[1] for _ in range(40))
    assert wrapped_sum == pytest.approx(raw_sum, abs=1e-6)
    assert not np.array_equal(env.step(3)[0][0], env.step(3)[0][-1])  # the stack holds different frames
    env.close()
    raw.close()


def test_dqn_cnn_trains_on_car_racing_validates_by_return_and_is_scored(tmp_path, monkeypatch, capsys):
    pytest.importorskip("Box2D")
    import gymnasium

    monkeypatch.setattr(foreign, "FOREIGN_VALIDATION_SEEDS", (1_000_000,))  # one validation episode keeps the test short
    make = gymnasium.make
    # episodes of 120 frames, not 1000 (CarRacing draws each frame in Python, ~20 ms): 30 agent steps of 4 frames
    monkeypatch.setattr(gymnasium, "make", lambda env_id, **kw: make(env_id, max_episode_steps=120, **kw))
    out = tmp_path / "cr"
    state = train(
        TrainOptions(agent="dqn-cnn", out=out, env_id="CarRacing-v3", steps=100, n_envs=1, progress=False, buffer_size=500, eval_every=100)
    )
    assert state["num_timesteps"] == 100
    meta = json.loads((out / "run.json").read_text())
    assert meta["foreign_env"] and meta["env_id"] == "CarRacing-v3"
    assert meta["observation_space"]["shape"] == [CARRACING_FRAME_STACK, CARRACING_IMAGE_PX, CARRACING_IMAGE_PX]
    best = read_best(out)
    assert isinstance(best, ReturnScore) and best.episodes == 1 and best.env_steps == 100 and math.isfinite(best.mean_return)
    (val,) = [r for r in read_curve(out / "learning_curve.csv") if r["val_return"]]
    assert float(val["val_return"]) == pytest.approx(best.mean_return)
    import cv2

    png = cv2.imread(str(out / "learning_curve.png"))
    assert png is not None and png.shape[0] < 800  # two rows (return, validation): no empty "lap completed" row

    # the same greedy policy on the same seed gives the same return: rl score reproduces the validation
    assert (
        main(["rl", "score", str(out), "--episodes", "1", "--first-seed", "1000000", "--json", str(tmp_path / "s.json"), "--no-progress"])
        == 0
    )
    s = json.loads((tmp_path / "s.json").read_text())
    assert s["episodes"] == 1 and s["returns"] == [pytest.approx(best.mean_return, abs=0.01)]
    assert "mean return" in capsys.readouterr().out

    with pytest.raises(IncompatibleModelError, match="trained on CarRacing-v3, not on drivelab's LaneFollow-v0"):
        RLPilot(out)
    assert meta["env_kwargs"] == {}  # LaneFollow-v0's settings are not the foreign env's
    (out / "best" / "state.json").unlink()
    with pytest.raises(MissingFileError, match="no such checkpoint in this RL run"):
        foreign.score(out, "best", episodes=1)


def test_score_refuses_a_lane_follow_run_and_bad_foreign_options(tmp_path):
    out = tmp_path / "q"
    train(TrainOptions(agent="qlearning", out=out, steps=50, progress=False, eval_every=0, env_overrides=(("track", 3),)))
    with pytest.raises(IncompatibleModelError, match="LaneFollow-v0: grade it with drivelab evaluate"):
        foreign.score(out, episodes=1)
    with pytest.raises(ConfigError, match="qlearning runs on drivelab/LaneFollow-v0 only"):
        train(TrainOptions(agent="qlearning", out=tmp_path / "x", env_id="CarRacing-v3"))
    for bad in (0, -1.0, True, float("nan")):
        with pytest.raises(ConfigError, match="--max-minutes must be a positive number"):
            train(TrainOptions(agent="qlearning", out=tmp_path / "y", max_minutes=bad))
    with pytest.raises(ConfigError, match="--env CarRacing-v3: agent sac needs drivelab's LaneFollow-v0 observation.*dqn-cnn"):
        train(TrainOptions(agent="sac", out=tmp_path / "z", env_id="CarRacing-v3"))
    assert not (tmp_path / "z").exists()
    with pytest.raises(ConfigError, match="--env NoSuchEnv-v0"):
        make_foreign("NoSuchEnv-v0", "dqn")


def test_max_minutes_stops_a_run_checkpointed_and_resumable(tmp_path):
    out = tmp_path / "w"
    kw = dict(agent="dqn-waypoints", out=out, steps=100_000, n_envs=1, progress=False, buffer_size=2000, eval_every=0)
    state = train(TrainOptions(**kw, env_overrides=(("track", 3),), max_minutes=0.05))  # 3 s of a run of hours
    assert 0 < state["num_timesteps"] < 100_000 and 3.0 <= state["wall_s"] < 20
    saved = json.loads((out / "checkpoint" / "state.json").read_text())
    assert saved["num_timesteps"] == state["num_timesteps"]
    # the limit is this call's training time: a resumed call trains its own 3 s
    again = train(TrainOptions(**kw, env_overrides=(("track", 3),), resume=True, max_minutes=0.05))
    assert again["num_timesteps"] > state["num_timesteps"] + 10 and again["wall_s"] >= saved["wall_s"] + 3.0  # from the checkpoint's clock
