"""ppo-teacher: PPO on ground truth over every scenario, trained, validated on its scenarios, resumed and driven."""

import json

import pytest

from drivelab.rl.options import TrainOptions
from drivelab.rl.pilot import RLPilot
from drivelab.rl.train import train
from drivelab.rl.validate import ScenarioScore, read_best
from drivelab.sim.world import WorldConfig

TINY = dict(
    agent="ppo-teacher",
    n_envs=1,
    progress=False,
    val_tracks=(9990,),
    val_max_seconds=2.0,
    env_overrides=(("world", WorldConfig(scenery=False)), ("track_pool", 1)),
    hyper_overrides=(("n_steps", 256), ("batch_size", 64), ("n_epochs", 2)),
)


def test_a_short_ppo_teacher_run_trains_validates_on_every_scenario_and_resumes(tmp_path):
    out = tmp_path / "teacher"
    first = train(TrainOptions(out=out, steps=1024, stop_after=512, eval_every=512, **TINY))
    assert first["num_timesteps"] == 512 and first["replay_bytes"] == 0
    scale = first["reward_rms"]
    assert scale[2] > 500  # the return's running std, estimated from 512 rewards: kept for the resume
    state = json.loads((out / "checkpoint" / "state.json").read_text())
    assert state["reward_rms"] == scale
    done = train(TrainOptions(out=out, steps=1024, eval_every=512, resume=True, **TINY))
    assert done["num_timesteps"] == 1024 and done["reward_rms"][2] > scale[2]
    best = read_best(out)
    assert isinstance(best, ScenarioScore) and best.runs == 7  # every named scenario, road_blocked too
    pilot = RLPilot(out)
    assert pilot.action_type.n == 33  # 11 steering values x 3 target speeds, standing included
    assert pilot.spec.algorithm == "ppo"


def test_the_ppo_checkpoint_stores_the_shared_feature_extractor_once_and_loads_it_back(tmp_path):
    from drivelab.rl.runfolder import load_tensors

    out = tmp_path / "teacher"
    train(TrainOptions(out=out, steps=256, eval_every=0, **TINY))
    names = set(load_tensors(out / "checkpoint" / "model.safetensors"))
    assert sum(n.endswith("vectors.scale") for n in names) < 3  # PPO's actor and critic share one extractor
    pilot = RLPilot(out, checkpoint="checkpoint")  # refuses a checkpoint whose tensors do not fit
    own = pilot_policy_state(pilot)
    assert all(k in own for k in names)


def pilot_policy_state(pilot):
    fn = pilot._policy
    model = next(c.cell_contents for c in fn.__closure__ if hasattr(c.cell_contents, "policy"))
    return model.policy.state_dict()


@pytest.mark.parametrize("bad", [("n_steps", 0), ("clip_range", 0.0)])
def test_bad_ppo_hyper_parameters_are_refused_by_name(tmp_path, bad):
    from drivelab.errors import ConfigError

    with pytest.raises(ConfigError, match=bad[0]):
        train(TrainOptions(out=tmp_path / "x", steps=256, eval_every=0, **{**TINY, "hyper_overrides": (bad,)}))
