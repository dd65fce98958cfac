"""Training PilotNet on driving logs: checkpoints, early stopping, resume, ONNX export.

MODEL_DIR holds ``model.safetensors`` (best weights by validation loss), ``model.json``
(architecture, preprocessing, camera, label, augmentation, data fingerprint, history),
``loss.png`` and ``model.onnx``; ``checkpoint/`` holds the last completed epoch (weights and
optimizer, as safetensors, and ``state.json``). Every file is written to a temporary name and
renamed, and the state names the checkpoint file it belongs to, so a run killed at any moment
resumes (``resume=True``) from its last completed epoch. Augmentation, shuffling and dropout are
seeded per epoch, so a resumed run continues exactly as the uninterrupted one would have.

A log with route commands (``ground_truth.csv``'s ``command`` column, with some command other than
follow) trains the command-conditioned PilotNet of conditional imitation learning: one head per
command over a shared trunk, each sample's loss on its command's head only, and epochs drawn with
every command equally often (:class:`~drivelab.data.dataset.CommandBalancedSampler`).
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from safetensors.torch import load_file, save_file
from tqdm import tqdm

from drivelab._io import atomic_write_text
from drivelab.cloning.card import CARD_NAME, MODEL_FORMAT, MODEL_FORMAT_VERSION, WEIGHTS_NAME, ModelCard
from drivelab.cloning.model import PilotNet, parameter_count
from drivelab.data.augment import AugmentConfig
from drivelab.data.commands import COMMANDS, command_indices, has_commands
from drivelab.data.dataset import DrivingDataset, SampleSpec, cameras_read, make_loader, split_by_row
from drivelab.data.frame_cache import cache_frames
from drivelab.data.preprocess import PreprocessConfig
from drivelab.data.reader import DrivingLog, read_logs
from drivelab.data.udacity import read_json_object
from drivelab.errors import FileFormatError, MissingFileError


@dataclass(frozen=True)
class TrainConfig:
    epochs: int = 30
    batch: int = 64
    lr: float = 1e-4
    val: float = 0.2  #: validation fraction (blocks of consecutive rows)
    seed: int = 0
    patience: int = 5  #: epochs without a better validation loss before stopping
    label: str = "steering"  #: or "curvature" (1/r, the paper's and NVIDIA's label)
    throttle: bool = False  #: a second output for throttle
    balance: float | None = None  #: keep only this fraction of near-zero-steering rows
    workers: int | None = None  #: loader processes (default: leave one core to training)
    threads: int | None = None  #: torch threads (default: torch's)
    cache: bool = True  #: decode each log's frames once into a cache beside it (drivelab.data.frame_cache)
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    preprocess: PreprocessConfig = field(default_factory=PreprocessConfig)

    def __post_init__(self) -> None:
        for f in ("epochs", "batch", "patience"):
            if not isinstance(getattr(self, f), int) or getattr(self, f) < 1:
                raise ValueError(f"TrainConfig.{f} must be an integer >= 1, got {getattr(self, f)!r}")
        if not (self.lr > 0 and math.isfinite(self.lr)):
            raise ValueError(f"TrainConfig.lr must be positive, got {self.lr!r}")
        if not 0 <= self.val < 1:
            raise ValueError(f"TrainConfig.val must be in [0, 1), got {self.val!r}")
        if self.label not in ("steering", "curvature"):
            raise ValueError(f"TrainConfig.label must be 'steering' or 'curvature', got {self.label!r}")

    def resume_key(self) -> dict:
        """The settings a resumed run must share with the interrupted one."""
        d = asdict(self)
        for k in ("epochs", "patience", "workers", "threads", "cache"):
            d.pop(k)
        return json.loads(json.dumps(d))


@dataclass
class TrainResult:
    model_dir: Path
    epochs_done: int
    best_epoch: int
    train_mse: list[float]
    val_mse: list[float]
    stopped_early: bool
    samples_per_s: float
    branches: int = 1  #: 1, or one per route command (drivelab.data.commands.COMMANDS)


def _atomic_save(tensors: dict[str, torch.Tensor], path: Path) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    save_file({k: v.contiguous() for k, v in tensors.items()}, str(tmp))
    os.replace(tmp, path)


def _optimizer_tensors(opt: torch.optim.Optimizer) -> tuple[dict[str, torch.Tensor], dict]:
    """Adam's state as named tensors (safetensors) plus JSON-able scalars: no pickle anywhere."""
    sd = opt.state_dict()
    tensors, scalars = {}, {}
    for pid, st in sd["state"].items():
        for k, val in st.items():
            if torch.is_tensor(val) and val.dim() > 0:
                tensors[f"opt.{pid}.{k}"] = val
            else:
                scalars[f"{pid}.{k}"] = float(val)
    return tensors, {"scalars": scalars, "param_groups": sd["param_groups"]}


