"""RL learning benchmark: train agents, grade them periodically on held-out tracks, report when each first drives.

For each agent: the bare env's steps/s (random actions, one env, this process), a training run
(``drivelab.rl.train``, in chunks of ``--eval-every`` env steps, each chunk resumed from the last
checkpoint with its replay buffer), and after every chunk ``drivelab evaluate RUN/checkpoint --tracks ...
--laps 1`` — the last checkpoint, so the curve shows what training reached at each step count —
(the evaluator's rule: > 1 m from the lane center, off road, collision; 6 s each).
``--validate-every N`` also validates during training on the reserved tracks 9990–9992 and keeps
``RUN/best`` (:mod:`drivelab.rl.validate`); ``--eval-best`` then grades that best checkpoint on the
held-out tracks too (``best`` in the JSON).
Reported per agent: env steps and training wall time (evaluations excluded) at the first
evaluation with >= ``--target`` % clean laps (laps without an intervention), the final
autonomy / clean laps / lateral RMSE / speed, training steps/s beside the bare env's, the
learner's share of the time and the replay buffer's size. ``--plot`` draws clean laps against
env steps and wall time for all agents.

    python benchmarks/rl_learning.py --agents qlearning dqn-waypoints --steps 200000 100000 --eval-every 25000
        [--envs 1] [--tracks 10000-10019] [--seed 0] --out bench_rl/ [--json out.json] [--plot curve.png]
    python benchmarks/rl_learning.py --replot a.json b.json --plot docs/images/rl_learning.png

A benchmark interrupted (or re-run with more ``--steps``) continues each run from its checkpoint
and keeps the evaluations already made (``RUN/evals/step_N.json``).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Any


def bare_env_steps_per_s(agent: str, steps: int = 1500) -> float:
    from drivelab.rl.agents import agent_spec
    from drivelab.rl.envs import make_lane_follow

    env = make_lane_follow(agent_spec(agent), track_pool=1)
    env.reset(seed=0)
    env.action_space.seed(0)
    t = time.perf_counter()
    for _ in range(steps):
        _, _, term, trunc, _ = env.step(env.action_space.sample())
        if term or trunc:
            env.reset()
    return steps / (time.perf_counter() - t)


def evaluate_run(
    run: Path, env_steps: int, tracks: str, jobs: int, max_seconds: float | None, checkpoint: str = "checkpoint"
) -> dict[str, Any]:
    """``drivelab evaluate RUN/checkpoint`` (the last; ``best``: the best validated) on the held-out tracks (cached in RUN/evals/)."""
    path = run / "evals" / (f"step_{env_steps}.json" if checkpoint == "checkpoint" else f"{checkpoint}_step_{env_steps}.json")
    if not path.exists():
        path.parent.mkdir(exist_ok=True)
        cmd = [
            sys.executable,
            "-m",
            "drivelab",
            "evaluate",
            str(run / checkpoint),
            "--tracks",
            tracks,
            "--laps",
            "1",
            "--no-expert",
            "--jobs",
            str(jobs),
            "--json",
            str(path),
        ]
        if max_seconds:
            cmd += ["--max-seconds", str(max_seconds)]
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    overall = json.loads(path.read_text())["pilots"][0]["overall"]
    return {
        "env_steps": env_steps,
        "tracks": overall["tracks"],
        "clean_laps": overall["clean_laps"],
        "clean_laps_pct": round(100.0 * overall["clean_laps"] / max(overall["tracks"], 1), 1),
        "autonomy_pct": round(overall["autonomy_pct"], 2),
        "interventions": overall["interventions"],
        "lateral_rmse_m": round(overall["lateral_rmse_m"], 3),
        "max_abs_offset_m": round(overall["max_abs_offset_m"], 2),
        "mean_speed_mph": round(overall["mean_speed_mph"], 1),
        "elapsed_s": round(overall["elapsed_s"], 1),
    }


def run_agent(agent: str, steps: int, args: argparse.Namespace) -> dict[str, Any]:
    from drivelab.rl.options import TrainOptions
    from drivelab.rl.train import train

    run = args.out / f"{agent}__seed{args.seed}"
    n_envs = 1 if agent == "qlearning" else args.envs
    bare = bare_env_steps_per_s(agent)
    every = args.eval_every or steps
    evals: list[dict[str, Any]] = []
    history_path = run / "evals" / "history.json"
    if history_path.exists():
        evals = json.loads(history_path.read_text())
    done = {e["env_steps"] for e in evals}
    state: dict[str, Any] = {}
    eval_wall = 0.0
    for at in range(every, steps + every, every):
        at = min(at, steps)
        state = train(
            TrainOptions(
                agent=agent,
                out=run,
                steps=steps,
                n_envs=n_envs,
                seed=args.seed,
                pretrained=args.pretrained,
                progress=False,
                resume=(run / "run.json").exists(),
                checkpoint_every=every,
                stop_after=at,
                buffer_size=args.buffer,
                eval_every=args.validate_every,
            )
        )
        if state["num_timesteps"] in done:
            continue
        t = time.perf_counter()
        row = evaluate_run(run, int(state["num_timesteps"]), args.tracks, args.jobs, args.max_seconds)
        eval_wall += time.perf_counter() - t
        row["train_wall_s"] = round(state["wall_s"], 1)
        evals.append(row)
        done.add(row["env_steps"])
        history_path.parent.mkdir(exist_ok=True)
        history_path.write_text(json.dumps(evals, indent=2))
        print(json.dumps({"agent": agent, **row}), flush=True)
        if at >= steps:
            break
    evals.sort(key=lambda e: e["env_steps"])
    first = next((e for e in evals if e["clean_laps_pct"] >= args.target), None)
    wall = state["wall_s"]
    final = evals[-1]
    best = None
    if args.eval_best and (run / "best").is_dir():
        from drivelab.rl.validate import read_best

        score = read_best(run)
        best = {**evaluate_run(run, score.env_steps, args.tracks, args.jobs, args.max_seconds, "best"), "validation": score.to_json()}
        print(json.dumps({"agent": agent, "best": best}), flush=True)
    return {
        "agent": agent,
        "seed": args.seed,
        "env_steps": state["num_timesteps"],
        "envs": n_envs,
        "train_wall_s": round(wall, 1),
        "train_steps_per_s": round(state["num_timesteps"] / wall, 1),
        "bare_env_steps_per_s": round(bare, 1),
        "learner_share": round(state["learner_s"] / wall, 3),
        "replay_MiB": round(state.get("replay_bytes", 0) / 2**20, 1),
        "episodes": state["episodes"],
        "eval_wall_s_this_call": round(eval_wall, 1),
        "target_clean_laps_pct": args.target,
        "steps_to_target": first["env_steps"] if first else None,
        "wall_s_to_target": first["train_wall_s"] if first else None,
        "final": final,
        "best": best,
        "validation_s": round(state.get("validation_s", 0.0), 1),
        "evaluations": evals,
        "evaluated_on": f"{args.tracks}, " + (f"{args.max_seconds:g} s each" if args.max_seconds else "1 lap"),
    }


def eval_label(r: dict[str, Any]) -> str:
    return r.get("evaluated_on") or "10000-10019, 1 lap"


def plot(results: list[dict[str, Any]], path: Path, tracks: str, target: float) -> None:
    """Clean laps (runs graded on whole laps) and autonomy (all runs) on held-out tracks against env steps."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(12, 4.8))
    for r in results:
        ev = r["evaluations"]
        x = [e["env_steps"] / 1e3 for e in ev]
        laps = "lap" in eval_label(r)
        label = f"{r['agent']} ({r['train_wall_s'] / 60:.0f} min" + ("" if laps else f"; {eval_label(r)}") + ")"
        (line,) = axes[1].plot(x, [e["autonomy_pct"] for e in ev], "-", label=label)
        moving = [(e["env_steps"] / 1e3, e["autonomy_pct"]) for e in ev if e["mean_speed_mph"] >= 1.0]
        still = [(e["env_steps"] / 1e3, e["autonomy_pct"]) for e in ev if e["mean_speed_mph"] < 1.0]
        for pts, marker in ((moving, "o"), (still, "x")):
            if pts:
                axes[1].plot(*zip(*pts, strict=True), marker, ms=7, color=line.get_color())
        if laps:
            axes[0].plot(x, [e["clean_laps_pct"] for e in ev], "o-", ms=5, color=line.get_color(), label=label)
    axes[0].axhline(target, color="gray", ls="--", lw=1)
    axes[0].set_ylabel("clean laps (no intervention), %")
    axes[1].set_ylabel("autonomy %  (x: the car stands still)")
    for ax in axes:
        ax.set_xlabel("env steps (thousands)")
        ax.set_ylim(-3, 103)
        ax.set_xlim(left=0)
        ax.grid(alpha=0.3)
    axes[0].legend(loc="lower right", fontsize=7, title="agent (training wall time)", title_fontsize=7)
    fig.suptitle(
        f"LaneFollow-v0, seed 0: held-out tracks {tracks}, one lap each, evaluated during training "
        "(> 1 m, off road, collision = intervention)",
        fontsize=10,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--agents", nargs="+", default=["qlearning", "dqn-waypoints"])
    ap.add_argument("--steps", type=int, nargs="+", default=[100_000], help="env steps per agent (one value, or one per agent)")
    ap.add_argument("--eval-every", type=int, default=0, help="evaluate every this many env steps (0: only at the end)")
    ap.add_argument("--envs", type=int, default=1, help="parallel envs of the DQN/SAC agents (Q-learning: always 1)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--tracks", default="10000-10019")
    ap.add_argument("--jobs", type=int, default=2, help="evaluation processes")
    ap.add_argument("--max-seconds", type=float, default=None, help="evaluation seconds per track (default: one lap)")
    ap.add_argument("--target", type=float, default=90.0, help="the clean-lap percentage whose first time is reported")
    ap.add_argument("--buffer", type=int, default=None, help="replay capacity (default: the agent's)")
    ap.add_argument("--pretrained", default=None, help="dqn-pre-cnn: the cloned model folder")
    ap.add_argument(
        "--validate-every", type=int, default=0, help="validate during training every N env steps, keeping RUN/best (0: no validation)"
    )
    ap.add_argument("--eval-best", action="store_true", help="also grade RUN/best (from --validate-every) on the held-out tracks")
    ap.add_argument("--out", type=Path, default=None, help="the folder of the runs (required unless --replot)")
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--plot", type=Path, default=None)
    ap.add_argument("--replot", type=Path, nargs="+", default=None, help="only draw --plot from these --json files of earlier calls")
    args = ap.parse_args()
    if args.replot:
        if not args.plot:
            ap.error("--replot needs --plot")
        plot([r for f in args.replot for r in json.loads(f.read_text())], args.plot, args.tracks, args.target)
        return
    if args.out is None:
        ap.error("--out is required")

    args.out.mkdir(parents=True, exist_ok=True)
    steps = args.steps * len(args.agents) if len(args.steps) == 1 else args.steps
    results = []
    for agent, n in zip(args.agents, steps, strict=True):
        row = run_agent(agent, n, args)
        results.append(row)
        print(json.dumps({k: v for k, v in row.items() if k != "evaluations"}), flush=True)
        if args.json:
            args.json.write_text(json.dumps(results, indent=2))
        if args.plot:
            plot(results, args.plot, args.tracks, args.target)


if __name__ == "__main__":
    main()
