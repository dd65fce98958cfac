"""RL sample throughput: LaneFollow-v0 alone per observation type, and DQN training's env steps per second.

Every measurement runs in a fresh subprocess, so that ``--baseline TREE`` (another checkout's source, e.g. main in
a git worktree) runs beside this one: baseline and this tree alternate, round after round, and their ratios come
from the same minutes of a shared machine.

- env alone: one env of the agent's (``drivelab.rl.envs.make_lane_follow``, its pool of training tracks and refreshes
  as in training), seeded random actions, after the pool's first simulators are built; steps/s of wall time and of
  the process's CPU time (less moved by other jobs);
- training: ``drivelab.rl.train`` of the agent from nothing, seed 0, validation off, steps/s by the run's own clock
  (learning_curve.csv's last episode), the learner's share, and a hash of the final weights: a pure speed-up trains
  the same weights in both trees; then one validation of the final policy as the trainer runs it every
  ``--eval-every`` steps (the default tracks and time limit; an obstacle agent on its scenarios), timed, and its score.

    python benchmarks/rl_speed.py [--baseline ../main] [--rounds 3] [--env-steps 4000] [--train-steps 8000]
        [--train-envs 1] [--json out.json]
"""

from __future__ import annotations

import argparse
import csv
import hashlib
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

#: env-only settings: label -> the agent whose LaneFollow-v0 it is (its observation type)
ENV_SETTINGS = {
    "waypoints + state (dqn-waypoints)": "dqn-waypoints",
    "waypoints + obstacles + state, scenarios (dqn-avoid)": "dqn-avoid",
    "curvature + state (qlearning)": "qlearning",
    "flatten 11x11 + state (dqn-flatten)": "dqn-flatten",
    "image 64x64 + state (dqn-cnn)": "dqn-cnn",
}
TRAIN_AGENTS = ("dqn-waypoints", "dqn-avoid")


def env_steps_per_s(agent: str, steps: int) -> dict[str, float]:
    from drivelab.rl.agents import agent_spec
    from drivelab.rl.envs import make_lane_follow

    env = make_lane_follow(agent_spec(agent))
    env.reset(seed=0)
    env.action_space.seed(0)
    episodes = 1
    while episodes <= 4:  # the pool's first simulators (4) are built once per run: not part of a step
        _, _, term, trunc, _ = env.step(env.action_space.sample())
        if term or trunc:
            env.reset()
            episodes += 1
    wall, cpu = time.perf_counter(), time.process_time()
    for _ in range(steps):
        _, _, term, trunc, _ = env.step(env.action_space.sample())
        if term or trunc:
            env.reset()
            episodes += 1
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    return {"steps_per_s": steps / wall, "cpu_steps_per_s": steps / cpu, "episodes": episodes}


def training_steps_per_s(agent: str, steps: int, n_envs: int, validation: bool) -> dict[str, Any]:
    from drivelab.rl.options import TrainOptions
    from drivelab.rl.train import train

    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run"
        cpu = time.process_time()
        state = train(TrainOptions(agent=agent, out=out, steps=steps, n_envs=n_envs, eval_every=0, progress=False))
        cpu = time.process_time() - cpu
        with (out / "learning_curve.csv").open() as f:
            rows = [r for r in csv.DictReader(f) if r["episode"]]
        weights = hashlib.sha256((out / "checkpoint" / "model.safetensors").read_bytes()).hexdigest()[:12]
        val = validation_of(agent, out, steps) if validation else {}
    last = rows[-1]  # the trainer's clock at its last episode: the final checkpoint and plot left out
    return {
        "steps_per_s": int(last["env_steps"]) / float(last["wall_s"]),
        "learner_share": state["learner_s"] / state["wall_s"],
        "episodes": len(rows),
        "cpu_s": cpu,
        "weights": weights,
        **val,
    }


def validation_of(agent: str, run: Path, steps: int) -> dict[str, Any]:
    """One validation of the run's last checkpoint as the trainer's Validator runs it, timed."""
    from drivelab.rl.agents import agent_spec
    from drivelab.rl.options import DEFAULT_VAL_MAX_SECONDS, DEFAULT_VAL_TRACKS
    from drivelab.rl.validate import validate, validate_scenarios

    scenarios = [n for n in dict(agent_spec(agent).env_overrides).get("scenarios", ()) if n != "none"]
    t = time.perf_counter()
    if scenarios:
        score = validate_scenarios(run, "checkpoint", steps, DEFAULT_VAL_TRACKS, scenarios, DEFAULT_VAL_MAX_SECONDS)
        what = f"DS {score.driving_score:.1f}, {score.collisions} collisions in {score.runs} runs"
    else:
        score = validate(run, "checkpoint", steps, DEFAULT_VAL_TRACKS, DEFAULT_VAL_MAX_SECONDS)
        what = f"{score.clean_laps}/{score.tracks} clean laps, RMSE {score.lateral_rmse_m:.3f} m"
    return {"validation_s": time.perf_counter() - t, "validation": what}