def _load_optimizer(opt: torch.optim.Optimizer, tensors: dict[str, torch.Tensor], meta: dict) -> None:
    state: dict[int, dict] = {}
    for key, val in tensors.items():
        if key.startswith("opt."):
            _, pid, k = key.split(".", 2)
            state.setdefault(int(pid), {})[k] = val
    for key, val in meta["scalars"].items():
        pid, k = key.split(".", 1)
        state.setdefault(int(pid), {})[k] = torch.tensor(val)
    opt.load_state_dict({"state": state, "param_groups": meta["param_groups"]})


def camera_of(log: DrivingLog) -> dict | None:
    """The recording's center camera, as model.json keeps it."""
    rec = log.recording
    if rec is not None and "center" in rec.cameras:
        return asdict(rec.cameras["center"])
    return None


def train(
    data: list[str | os.PathLike[str]],
    model_dir: str | os.PathLike[str],
    config: TrainConfig | None = None,
    resume: bool = False,
    progress: bool = True,
    log_fn=print,
) -> TrainResult:  # noqa: ANN001
    cfg = config or TrainConfig()
    out = Path(model_dir)
    ck_dir = out / "checkpoint"
    state_path = ck_dir / "state.json"
    if out.exists() and (out / "model.json").exists() and not resume and state_path.exists():
        raise FileExistsError(f"{out} already holds a training run; pass --resume to continue it or choose another folder")
    ck_dir.mkdir(parents=True, exist_ok=True)
    if cfg.threads:
        torch.set_num_threads(cfg.threads)

    log = read_logs(list(data))
    frames = cache_frames(log, cameras_read(log, cfg.augment), progress) if cfg.cache else None  # of whole logs: before any subset
    if cfg.balance is not None:
        from drivelab.data.analysis import balance_zero_steering

        log = balance_zero_steering(log, cfg.balance, seed=cfg.seed)
    if len(log) < 2:
        raise ValueError(f"{', '.join(str(p) for p in data)}: {len(log)} usable rows (rows with readable images); nothing to train on")
    fingerprint = log.fingerprint()
    tr_idx, va_idx = split_by_row(len(log), cfg.val, seed=cfg.seed)
    if len(tr_idx) == 0:
        raise ValueError(f"no training rows left after a validation split of {cfg.val}; record more data or lower --val")
    commands = command_indices(log)
    branches = len(COMMANDS) if has_commands(commands) else 1
    _say_commands(commands, log_fn)
    spec = SampleSpec(preprocess=cfg.preprocess, label=cfg.label, throttle=cfg.throttle, commands=branches > 1)
    train_ds = DrivingDataset(log.subset(tr_idx), spec, augment=cfg.augment, seed=cfg.seed, frames=frames)
    val_ds = DrivingDataset(log.subset(va_idx), spec, augment=None, frames=frames) if len(va_idx) else None
    workers = cfg.workers if cfg.workers is not None else min(2, max(1, (os.cpu_count() or 2) - 1))

    torch.manual_seed(cfg.seed)
    model = PilotNet(outputs=2 if cfg.throttle else 1, branches=branches).to(memory_format=torch.channels_last)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    history: dict = {"train_mse": [], "val_mse": [], "best_val": None, "best_epoch": 0, "bad_epochs": 0}
    if branches > 1:
        history["val_mse_by_command"] = {c: [] for c in COMMANDS}
    start_epoch = 0
    if resume and state_path.exists():
        state = read_json_object(state_path, "training checkpoint state")
        for key in ("epoch", "checkpoint", "history", "optimizer", "config", "data_fingerprint"):
            if key not in state:
                raise FileFormatError(state_path, f"field {key!r} is missing; delete {ck_dir} to start the run afresh")
        if state.get("branches", 1) != branches:
            raise ValueError(f"{out}: --resume of a run with {state.get('branches', 1)} branch(es), but the data now gives {branches}")
        if state["config"] != cfg.resume_key():
            raise ValueError(
                f"{out}: --resume with other training settings than the interrupted run (saved: {state['config']}, now: {cfg.resume_key()})"
            )
        if state["data_fingerprint"] != fingerprint:
            raise ValueError(
                f"{out}: --resume with other data than the interrupted run (fingerprint {state['data_fingerprint']} vs {fingerprint})"
            )
        try:
            tensors = load_file(str(ck_dir / state["checkpoint"]))
        except Exception as e:  # safetensors' own error type for a truncated file
            raise FileFormatError(
                ck_dir / state["checkpoint"],
                f"not a readable checkpoint ({str(e).strip() or type(e).__name__}); delete {ck_dir} to start the run afresh",
            ) from None
        model.load_state_dict({k[len("model.") :]: v for k, v in tensors.items() if k.startswith("model.")})
        _load_optimizer(opt, tensors, state["optimizer"])
        history, start_epoch = state["history"], state["epoch"]
        log_fn(f"resuming {out} after epoch {start_epoch}")

    n_params = parameter_count(model)
    rate = 0.0
    stopped_early = False
    loader = None
    for epoch in range(start_epoch, cfg.epochs):
        if history["bad_epochs"] >= cfg.patience:
            stopped_early = True
            break
        torch.manual_seed(cfg.seed * 1000 + epoch)  # dropout of this epoch
        if loader is None:
            balance = train_ds.commands if branches > 1 else None  # every command equally often per epoch
            loader = make_loader(train_ds, batch_size=cfg.batch, shuffle=True, workers=workers, seed=cfg.seed, balance=balance)
        loader.sampler.set_epoch(epoch)  # this epoch's order and augmentations
        model.train()
        total, seen = 0.0, 0
        t0 = time.perf_counter()
        bar = tqdm(
            total=len(train_ds),
            unit="sample",
            desc=f"epoch {epoch + 1}/{cfg.epochs}",
            disable=not progress,
            leave=False,
            mininterval=0.5 if sys.stderr.isatty() else 30.0,
        )
        for x, y, *command in loader:
            x = x.contiguous(memory_format=torch.channels_last)
            opt.zero_grad(set_to_none=True)
            loss = torch.nn.functional.mse_loss(model(x, *command), y)  # a branched model: each sample's own branch only
            loss.backward()
            opt.step()
            total += loss.item() * len(x)
            seen += len(x)
            bar.update(len(x))
            bar.set_postfix(mse=f"{total / seen:.5f}")
        bar.close()
        rate = seen / (time.perf_counter() - t0)
        train_mse = total / max(seen, 1)
        val_mse, by_command = evaluate(model, val_ds, cfg.batch) if val_ds is not None else (train_mse, {})
        history["train_mse"].append(train_mse)
        history["val_mse"].append(val_mse)
        for c, values in history.get("val_mse_by_command", {}).items():
            values.append(by_command.get(c))  # None: no validation row of that command
        improved = history["best_val"] is None or val_mse < history["best_val"]
        if improved:
            history["best_val"], history["best_epoch"], history["bad_epochs"] = val_mse, epoch + 1, 0
            _atomic_save(model.state_dict(), out / "model.safetensors")
        else:
            history["bad_epochs"] += 1
        # the epoch's checkpoint, then the state that names it, then the old checkpoint goes
        ck_name = f"last-{epoch + 1:04d}.safetensors"
        opt_tensors, opt_meta = _optimizer_tensors(opt)
        _atomic_save({**{f"model.{k}": v for k, v in model.state_dict().items()}, **opt_tensors}, ck_dir / ck_name)
        atomic_write_text(
            state_path,
            json.dumps(
                {
                    "epoch": epoch + 1,
                    "checkpoint": ck_name,
                    "history": history,
                    "optimizer": opt_meta,
                    "config": cfg.resume_key(),
                    "data_fingerprint": fingerprint,
                    "branches": branches,
                }
            ),
        )
        for old in ck_dir.glob("last-*.safetensors"):
            if old.name != ck_name:
                old.unlink()
        _write_model_json(out, cfg, log, fingerprint, n_params, history, epoch + 1, data, branches)
        plot_loss(history, out / "loss.png")
        per = ", ".join(f"{c} {v:.5f}" for c, v in by_command.items()) if branches > 1 else ""
        log_fn(
            f"epoch {epoch + 1}: train mse {train_mse:.5f}, val mse {val_mse:.5f}{f' ({per})' if per else ''}"
            f"{' (best)' if improved else ''}, {rate:.0f} samples/s"
        )
    else:
        stopped_early = history["bad_epochs"] >= cfg.patience and len(history["train_mse"]) < cfg.epochs
    if not (out / "model.safetensors").exists():
        raise RuntimeError(f"{out}: no epoch completed")
    export_onnx(out)
    h = history
    return TrainResult(out, len(h["train_mse"]), h["best_epoch"], h["train_mse"], h["val_mse"], stopped_early, rate, branches)


