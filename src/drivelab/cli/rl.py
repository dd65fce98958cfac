"""``drivelab rl ...``: deep reinforcement learning (``rl train``, ``rl sweep``, ``rl score``, ``rl agents``)."""

from __future__ import annotations

import argparse
from pathlib import Path

from drivelab._ray import RAY_HINT
from drivelab.cli.common import track_range
from drivelab.rl.options import DEFAULT_EVAL_EVERY, DEFAULT_VAL_MAX_SECONDS, DEFAULT_VAL_TRACKS


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "rl",
        help="deep reinforcement learning: train agents on LaneFollow-v0 (or a gymnasium env with --env)",
        description="Deep reinforcement learning (the paper's §5-6). Evaluate a LaneFollow-v0 run with drivelab evaluate RUN_DIR, "
        "a run trained with --env with drivelab rl score RUN_DIR.",
    )
    rl = p.add_subparsers(dest="rl_command", required=True, metavar="RL_COMMAND")

    t = rl.add_parser("train", help="train an agent into a run folder (checkpoints, learning curve, --resume)")
    t.add_argument("--agent", required=True, help="qlearning, dqn-waypoints, dqn-flatten, dqn-cnn, dqn-pre-cnn or sac (drivelab rl agents)")
    t.add_argument("--steps", type=int, default=None, help="total env steps of the run (default: the agent's)")
    t.add_argument(
        "--envs",
        type=int,
        default=2,
        help="parallel envs (default 2): in subprocesses for agents that render a camera (one per core), in this process for "
        "ground-truth observations (a step costs less than a subprocess's round trip)",
    )
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--out", required=True, type=Path, help="the run folder")
    t.add_argument("--resume", action="store_true", help="continue the run in --out from its last checkpoint")
    t.add_argument(
        "--env",
        default=None,
        help="a gymnasium id instead of drivelab/LaneFollow-v0, for --agent dqn-cnn (e.g. CarRacing-v3: discrete actions, "
        "4 frames held, gray 64x64, 4 stacked; validated by its mean return, --val-tracks/--val-seconds do not apply; "
        "grade it with drivelab rl score; needs Box2D: pip install -e '.[bench]')",
    )
    t.add_argument("--pretrained", default=None, help="dqn-pre-cnn: a model folder from drivelab train")
    t.add_argument("--fine-tune", action="store_true", help="dqn-pre-cnn: train the PilotNet trunk too (default: frozen)")
    t.add_argument("--buffer", type=int, default=None, help="replay capacity in transitions (default: the agent's)")
    t.add_argument(
        "--hyper",
        type=_key_value,
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override one of the agent's hyper-parameters, e.g. --hyper learning_rate=3e-4 (repeatable; the scalar fields of its "
        "DQNConfig, SACConfig or QLearningConfig in drivelab.rl.agents; a bad key lists the valid ones)",
    )
    t.add_argument("--checkpoint-every", type=int, default=10_000, help="env steps between checkpoints (default 10000)")
    t.add_argument("--no-replay", action="store_true", help="do not save the replay buffer with checkpoints (resume refills it)")
    t.add_argument("--no-progress", action="store_true", help="no progress bar")
    t.add_argument("--stop-after", type=int, default=None, help="stop (checkpointed, resumable with --resume) at this many env steps")
    t.add_argument(
        "--max-minutes",
        type=float,
        default=None,
        help="stop (checkpointed, resumable) after this many minutes of this call's training (validation excluded)",
    )
    t.add_argument("--threads", type=int, default=1, help="torch threads of the learner (default 1: fastest for these networks)")
    t.add_argument(
        "--eval-every",
        type=int,
        default=DEFAULT_EVAL_EVERY,
        help=f"validate every N env steps and keep the best policy as OUT/best (default {DEFAULT_EVAL_EVERY}; 0: never)",
    )
    t.add_argument(
        "--val-tracks",
        type=track_range,
        default=list(DEFAULT_VAL_TRACKS),
        help=f"validation tracks, among the reserved 9990-9999 (never trained on; default "
        f"{DEFAULT_VAL_TRACKS[0]}-{DEFAULT_VAL_TRACKS[-1]}), one lap each",
    )
    t.add_argument(
        "--val-seconds",
        type=float,
        default=DEFAULT_VAL_MAX_SECONDS,
        help=f"a validation drive ends after a lap or this many simulated seconds (default {DEFAULT_VAL_MAX_SECONDS:g})",
    )
    t.set_defaults(handler=_train)

    sw = rl.add_parser(
        "sweep",
        help="agents x seeds x hyper-parameters as Ray Tune trials; a table (mean ± std over seeds) and a plot",
        description="Train every agent x grid setting x seed as one Ray Tune trial (a drivelab rl train run, validated as it "
        "validates) and write OUT/sweep.csv, OUT/sweep.md (mean ± std over the seeds) and OUT/learning_curves.png. The "
        "figures come back to this process as Tune metrics (no shared filesystem needed); --resume runs only the trials "
        f"not yet recorded in OUT/trials/. Needs Ray: {RAY_HINT}",
    )
    sw.add_argument("--agents", required=True, type=_names, help="agents, comma-separated, e.g. dqn-waypoints,sac (drivelab rl agents)")
    sw.add_argument("--seeds", type=_seeds, default=[0], help="training seeds: '0-2' or '0,3,5' (default 0)")
    sw.add_argument("--steps", type=int, default=None, help="env steps of every trial (default: each agent's own)")
    sw.add_argument(
        "--grid",
        type=_key_values,
        action="append",
        default=[],
        metavar="KEY=V1,V2",
        help="hyper-parameter values to try, e.g. --grid learning_rate=1e-4,5e-4 (repeatable: every combination is a setting; "
        "KEY: a scalar field of every agent's DQNConfig, SACConfig or QLearningConfig)",
    )
    sw.add_argument("--out", required=True, type=Path, help="the sweep folder")
    sw.add_argument(
        "--ray",
        nargs="?",
        const=None,
        default=None,
        metavar="ADDRESS",
        help="join the Ray cluster at ADDRESS ('auto', HOST:6379 or ray://HOST:10001); without ADDRESS (or without --ray) "
        "a local Ray instance of --cpus CPUs is started",
    )
    sw.add_argument("--cpus", type=int, default=None, help="CPUs of the local Ray instance (default: the CPUs this process may use)")
    sw.add_argument(
        "--cpus-per-trial",
        type=float,
        default=1.0,
        help="Ray CPUs each trial holds (default 1; give --envs N trials N): trials run side by side as the CPUs allow",
    )
    sw.add_argument("--resume", action="store_true", help="continue the sweep in --out: recorded trials are not run again")
    sw.add_argument("--envs", type=int, default=1, help="envs per trial (default 1: the sweep runs trials side by side instead)")
    sw.add_argument("--buffer", type=int, default=None, help="replay capacity of every trial (default: the agent's)")
    sw.add_argument("--pretrained", default=None, help="dqn-pre-cnn: a model folder from drivelab train (readable on every node)")
    sw.add_argument("--threads", type=int, default=1, help="torch threads of each trial's learner (default 1)")
    sw.add_argument("--eval-every", type=int, default=DEFAULT_EVAL_EVERY, help=f"validate every N env steps (default {DEFAULT_EVAL_EVERY})")
    sw.add_argument(
        "--val-tracks",
        type=track_range,
        default=list(DEFAULT_VAL_TRACKS),
        help=f"validation tracks among the reserved 9990-9999 (default {DEFAULT_VAL_TRACKS[0]}-{DEFAULT_VAL_TRACKS[-1]})",
    )
    sw.add_argument(
        "--val-seconds",
        type=float,
        default=DEFAULT_VAL_MAX_SECONDS,
        help=f"a validation drive ends after a lap or this many simulated seconds (default {DEFAULT_VAL_MAX_SECONDS:g})",
    )
    sw.add_argument(
        "--checkpoint-every",
        type=int,
        default=10_000,
        help="env steps between a trial's checkpoints (an interrupted trial continues from its last; default 10000)",
    )
    sw.add_argument("--no-progress", action="store_true", help="no progress bar")
    sw.set_defaults(handler=_sweep)

    sc = rl.add_parser(
        "score",
        help="mean return of a run trained on a foreign env (--env): one episode per test seed",
        description="A run trained with --env (e.g. CarRacing-v3): its greedy policy's return (the env's own reward) "
        "over --episodes episodes with reset seeds from --first-seed on (never trained or validated on). "
        "LaneFollow-v0 runs are graded by drivelab evaluate.",
    )
    sc.add_argument("run", type=Path, help="the run folder (its best checkpoint; RUN/checkpoint: the last)")
    sc.add_argument("--episodes", type=int, default=20)
    sc.add_argument("--first-seed", type=int, default=None, help="reset seed of the first episode (default 2000000)")
    sc.add_argument("--json", type=Path, default=None, help="also write the figures here")
    sc.add_argument("--no-progress", action="store_true", help="no progress bar")
    sc.set_defaults(handler=_score)

    a = rl.add_parser("agents", help="list the agents")
    a.set_defaults(handler=_agents)


