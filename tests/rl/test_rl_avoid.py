"""dqn-avoid: a DQN agent that sees the obstacles ahead, trained on obstacle scenarios, graded by the AGV evaluator."""

import numpy as np

from drivelab.driving.scenario_metrics import run_scenario
from drivelab.rl.options import TrainOptions
from drivelab.rl.pilot import RLPilot
from drivelab.rl.train import train
from drivelab.sim.scenario import ScenarioConfig
from drivelab.sim.simulator import SimConfig, Simulator
from drivelab.sim.world import WorldConfig

NO_SCENERY = WorldConfig(scenery=False)


def test_a_short_dqn_avoid_run_sees_obstacles_in_training_and_in_the_scenario_evaluator(tmp_path):
    out = tmp_path / "avoid"
    state = train(
        TrainOptions(
            agent="dqn-avoid",
            out=out,
            steps=600,
            n_envs=1,
            progress=False,
            eval_every=0,
            env_overrides=(("world", NO_SCENERY), ("track_pool", 1)),
        )
    )
    assert state["num_timesteps"] == 600
    pilot = RLPilot(out)
    assert pilot.observation_type.space()["obstacles"].shape == (20,)
    sim = Simulator(10000, SimConfig(world=NO_SCENERY))
    seen = []
    act = pilot.act

    def watch(observation):
        seen.append(observation.scenario)
        return act(observation)

    pilot.act = watch
    run, result = run_scenario(sim, pilot, "lane_box", 10000, speed_mps=4.47, max_seconds=4.0)
    assert run.scenario == "lane_box" and result.steps == 120
    sc = ScenarioConfig("lane_box", 10000).build(sim.track)
    assert seen and all(s == sc for s in seen)  # the pilot was handed the scenario its obstacle features come from
    obs = pilot.observation_type.observe({}, sim.reset(s_m=sc.obstacles[0].s_m - 20.0, scenario=sc), sim.track, sim.scenario)
    assert obs["obstacles"][0] == 1.0 and np.isclose(obs["obstacles"][1], 20.0, atol=3.0)


def test_an_obstacle_agent_is_validated_on_its_scenarios_by_driving_score(tmp_path):
    """dqn-avoid's best checkpoint is chosen on scenario runs of a validation track (driving score, then collisions), not
    on plain laps; the learning curve and the best checkpoint's score say so."""
    from drivelab.rl.learning_curve import read_curve, validation_rows
    from drivelab.rl.validate import ScenarioScore, read_best

    out = tmp_path / "avoid"
    train(
        TrainOptions(
            agent="dqn-avoid",
            out=out,
            steps=400,
            n_envs=1,
            progress=False,
            eval_every=200,
            val_tracks=(9990,),
            val_max_seconds=3.0,
            env_overrides=(("world", NO_SCENERY), ("track_pool", 1)),
        )
    )
    best = read_best(out)
    assert isinstance(best, ScenarioScore)
    assert best.runs == 6  # dqn-avoid's six named scenarios (not "none") on one track, one seed
    assert 0.0 <= best.driving_score <= 100.0 and best.env_steps in (200, 400)
    vals = validation_rows(read_curve(out / "learning_curve.csv"))
    assert [int(r["env_steps"]) for r in vals] == [200, 400]
    assert all(r["val_driving_score"] != "" and r["val_laps"] == "6" for r in vals)
    assert (out / "learning_curve.png").exists()