def _say_commands(commands: np.ndarray | None, log_fn) -> None:  # noqa: ANN001
    """One line on what the log's route commands make of the model."""
    if commands is None:
        return
    counts = ", ".join(f"{c} {n}" for c, n in zip(COMMANDS, np.bincount(commands, minlength=len(COMMANDS)), strict=True))
    if has_commands(commands):
        log_fn(
            f"the log has route commands ({counts} rows): training a command-conditioned PilotNet, one branch per command "
            "(conditional imitation learning), every command drawn equally often in each epoch"
        )
    else:
        log_fn("the log's route commands are all 'follow': training one branch")


@torch.no_grad()
def evaluate(model: PilotNet, ds: DrivingDataset, batch: int = 128) -> tuple[float, dict[str, float]]:
    """Validation MSE over all rows, and for a branched model per command (the commands that have rows)."""
    model.eval()
    loader = make_loader(ds, batch_size=batch, shuffle=False, workers=0)
    total, n = 0.0, 0
    sums, counts = np.zeros(len(COMMANDS)), np.zeros(len(COMMANDS))
    for x, y, *command in loader:
        pred = model(x.contiguous(memory_format=torch.channels_last), *command)
        total += torch.nn.functional.mse_loss(pred, y, reduction="sum").item() / y.shape[1]
        n += len(x)
        if command:
            np.add.at(sums, command[0].numpy(), ((pred - y) ** 2).mean(dim=1).double().numpy())
            np.add.at(counts, command[0].numpy(), 1)
    by_command = {c: float(sums[k] / counts[k]) for k, c in enumerate(COMMANDS) if counts[k]}
    return total / max(n, 1), by_command


