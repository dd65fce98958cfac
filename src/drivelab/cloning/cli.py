"""``drivelab train``, ``drivelab evaluate`` and ``drivelab demo``."""

from __future__ import annotations

import argparse
from pathlib import Path

from drivelab.cli import command, track_range


def _train_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("data", nargs="+", type=Path, help="recording folders or driving_log.csv files")
    p.add_argument("--out", type=Path, required=True, help="model folder")
    p.add_argument("--epochs", type=int, default=30)
    p.add_argument("--batch", type=int, default=64)
    p.add_argument("--lr", type=float, default=1e-4)
    p.add_argument("--val", type=float, default=0.2, help="validation fraction")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--patience", type=int, default=5, help="early stopping: epochs without a better validation loss")
    p.add_argument("--label", choices=("steering", "curvature"), default="steering", help="normalised steering, or 1/r (1/m)")
    p.add_argument("--throttle", action="store_true", help="a second output for throttle")
    p.add_argument("--balance", type=float, default=None, metavar="KEEP", help="keep only this fraction of near-zero-steering rows")
    p.add_argument("--side-correction", default="geometric", help="'geometric' (NVIDIA's 2 s rule, default) or a fixed value like 0.2")
    p.add_argument("--workers", type=int, default=None, help="data loader processes")
    p.add_argument("--resume", action="store_true", help="continue an interrupted run from its last completed epoch")


def augment_from_args(side_correction: str):  # noqa: ANN201
    from drivelab.data.augment import AugmentConfig

    if side_correction == "geometric":
        return AugmentConfig()
    try:
        return AugmentConfig(side_correction=float(side_correction))
    except ValueError:
        raise ValueError(f"--side-correction must be 'geometric' or a number, got {side_correction!r}") from None


@command("train", "train PilotNet on driving logs (checkpoints, early stopping, --resume, ONNX export)", _train_args)
def cmd_train(args: argparse.Namespace) -> int:
    from drivelab.cloning.train import TrainConfig, train

    cfg = TrainConfig(epochs=args.epochs, batch=args.batch, lr=args.lr, val=args.val, seed=args.seed, patience=args.patience,
                      label=args.label, throttle=args.throttle, balance=args.balance, workers=args.workers,
                      augment=augment_from_args(args.side_correction))
    res = train(args.data, args.out, cfg, resume=args.resume)
    print(f"trained {res.epochs_done} epochs (best {res.best_epoch}, val mse {min(res.val_mse):.5f}"
          f"{', stopped early' if res.stopped_early else ''}); wrote {args.out}/model.safetensors, model.json, loss.png, model.onnx")
    return 0


def _evaluate_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("model", type=Path, help="model folder")
    p.add_argument("--tracks", type=track_range, default=track_range("10000-10019"), help="track seeds (default 10000-10019, held out)")
    p.add_argument("--laps", type=int, default=1)
    p.add_argument("--speed", type=float, default=9.0, help="set speed in mph")
    p.add_argument("--json", type=Path, default=None)
    p.add_argument("--plots", type=Path, default=None, help="folder for per-track trajectory plots")
    p.add_argument("--no-expert", action="store_true", help="skip the expert's reference row")
    p.add_argument("--backend", choices=("auto", "onnx", "torch"), default="auto")
    p.add_argument("--jobs", type=int, default=1, help="drive this many tracks at once (processes)")
    p.add_argument("--max-seconds", type=float, default=None, help="stop each drive after this much simulated time")


@command("evaluate", "closed-loop evaluation with NVIDIA's autonomy metric, model beside the expert", _evaluate_args)
def cmd_evaluate(args: argparse.Namespace) -> int:
    from drivelab.cloning.evaluate import evaluate_model, table, write_json

    evals = evaluate_model(args.model, args.tracks, args.laps, args.speed, out_dir=str(args.plots) if args.plots else None,
                           expert=not args.no_expert, backend=args.backend, jobs=args.jobs, max_seconds=args.max_seconds)
    print(table(evals))
    if args.json:
        write_json(evals, args.json)
    return 0


def _demo_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", type=Path, default=Path("demo_out"), help="output folder (report.html and everything it shows)")
    p.add_argument("--quick", action="store_true", help="a small run (about 3 minutes)")
    p.add_argument("--seed", type=int, default=0)


@command("demo", "record expert data, train PilotNet, evaluate it on held-out tracks, write report.html", _demo_args)
def cmd_demo(args: argparse.Namespace) -> int:
    from drivelab.cloning.demo import DemoConfig, run_demo

    cfg = DemoConfig.quick(args.seed) if args.quick else DemoConfig(seed=args.seed)
    report = run_demo(args.out, cfg)
    print(f"report: {report}")
    return 0
