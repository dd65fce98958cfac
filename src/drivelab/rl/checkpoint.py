"""Checkpoints without pickle: weights and optimizer moments in safetensors, everything else in JSON,
and (for exact resume) the replay buffer as an ``.npz`` of plain arrays (read with ``allow_pickle=False``).

A run folder::

    run.json                 what was trained: agent, env options, hyper-parameters, spaces, seed
    checkpoint/model.safetensors       policy weights (DQN: online q_net and target q_net_target)
    checkpoint/optimizers.safetensors  Adam moments of each optimizer
    checkpoint/state.json    step count, updates, ε, episodes, wall time, optimizer settings
    checkpoint/replay.npz    the replay buffer (omitted with --no-replay or when too large)
    learning_curve.csv/.png  one row per episode
"""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from drivelab.errors import FileFormatError, MissingFileError

RUN_FORMAT = "drivelab-rl-run"
RUN_VERSION = 1


def write_json(path: Path, data: dict[str, Any]) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(data, indent=2, default=_jsonable))
    os.replace(tmp, path)


def _jsonable(o: Any) -> Any:
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, (tuple, set)):
        return list(o)
    if dataclasses.is_dataclass(o) and not isinstance(o, type):
        return {"type": type(o).__name__, **dataclasses.asdict(o)}
    raise TypeError(f"not JSON-serialisable: {type(o).__name__}")


def is_run_dir(path: Path) -> bool:
    p = Path(path) / "run.json"
    if not p.is_file():
        return False
    try:
        return json.loads(p.read_text()).get("format") == RUN_FORMAT
    except (OSError, ValueError):
        return False


def read_run(path: str | os.PathLike[str]) -> dict[str, Any]:
    """run.json of an RL run folder; a clear error for a missing or foreign folder."""
    d = Path(path)
    if not d.is_dir():
        raise MissingFileError(d, "no such RL run folder (made by drivelab rl train --out DIR)")
    p = d / "run.json"
    if not p.is_file():
        raise MissingFileError(p, "not an RL run folder: run.json is missing (made by drivelab rl train --out DIR)")
    try:
        meta = json.loads(p.read_text())
    except ValueError as e:
        raise FileFormatError(p, f"not valid JSON ({e})") from None
    if meta.get("format") != RUN_FORMAT:
        raise FileFormatError(p, f"not a drivelab RL run (format {meta.get('format')!r}, expected {RUN_FORMAT!r})")
    return meta


def save_tensors(tensors: dict[str, Any], path: Path) -> None:
    from safetensors.torch import save_file

    tmp = path.with_suffix(".tmp")
    save_file({k: v.detach().cpu().contiguous() for k, v in tensors.items()}, str(tmp))
    os.replace(tmp, path)


def load_tensors(path: Path) -> dict[str, Any]:
    from safetensors.torch import load_file

    if not path.is_file():
        raise MissingFileError(path, "checkpoint file missing")
    return load_file(str(path))


def optimizer_tensors(prefix: str, opt: Any) -> tuple[dict[str, Any], dict[str, Any]]:
    import torch

    sd = opt.state_dict()
    tensors, scalars = {}, {}
    for idx, st in sd["state"].items():
        for k, v in st.items():
            if torch.is_tensor(v):
                tensors[f"{prefix}.{idx}.{k}"] = v
            else:
                scalars[f"{idx}.{k}"] = v
    return tensors, {"param_groups": sd["param_groups"], "scalars": scalars, "keys": {str(i): list(st) for i, st in sd["state"].items()}}


def load_optimizer(prefix: str, opt: Any, tensors: dict[str, Any], meta: dict[str, Any]) -> None:
    state: dict[int, dict[str, Any]] = {}
    for idx, keys in meta["keys"].items():
        st = {}
        for k in keys:
            st[k] = tensors[f"{prefix}.{idx}.{k}"] if f"{prefix}.{idx}.{k}" in tensors else meta["scalars"][f"{idx}.{k}"]
        state[int(idx)] = st
    opt.load_state_dict({"state": state, "param_groups": meta["param_groups"]})


_BUFFER_FIELDS = ("observations", "next_observations", "actions", "rewards", "dones", "timeouts")


def save_replay(buffer: Any, path: Path) -> None:
    """The buffer's filled arrays as plain arrays (no objects, no pickle)."""
    n = buffer.buffer_size if buffer.full else buffer.pos
    arrays: dict[str, np.ndarray] = {"pos": np.array(buffer.pos), "full": np.array(buffer.full)}
    for name in _BUFFER_FIELDS:
        value = getattr(buffer, name, None)
        if isinstance(value, dict):
            for k, a in value.items():
                arrays[f"{name}__{k}"] = a[:n]
        elif value is not None:
            arrays[name] = value[:n]
    tmp = path.with_name(path.stem + ".tmp.npz")
    np.savez(tmp, **arrays)
    os.replace(tmp, path)


def load_replay(buffer: Any, path: Path) -> None:
    with np.load(path, allow_pickle=False) as z:
        n = None
        for key in z.files:
            if key in ("pos", "full"):
                continue
            name, _, sub = key.partition("__")
            target = getattr(buffer, name)
            target = target[sub] if sub else target
            n = len(z[key])
            if target.shape[1:] != z[key].shape[1:]:
                raise FileFormatError(path, f"replay array {key} has shape {z[key].shape[1:]}, the buffer {target.shape[1:]}")
            target[:n] = z[key]
        buffer.pos, buffer.full = int(z["pos"]), bool(z["full"])
        if n is not None and not buffer.full:
            buffer.pos = n