def evaluate_mse(model: PilotNet, ds: DrivingDataset, batch: int = 128) -> float:
    return evaluate(model, ds, batch)[0]


def _write_model_json(
    out: Path, cfg: TrainConfig, log: DrivingLog, fingerprint: str, n_params: int, history: dict, epochs: int, data: list, branches: int
) -> None:
    meta = {
        "format": MODEL_FORMAT,
        "format_version": MODEL_FORMAT_VERSION,
        "architecture": {
            "name": "PilotNet",
            "outputs": 2 if cfg.throttle else 1,
            "branches": branches,
            **({"commands": list(COMMANDS)} if branches > 1 else {}),
            "parameters": n_params,
            "input": [3, 66, 200],
            "input_dtype": "uint8",
            "normalisation": "x / 127.5 - 1 (inside the model)",
        },
        "label": cfg.label,
        "outputs": ["steering" if cfg.label == "steering" else "curvature_inv_m"] + (["throttle"] if cfg.throttle else []),
        "preprocess": cfg.preprocess.to_dict(),
        "camera": camera_of(log),
        "steering_correction": cfg.augment.side_correction,
        "augment": asdict(cfg.augment),
        "data": {"logs": [str(Path(p)) for p in data], "rows": len(log), "fingerprint": fingerprint},
        "epochs": epochs,
        "best_epoch": history["best_epoch"],
        "metrics": {
            "train_mse": history["train_mse"],
            "val_mse": history["val_mse"],
            "best_val_mse": history["best_val"],
            **({"val_mse_by_command": history["val_mse_by_command"]} if "val_mse_by_command" in history else {}),
        },
        "train_config": json.loads(json.dumps(asdict(cfg))),
    }
    atomic_write_text(out / "model.json", json.dumps(meta, indent=2))