def _key_value(text: str) -> tuple[str, str]:
    """'learning_rate=3e-4' -> ('learning_rate', '3e-4') (the library converts and checks the value)."""
    key, eq, value = text.partition("=")
    if not eq or not key.strip() or not value.strip():
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE, e.g. learning_rate=3e-4, got {text!r}")
    return key.strip(), value.strip()


def _names(text: str) -> list[str]:
    names = [n.strip() for n in text.split(",") if n.strip()]
    if not names:
        raise argparse.ArgumentTypeError(f"expected names, comma-separated, e.g. dqn-waypoints,sac, got {text!r}")
    return names


def _seeds(text: str) -> list[int]:
    try:
        return track_range(text)
    except argparse.ArgumentTypeError:
        raise argparse.ArgumentTypeError(f"expected training seeds (integers >= 0) like '0', '0-2' or '0,3,5', got {text!r}") from None


def _key_values(text: str) -> tuple[str, tuple[str, ...]]:
    """'learning_rate=1e-4,5e-4' -> ('learning_rate', ('1e-4', '5e-4')) (the library converts and checks the values)."""
    key, eq, values = text.partition("=")
    vals = tuple(v.strip() for v in values.split(",") if v.strip())
    if not eq or not key.strip() or not vals:
        raise argparse.ArgumentTypeError(f"expected KEY=V1,V2, e.g. learning_rate=1e-4,5e-4, got {text!r}")
    return key.strip(), vals


