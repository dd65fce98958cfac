import csv
import json
import sys

import numpy as np
import pytest

pytest.importorskip("ray.tune")

from drivelab.cli import main  # noqa: E402
from drivelab.errors import ConfigError  # noqa: E402
from drivelab.rl.agents import agent_spec, hyper_with  # noqa: E402
from drivelab.rl.learning_curve import episode_rows, read_curve  # noqa: E402
from drivelab.rl.options import TrainOptions  # noqa: E402
from drivelab.rl.sweep import SweepOptions, read_records, sweep  # noqa: E402
from drivelab.rl.sweep_report import mean_std  # noqa: E402
from drivelab.rl.train import train  # noqa: E402

# a tiny sweep: 300 env steps of dqn-waypoints (learning from step 100 or 200), validated at 150 and 300 on one track for 3 s;
# a trial checkpoints when it ends or is stopped (the default --checkpoint-every, 10 000, is past its end): each checkpoint
# plots the learning curve, seconds of a trial this short
TINY = ["--agents", "dqn-waypoints", "--steps", "300", "--eval-every", "150", "--val-tracks", "9990", "--val-seconds", "3"]
TINY += ["--buffer", "1000", "--cpus", "2", "--no-progress"]


def _csv(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _trial_options(out, seed, learning_starts, **kw):
    """The options the sweep gives the trial (agent dqn-waypoints, setting learning_starts=N, seed) — run by hand."""
    return TrainOptions(
        agent="dqn-waypoints",
        out=out,
        steps=300,
        n_envs=1,
        seed=seed,
        buffer_size=1000,
        hyper_overrides=(("learning_starts", learning_starts),),
        progress=False,
        eval_every=150,
        val_tracks=(9990,),
        val_max_seconds=3.0,
        **kw,
    )


def test_bad_grid_keys_values_and_options_are_refused_by_name_before_anything_is_written(tmp_path, capsys, monkeypatch):
    out = tmp_path / "sweep"
    cases = [
        (["--grid", "lr=1e-3"], "--grid 'lr': not a hyper-parameter of dqn-waypoints (DQNConfig); valid: learning_rate, buffer_size"),
        (["--grid", "learning_rate=-1"], "--grid learning_rate='-1' for dqn-waypoints: expected a number > 0"),
        (["--grid", "gamma=0.9,1.5"], "--grid gamma='1.5' for dqn-waypoints: expected a number in (0, 1]"),
        (["--grid", "buffer_size=2.5"], "--grid buffer_size='2.5' for dqn-waypoints: expected an integer >= 1"),
        (["--grid", "gamma=0.9,0.90"], "--grid gamma: a value is given twice"),
        (["--grid", "gamma=0.9", "--grid", "gamma=0.8"], "--grid: gamma given more than once"),
        (["--cpus-per-trial", "0"], "--cpus-per-trial must be a positive number of CPUs, got 0.0"),
        (["--resume"], "no sweep to resume"),
    ]
    for extra, message in cases:
        assert main(["rl", "sweep", *TINY, "--out", str(out), *extra]) == 2
        assert message in capsys.readouterr().err
        assert not out.exists()
    # a key every agent must have: qlearning's learning rate is alpha
    with pytest.raises(ConfigError, match="--grid 'learning_rate': not a hyper-parameter of qlearning .*valid: alpha, gamma"):
        sweep(SweepOptions(agents=("dqn-waypoints", "qlearning"), seeds=(0,), out=out, grid=(("learning_rate", ("1e-3",)),)))
    with pytest.raises(ConfigError, match="unknown agent 'dqn-lidar'"):
        sweep(SweepOptions(agents=("dqn-lidar",), seeds=(0,), out=out))
    with pytest.raises(SystemExit):  # a --grid without values is a usage error
        main(["rl", "sweep", *TINY, "--out", str(out), "--grid", "gamma="])
    # without Ray: the extra to install, and still nothing written
    monkeypatch.setitem(sys.modules, "ray", None)
    with pytest.raises(ConfigError, match=r"runs its trials on Ray Tune, which is not installed .*pip install -e '\.\[ray\]'"):
        sweep(SweepOptions(agents=("dqn-waypoints",), seeds=(0,), out=out, steps=300))
    assert not out.exists()


def test_hyper_overrides_are_converted_checked_and_the_run_records_them(tmp_path, capsys):
    spec = agent_spec("dqn-waypoints")
    h = hyper_with(spec, [("learning_rate", "3e-4"), ("learning_starts", "0"), ("double_dqn", "false"), ("batch_size", 64)])
    assert (h.learning_rate, h.learning_starts, h.double_dqn, h.batch_size) == (3e-4, 0, False, 64)
    assert h.buffer_size == spec.hyper.buffer_size and type(h.batch_size) is int
    with pytest.raises(ConfigError, match="--hyper: learning_rate given more than once"):
        hyper_with(spec, [("learning_rate", 1e-3), ("learning_rate", 1e-4)])
    with pytest.raises(ConfigError, match="--hyper 'net_arch': not a hyper-parameter"):  # the network's shape is not a setting
        hyper_with(spec, [("net_arch", "64")])
    out = tmp_path / "run"
    assert main(["rl", "train", "--agent", "dqn-waypoints", "--out", str(out), "--hyper", "exploration_fraction=0", "--no-progress"]) == 2
    assert "--hyper exploration_fraction='0' for dqn-waypoints: expected a number in (0, 1]" in capsys.readouterr().err
    assert not out.exists()
    with pytest.raises(ConfigError, match="the replay capacity is given twice"):
        train(TrainOptions(agent="dqn-waypoints", out=out, buffer_size=10, hyper_overrides=(("buffer_size", 20),)))


def test_a_tiny_sweep_on_local_ray_tables_mean_and_std_over_seeds_plots_and_resumes_without_rerunning(tmp_path, capsys, ray_local):  # noqa: ARG001 - the instance the sweep runs on
    # two settings of one seed, then resumed with two more seeds of one setting: one interrupted, one not begun (four
    # trials in all, two at a time on the 2 CPUs)
    out = tmp_path / "sweep"
    assert main(["rl", "sweep", *TINY, "--seeds", "0", "--grid", "learning_starts=100,200", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "2/2 trials recorded (2 run by this call)" in printed and "| dqn-waypoints | `learning_starts=100` | 0 |" in printed

    rows = _csv(out / "sweep.csv")
    assert [(r["setting"], r["learning_starts"], r["seeds"], r["n"]) for r in rows] == [
        ("learning_starts=100", "100", "0", "1"),
        ("learning_starts=200", "200", "0", "1"),
    ]
    trials = _csv(out / "sweep_trials.csv")
    assert [(t["setting"], t["seed"]) for t in trials] == [("learning_starts=100", "0"), ("learning_starts=200", "0")]
    for row, trial in zip(rows, trials, strict=True):  # one seed: its figures, and no spread
        assert float(row["best_rmse_m_mean"]) == pytest.approx(float(trial["best_rmse_m"]), abs=1e-6)
        assert np.isnan(float(row["best_rmse_m_std"]))
    assert mean_std([1.0, 2.0, 4.0]) == pytest.approx((7 / 3, np.std([1, 2, 4], ddof=1)))
    assert mean_std([3.0])[0] == 3.0 and np.isnan(mean_std([3.0])[1])

    records = read_records(out)
    rec = records["dqn-waypoints__learning_starts=100__seed=0"]
    # what came back through Tune: the run's figures and its learning curve, with both validations
    assert rec["env_steps"] == 300 and rec["best_tracks"] == 1 and rec["resumed"] == 0 and rec["env_steps_per_s"] > 0
    assert [v[0] for v in rec["curve"]["validations"]] == [150, 300] and rec["curve"]["episodes"]
    run = out / "runs" / rec["trial"]
    assert json.loads((run / "run.json").read_text())["hyper"]["learning_starts"] == 100
    assert (
        json.loads((out / "runs" / "dqn-waypoints__learning_starts=200__seed=0" / "run.json").read_text())["hyper"]["learning_starts"]
        == 200
    )
    # the trial is the run drivelab rl train makes with the same options: deterministic by seed, in Ray or not
    alone = tmp_path / "alone"
    train(_trial_options(alone, 0, 100))
    assert [float(r["return"]) for r in episode_rows(read_curve(alone / "learning_curve.csv"))] == [e[2] for e in rec["curve"]["episodes"]]
    assert (out / "learning_curves.png").stat().st_size > 20_000
    # Tune reported each validation as it happened, then the final figures
    progress = _csv(out / "tune" / "session_1" / rec["trial"] / "progress.csv")
    assert [(r["final"], r["env_steps"]) for r in progress] == [("0", "150"), ("0", "300"), ("1", "300")]

    # an interrupted sweep: seed 2 stopped at 152 steps with a checkpoint and no record, as after a Ctrl-C or a killed driver
    partial = out / "runs" / "dqn-waypoints__learning_starts=100__seed=2"
    train(_trial_options(partial, 2, 100, stop_after=152))  # past the validation at 150; a multiple of train_freq (4)
    with pytest.raises(ConfigError, match="already holds a sweep; use --resume"):
        sweep(SweepOptions(agents=("dqn-waypoints",), seeds=(0,), out=out))
    assert (
        main(["rl", "sweep", *TINY, "--seeds", "0-2", "--grid", "learning_starts=100", "--out", str(out), "--steps", "400", "--resume"])
        == 2
    )
    assert "cannot resume: the sweep was run with steps = 300, this call gives 400" in capsys.readouterr().err
    before = {name: (out / "trials" / f"{name}.json").read_bytes() for name in records}
    curves = {name: (out / "runs" / name / "learning_curve.csv").read_bytes() for name in records}
    assert main(["rl", "sweep", *TINY, "--seeds", "0-2", "--grid", "learning_starts=100", "--out", str(out), "--resume"]) == 0
    assert "3/3 trials recorded (2 run by this call)" in capsys.readouterr().out
    fresh = "dqn-waypoints__learning_starts=100__seed=1"
    assert sorted(p.name for p in (out / "tune" / "session_2").iterdir() if p.is_dir()) == [
        fresh,
        partial.name,
    ]  # only the missing trials ran
    assert before == {name: (out / "trials" / f"{name}.json").read_bytes() for name in records}
    assert curves == {name: (out / "runs" / name / "learning_curve.csv").read_bytes() for name in records}
    records = read_records(out)
    resumed = records[partial.name]
    assert resumed["resumed"] == 1 and resumed["env_steps"] == 300  # continued from its checkpoint at 152, not started over
    assert [v[0] for v in resumed["curve"]["validations"]] == [150, 300]
    assert records[fresh]["resumed"] == 0 and records[fresh]["env_steps"] == 300
    (row,) = _csv(out / "sweep.csv")
    assert (row["setting"], row["seeds"], row["n"]) == ("learning_starts=100", "0 1 2", "3")
    mine = [t for t in _csv(out / "sweep_trials.csv") if t["setting"] == "learning_starts=100"]
    assert sorted(t["seed"] for t in mine) == ["0", "1", "2"]
    for key in (
        "best_rmse_m",
        "best_clean_laps",
        "env_steps_per_s",
        "wall_min",
        "last_autonomy_pct",
    ):  # mean and sample std over the seeds, of every figure
        values = [float(t[key]) for t in mine]
        assert float(row[f"{key}_mean"]) == pytest.approx(np.mean(values), abs=1e-6)
        assert float(row[f"{key}_std"]) == pytest.approx(np.std(values, ddof=1), abs=1e-6)
    rmse = [records[f"dqn-waypoints__learning_starts=100__seed={s}"]["best_rmse_m"] for s in (0, 1, 2)]
    assert float(row["best_rmse_m_mean"]) == pytest.approx(np.mean(rmse), abs=1e-6)
    assert float(row["best_rmse_m_std"]) == pytest.approx(np.std(rmse, ddof=1), abs=1e-6)
    assert f"{float(row['best_rmse_m_mean']):.3f} ± {float(row['best_rmse_m_std']):.3f}" in (out / "sweep.md").read_text()