def worker(job: dict[str, Any]) -> dict[str, Any]:
    if job["kind"] == "env":
        return {label: env_steps_per_s(agent, job["steps"]) for label, agent in ENV_SETTINGS.items()}
    return training_steps_per_s(job["agent"], job["steps"], job["envs"], job["validation"])


def run_job(tree: Path, job: dict[str, Any]) -> dict[str, Any]:
    env = {**os.environ, "PYTHONPATH": str(tree / "src")}
    out = subprocess.run([sys.executable, __file__, "--worker", json.dumps(job)], env=env, capture_output=True, text=True, check=False)
    if out.returncode != 0:
        raise RuntimeError(f"{tree}: {job} failed:\n{out.stderr[-3000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def load_average() -> float:
    try:
        return os.getloadavg()[0]
    except OSError:
        return float("nan")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--baseline", type=Path, default=None, help="another source tree (holding src/drivelab) to run beside this one")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--env-steps", type=int, default=4000, help="random-action steps per env setting and round")
    ap.add_argument("--train-steps", type=int, default=8000, help="env steps of each training run (the first 1000: random actions)")
    ap.add_argument("--train-envs", type=int, nargs="+", default=[1], help="--envs of the training runs (default 1)")
    ap.add_argument("--skip-env", action="store_true")
    ap.add_argument("--skip-train", action="store_true")
    ap.add_argument("--no-validation", action="store_true", help="do not time a validation after each training run")
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker is not None:
        print(json.dumps(worker(json.loads(args.worker))))
        return

    here = Path(__file__).resolve().parents[1]
    trees = {"baseline": args.baseline.resolve(), "this tree": here} if args.baseline else {"this tree": here}
    jobs: list[dict[str, Any]] = [] if args.skip_env else [{"kind": "env", "steps": args.env_steps}]
    if not args.skip_train:
        jobs += [
            {"kind": "train", "agent": a, "steps": args.train_steps, "envs": n, "validation": not args.no_validation}
            for n in args.train_envs
            for a in TRAIN_AGENTS
        ]
    results: dict[str, dict[str, list[dict[str, Any]]]] = {t: {} for t in trees}
    loads = [load_average()]
    for r in range(args.rounds):
        for job in jobs:
            key = "env" if job["kind"] == "env" else f"train {job['agent']} envs={job['envs']}"
            for tree_name, tree in trees.items():
                res = run_job(tree, job)
                results[tree_name].setdefault(key, []).append(res)
                print(f"round {r + 1} {tree_name:9s} {key}: {json.dumps(res)[:300]}", flush=True)
        loads.append(load_average())

    def med(rows: list[dict[str, Any]], field: str, label: str | None = None) -> float:
        return statistics.median((x[label] if label else x)[field] for x in rows)

    names = list(trees)
    print(f"\nmedians of {args.rounds} rounds; load average {min(loads):.1f}-{max(loads):.1f} (at the rounds' ends)")
    head = "".join(f" | {n} steps/s (CPU)" for n in names) + (" | ratio (CPU)" if len(names) == 2 else "")
    summary: dict[str, Any] = {"load_average": loads, "rounds": results}
    if not args.skip_env:
        print(f"\nenv alone, random actions, one env{head}")
        for label in ENV_SETTINGS:
            cells, vals = "", []
            for n in names:
                rows = results[n]["env"]
                w, c = med(rows, "steps_per_s", label), med(rows, "cpu_steps_per_s", label)
                vals.append((w, c))
                cells += f" | {w:,.0f} ({c:,.0f})"
            if len(names) == 2:
                cells += f" | {vals[1][0] / vals[0][0]:.2f}x ({vals[1][1] / vals[0][1]:.2f}x)"
            print(f"{label}{cells}")
    if not args.skip_train:
        print(f"\ntraining, {args.train_steps} env steps, validation off | " + " | ".join(f"{n} steps/s, learner share" for n in names)
              + (" | ratio | same weights" if len(names) == 2 else ""))  # fmt: skip
        for key in results[names[0]]:
            if key == "env":
                continue
            cells, rates = "", []
            for n in names:
                rows = results[n][key]
                rates.append(med(rows, "steps_per_s"))
                cells += f" | {rates[-1]:,.0f}, {med(rows, 'learner_share'):.0%}"
            if len(names) == 2:
                same = {x["weights"] for n in names for x in results[n][key]}
                cells += f" | {rates[1] / rates[0]:.2f}x | {'yes' if len(same) == 1 else 'NO: ' + ', '.join(sorted(same))}"
            print(f"{key}{cells}")
        if not args.no_validation:
            print("\none validation of the final policy (s) | " + " | ".join(names) + " | its score (each tree)")
            for key in results[names[0]]:
                if key != "env":
                    times = [med(results[n][key], "validation_s") for n in names]
                    scores = sorted({x["validation"] for n in names for x in results[n][key]})
                    print(f"{key} | " + " | ".join(f"{t:.1f}" for t in times) + f" | {'; '.join(scores)}")
    if args.json:
        args.json.write_text(json.dumps(summary, indent=2))


if __name__ == "__main__":
    main()