def _train(args: argparse.Namespace) -> int:
    from drivelab.rl.agents import agent_spec
    from drivelab.rl.options import TrainOptions
    from drivelab.rl.train import train

    agent_spec(args.agent)  # a bad name fails before anything is built
    state = train(
        TrainOptions(
            agent=args.agent,
            out=args.out,
            steps=args.steps,
            n_envs=args.envs,
            seed=args.seed,
            resume=args.resume,
            env_id=args.env,
            pretrained=args.pretrained,
            freeze=not args.fine_tune,
            buffer_size=args.buffer,
            hyper_overrides=tuple(args.hyper),
            checkpoint_every=args.checkpoint_every,
            save_replay=not args.no_replay,
            progress=not args.no_progress,
            stop_after=args.stop_after,
            max_minutes=args.max_minutes,
            torch_threads=args.threads,
            eval_every=args.eval_every,
            val_tracks=tuple(args.val_tracks),
            val_max_seconds=args.val_seconds,
        )
    )
    wall = state["wall_s"]
    print(
        f"{args.out}: {state['num_timesteps']:,} env steps, {state['episodes']} episodes, {wall / 60:.1f} min "
        f"({state['num_timesteps'] / max(wall, 1e-9):.0f} steps/s, learner {state['learner_s'] / max(wall, 1e-9):.0%} of the time); "
        f"curve in {args.out / 'learning_curve.png'}"
    )
    from drivelab.rl.validate import ReturnScore, ScenarioScore, read_best

    best = read_best(args.out)
    if isinstance(best, ReturnScore):
        print(
            f"best checkpoint {args.out / 'best'}: {best.env_steps:,} steps, mean return {best.mean_return:.1f} over "
            f"{best.episodes} validation episodes (drivelab rl score {args.out} grades it on 20 test episodes)"
        )
    elif isinstance(best, ScenarioScore):
        print(
            f"best checkpoint {args.out / 'best'}: {best.env_steps:,} steps, driving score {best.driving_score:.1f} over "
            f"{best.runs} validation scenario runs, {best.collisions} collisions (drivelab evaluate {args.out} --scenario all grades it)"
        )
    elif best is not None:
        print(
            f"best checkpoint {args.out / 'best'}: {best.env_steps:,} steps, {best.clean_laps}/{best.tracks} clean validation laps, "
            f"autonomy {best.autonomy_pct:.1f} %, RMSE {best.lateral_rmse_m:.3f} m (drivelab evaluate {args.out} drives it; "
            f"{args.out / 'checkpoint'}: the last)"
        )
    return 0


