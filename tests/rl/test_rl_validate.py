import json

import numpy as np
import pytest

from drivelab.driving.pilots import pilot_spec
from drivelab.envs.pool import POOL_SEED_LIMIT, VALIDATION_TRACKS, SimulatorPool
from drivelab.errors import ConfigError, MissingFileError
from drivelab.rl.learning_curve import read_curve, validation_rows
from drivelab.rl.options import TrainOptions, check_val_tracks
from drivelab.rl.pilot import PILOT_KIND, RLPilot
from drivelab.rl.runfolder import best_dir
from drivelab.rl.train import train
from drivelab.rl.validate import ValidationScore, promote, read_best
from drivelab.sim.world import WorldConfig

EASY = (("track", 3), ("world", WorldConfig(scenery=False)))


def _score(clean=0, autonomy=50.0, rmse=0.3, steps=0):
    return ValidationScore(steps, 3, clean, 3, autonomy, 0, rmse, 9.0, 1.0)


def test_scores_order_by_clean_laps_then_autonomy_then_rmse_and_a_tie_keeps_the_earlier():
    assert _score(clean=2, autonomy=60.0).beats(_score(clean=1, autonomy=99.9, rmse=0.01))
    assert _score(clean=1, autonomy=90.0, rmse=0.5).beats(_score(clean=1, autonomy=80.0, rmse=0.1))
    assert _score(clean=1, autonomy=90.0, rmse=0.1).beats(_score(clean=1, autonomy=90.0, rmse=0.2))
    assert not _score(clean=1, autonomy=90.0, rmse=0.2).beats(_score(clean=1, autonomy=90.0, rmse=0.2))
    assert not _score(clean=0, autonomy=100.0).beats(_score(clean=1, autonomy=10.0))
    assert _score().beats(None)


def test_validation_tracks_are_reserved_and_never_drawn_for_training(monkeypatch):
    assert VALIDATION_TRACKS == tuple(range(9990, 10000)) and POOL_SEED_LIMIT == 9990
    assert check_val_tracks([9990, 9999]) == (9990, 9999)
    for bad in ([10000], [5], []):
        with pytest.raises(ConfigError, match="reserved validation tracks 9990-9999"):
            check_val_tracks(bad)

    built = []

    class FakeSim:
        def __init__(self, seed, config):
            built.append(seed)
            self.track_seed = seed

    class HighestDraw:  # the pool's rng: always the largest seed it may draw
        def integers(self, high):
            return high - 1

    monkeypatch.setattr("drivelab.envs.pool.Simulator", FakeSim)
    pool = SimulatorPool(None, size=2, refresh_episodes=1)
    for _ in range(5):
        pool.random_training(HighestDraw())
    assert built and max(built) == 9989


def test_promote_replaces_the_best_folder_whole_and_a_crash_mid_swap_keeps_one(tmp_path):
    run = tmp_path / "run"
    for i, score in enumerate((_score(clean=1, steps=500), _score(clean=2, steps=1000))):
        cand = run / "candidate"
        cand.mkdir(parents=True)
        (cand / "model.safetensors").write_text(f"weights {i}")
        promote(run, cand, score)
    assert (run / "best" / "model.safetensors").read_text() == "weights 1" and not (run / "candidate").exists()
    assert read_best(run).env_steps == 1000 and not (run / "best.old").exists()
    (run / "best").rename(run / "best.old")  # a crash between the two renames
    assert best_dir(run) == run / "best.old" and read_best(run).clean_laps == 2


def _q_bias_key(tensors):
    return next(k for k in tensors if k.startswith("q_net.") and k.endswith("bias") and tensors[k].shape == (27,))


def test_training_validates_keeps_the_best_through_resume_and_the_pilot_drives_it(tmp_path):
    from safetensors.torch import load_file, save_file

    out = tmp_path / "dqn"
    kw = dict(
        agent="dqn-waypoints",
        out=out,
        steps=1000,
        n_envs=1,
        seed=0,
        progress=False,
        buffer_size=2000,
        checkpoint_every=500,
        env_overrides=EASY,
        eval_every=500,
        val_tracks=(9990,),
        val_max_seconds=4.0,
    )
    with pytest.raises(ConfigError, match="reserved validation tracks"):
        train(TrainOptions(**{**kw, "val_tracks": (10000,)}))
    state = train(TrainOptions(**kw, stop_after=500))
    best = read_best(out)
    assert best is not None and best.env_steps == 500 and best.tracks == 1 and state["validated_at"] == 500
    assert {"model.safetensors", "state.json", "score.json"} <= {p.name for p in (out / "best").iterdir()}
    assert state["validation_s"] > 0 and not (out / "candidate").exists()

    # a resumed run keeps the best score it had: a score no later policy can beat stays, with its weights
    (out / "best" / "score.json").write_text(json.dumps({**best.to_json(), "clean_laps": 99}))
    weights = (out / "best" / "model.safetensors").read_bytes()
    state = train(TrainOptions(**kw, resume=True))
    assert state["num_timesteps"] == 1000 and state["validated_at"] == 1000
    assert read_best(out).clean_laps == 99 and (out / "best" / "model.safetensors").read_bytes() == weights
    rows = validation_rows(read_curve(out / "learning_curve.csv"))
    assert [(int(r["env_steps"]), r["val_best"]) for r in rows] == [(500, "1"), (1000, "0")]
    assert (out / "learning_curve.png").stat().st_size > 10_000

    # the pilot drives RUN/best by default, RUN/checkpoint (the last) when asked: make best always choose action 7
    tensors = load_file(str(out / "best" / "model.safetensors"))
    key = _q_bias_key(tensors)
    for k in tensors:
        if k.startswith("q_net.q_net.") or k.startswith("q_net_target.q_net."):
            tensors[k] = tensors[k] * 0
    tensors[key][7] = 1.0
    save_file(tensors, str(out / "best" / "model.safetensors"))
    obs = {"state": np.array([3.0, 0.1, 0.02], np.float32), "waypoints": np.linspace(0, 1, 20, dtype=np.float32)}
    assert RLPilot(out).checkpoint == "best" and RLPilot(out)._policy(obs) == 7
    assert PILOT_KIND.recognizes(out / "checkpoint") and PILOT_KIND.recognizes(out / "best")
    spec = pilot_spec(out / "checkpoint")
    last = spec.build()
    assert spec.kind == "rl" and last.checkpoint == "checkpoint"
    assert {last._policy({**obs, "state": np.array([v, d, 0.0], np.float32)}) for v in (0, 4) for d in (-0.5, 0.5)} != {7}
    with pytest.raises(MissingFileError, match="no such checkpoint in this RL run"):
        RLPilot(out, checkpoint="nowhere")