def plot_loss(history: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    epochs = np.arange(1, len(history["train_mse"]) + 1)
    fig, ax = plt.subplots(figsize=(6.5, 4))
    ax.plot(epochs, history["train_mse"], "o-", label="training (augmented)")
    ax.plot(epochs, history["val_mse"], "s-", label="validation (center camera)")
    if history["best_epoch"]:
        ax.axvline(history["best_epoch"], color="gray", ls=":", label=f"best epoch {history['best_epoch']}")
    ax.set_xlabel("epoch")
    ax.set_ylabel("MSE")
    ax.set_yscale("log")
    ax.set_title("The loss function during training")
    ax.legend()
    fig.tight_layout()
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    os.replace(tmp, path)


def load_model(model_dir: str | os.PathLike[str]) -> tuple[PilotNet, ModelCard]:
    """A trained model and its card; weights from safetensors (no code is executed). Errors name the file."""
    d = Path(model_dir)
    card_path, weights = d / CARD_NAME, d / WEIGHTS_NAME
    if not d.is_dir():
        raise MissingFileError(d, "no such model folder")
    for p in (card_path, weights):
        if not p.exists():
            raise MissingFileError(p, f"missing: {d} is not a drivelab model folder (it needs {CARD_NAME} and {WEIGHTS_NAME})")
    card = ModelCard.read(card_path)
    model = PilotNet(outputs=card.outputs, branches=card.branches)
    try:
        tensors = load_file(str(weights))
    except Exception as e:  # safetensors raises its own error type for truncated or foreign files
        raise FileFormatError(
            weights,
            f"not a readable safetensors file ({str(e).strip() or type(e).__name__}); "
            "the file is truncated or damaged: retrain, or copy it again",
        ) from None
    try:
        model.load_state_dict(tensors)
    except RuntimeError as e:
        first = str(e).splitlines()[0]
        raise FileFormatError(
            weights,
            f"weights do not fit a PilotNet with {card.outputs} output(s) and {card.branches} branch(es) as {CARD_NAME} says ({first})",
        ) from None
    return model.eval(), card


class _AllBranches(torch.nn.Module):
    """A branched PilotNet as ONNX exports it: every branch's outputs side by side, the driver picks its command's."""

    def __init__(self, model: PilotNet) -> None:
        super().__init__()
        self.model = model

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.model.all_branches(x).flatten(1)


def export_onnx(model_dir: str | os.PathLike[str]) -> Path:
    """model.onnx beside the weights: input 'image' uint8 (N, 3, 66, 200), output 'output' (N, outputs); for a
    branched model (N, branches · outputs), branch-major: branch b's outputs are columns b · outputs ... (b + 1) · outputs − 1."""
    import warnings

    d = Path(model_dir)
    model, card = load_model(d)
    exported = _AllBranches(model) if card.branches > 1 else model
    x = torch.zeros(1, 3, 66, 200, dtype=torch.uint8)
    tmp = d / ".model.onnx.tmp"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(
            exported,
            (x,),
            str(tmp),
            input_names=["image"],
            output_names=["output"],
            dynamic_axes={"image": {0: "batch"}, "output": {0: "batch"}},
            dynamo=False,
        )
    os.replace(tmp, d / "model.onnx")
    return d / "model.onnx"