def _sweep(args: argparse.Namespace) -> int:
    from drivelab.rl.sweep import SweepOptions, sweep

    result = sweep(
        SweepOptions(
            agents=tuple(args.agents),
            seeds=tuple(args.seeds),
            out=args.out,
            steps=args.steps,
            grid=tuple(args.grid),
            ray_address=args.ray,
            num_cpus=args.cpus,
            cpus_per_trial=args.cpus_per_trial,
            resume=args.resume,
            n_envs=args.envs,
            eval_every=args.eval_every,
            val_tracks=tuple(args.val_tracks),
            val_max_seconds=args.val_seconds,
            buffer_size=args.buffer,
            pretrained=args.pretrained,
            torch_threads=args.threads,
            checkpoint_every=args.checkpoint_every,
            progress=not args.no_progress,
        )
    )
    print(result.markdown)
    n = len(result.trials)
    print(
        f"{args.out}: {n - len(result.unfinished)}/{n} trials recorded ({len(result.ran)} run by this call); "
        f"{args.out / 'sweep.csv'}, {args.out / 'learning_curves.png'}"
    )
    for name, error in result.errors.items():
        print(f"trial {name} failed: {error}")
    if result.unfinished:
        print(f"{len(result.unfinished)} trial(s) unfinished: rerun the same command with --resume to run them")
        return 1
    return 0


def _score(args: argparse.Namespace) -> int:
    import json

    from drivelab._io import atomic_write_text
    from drivelab.errors import ConfigError
    from drivelab.rl.agents import check_positive_int
    from drivelab.rl.foreign import FOREIGN_TEST_SEED, score
    from drivelab.rl.runfolder import run_and_checkpoint

    run, checkpoint = run_and_checkpoint(args.run)
    first = FOREIGN_TEST_SEED if args.first_seed is None else args.first_seed
    if first < 0:
        raise ConfigError(f"--first-seed must be >= 0 (a reset seed), got {first}")
    s = score(run, checkpoint, check_positive_int("--episodes", args.episodes), first, progress=not args.no_progress)
    print(
        f"{args.run}: mean return {s['mean_return']:.1f} ± {s['std_return']:.1f} over {s['episodes']} episodes "
        f"(min {s['min_return']:.1f}, max {s['max_return']:.1f}; seeds {first}-{first + s['episodes'] - 1}; {s['wall_s']:.0f} s)"
    )
    if args.json is not None:
        atomic_write_text(args.json, json.dumps(s, indent=1) + "\n")
    return 0


def _agents(args: argparse.Namespace) -> int:
    from drivelab.rl.agents import AGENTS

    for a in AGENTS.values():
        print(f"{a.name:14s} {a.default_steps:>8,} steps  {a.description}")
    return 0
