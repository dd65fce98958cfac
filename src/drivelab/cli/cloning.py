"""``drivelab train``: behavioral cloning of PilotNet on driving logs."""

from __future__ import annotations

import argparse
from pathlib import Path

from drivelab.cli.common import training_fields


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "train",
        help="train PilotNet on driving logs (checkpoints, early stopping, --resume, ONNX export)",
        description="train PilotNet on driving logs (checkpoints, early stopping, --resume, ONNX export)",
    )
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
    p.add_argument("--no-cache", action="store_true", help="decode JPEGs per sample instead of once into .drivelab_cache/ beside each log")
    p.set_defaults(handler=cmd_train)


def augment_from_args(side_correction: str):  # noqa: ANN201 - imports stay lazy
    from drivelab.data.augment import AugmentConfig

    if side_correction == "geometric":
        return AugmentConfig()
    try:
        return AugmentConfig(side_correction=float(side_correction))
    except ValueError:
        raise ValueError(f"--side-correction must be 'geometric' or a number, got {side_correction!r}") from None


def cmd_train(args: argparse.Namespace) -> int:
    from drivelab.cloning.train import TrainConfig, train

    cfg = TrainConfig(
        **training_fields(args),  # type: ignore[arg-type]
        label=args.label,
        throttle=args.throttle,
        augment=augment_from_args(args.side_correction),
        cache=not args.no_cache,
    )
    res = train(args.data, args.out, cfg, resume=args.resume)
    print(
        f"trained {res.epochs_done} epochs (best {res.best_epoch}, val mse {min(res.val_mse):.5f}"
        f"{', stopped early' if res.stopped_early else ''})"
        f"{f', a command-conditioned model with {res.branches} branches' if res.branches > 1 else ''}; "
        f"wrote {args.out}/model.safetensors, model.json, loss.png, model.onnx"
    )
    return 0
