"""The run folder: its layout, run.json, and saving and loading policies without pickle.

Weights and optimizer moments go in safetensors, everything else in JSON, and (for exact resume)
the replay buffer in an ``.npz`` of plain arrays (read with ``allow_pickle=False``)::

    run.json                 what was trained: agent, env options, hyper-parameters, spaces, seed
    checkpoint/model.safetensors       policy weights (DQN: online q_net and target q_net_target)
    checkpoint/qtable.safetensors      Q-learning: the Q-table instead
    checkpoint/optimizers.safetensors  Adam moments of each optimizer
    checkpoint/state.json    step count, updates, ε, episodes, wall time, optimizer settings
    checkpoint/replay.npz    the replay buffer (omitted with --no-replay or when too large)
    best/                    the best-scoring policy (weights, state.json, score.json: drivelab.rl.validate)
    pretrained/              dqn-pre-cnn with a frozen trunk: the cloned model the features come from
    learning_curve.csv/.png  one row per episode and per validation (drivelab.rl.learning_curve)

Both the trainer and the RL pilot read and write run folders through this module only.
"""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import safetensors.numpy

from drivelab.errors import FileFormatError, IncompatibleModelError, MissingFileError

# torch (and safetensors.torch, which needs it) are imported where they are used: reading run.json stays light.

RUN_FORMAT = "drivelab-rl-run"
RUN_VERSION = 1
BEST_DIR = "best"  #: in a run folder: the best-scoring checkpoint (policy weights, state.json, score.json)
LAST_DIR = "checkpoint"  #: in a run folder: the last checkpoint (with optimizer moments and replay, for --resume)
CANDIDATE_DIR = "candidate"  #: in a run folder: the policy being validated (transient)
SCORE_NAME = "score.json"
PRETRAINED_DIR = "pretrained"  #: in a run folder: the cloned model whose frozen trunk makes a dqn-pre-cnn agent's features
#: sub-folders of a run that hold a policy: ``drivelab evaluate RUN/best`` or ``RUN/checkpoint`` (the last)
CHECKPOINT_NAMES = (BEST_DIR, LAST_DIR)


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


def json_norm(x: Any) -> Any:
    """``x`` as it reads back from JSON (tuples as lists, NumPy scalars as numbers), to compare it with run.json."""
    return json.loads(json.dumps(x, default=_jsonable))


def describe_space(space: Any) -> Any:
    """A gymnasium space as run.json keeps it."""
    if isinstance(space, gym.spaces.Dict):
        return {k: describe_space(s) for k, s in space.spaces.items()}
    if isinstance(space, gym.spaces.Discrete):
        return {"type": "Discrete", "n": int(space.n)}
    return {"type": type(space).__name__, "shape": list(space.shape), "dtype": str(space.dtype)}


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


def run_and_checkpoint(path: str | Path) -> tuple[Path, str | None]:
    """``RUN`` -> (RUN, None: the default checkpoint); ``RUN/best`` or ``RUN/checkpoint`` -> (RUN, that name)."""
    p = Path(path)
    if p.name in CHECKPOINT_NAMES and not is_run_dir(p) and is_run_dir(p.parent):
        return p.parent, p.name
    return p, None


def best_dir(run: Path) -> Path | None:
    """``RUN/best`` (or ``RUN/best.old`` left by a crash mid-swap); None before the first validation."""
    for name in (BEST_DIR, BEST_DIR + ".old"):
        d = Path(run) / name
        if (d / SCORE_NAME).is_file():
            return d
    return None


def default_checkpoint(run: Path) -> str:
    """``best`` when the run has a validated best checkpoint, else ``checkpoint`` (the last)."""
    best = best_dir(run)
    return best.name if best is not None else LAST_DIR


def checkpoint_dir(run: Path, checkpoint: str) -> Path:
    """``RUN/checkpoint``, refused clearly when it holds no saved policy."""
    ckpt = run / checkpoint
    if not (ckpt / "state.json").is_file():
        raise MissingFileError(ckpt / "state.json", "no such checkpoint in this RL run (train it first)")
    return ckpt


def read_state(ckpt: Path) -> dict[str, Any]:
    """A checkpoint's state.json (step count, episodes, wall time, ...)."""
    return json.loads((ckpt / "state.json").read_text())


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


def save_qtable(q: np.ndarray, folder: Path) -> None:
    tmp = folder / "qtable.tmp.safetensors"
    safetensors.numpy.save_file({"q": q}, str(tmp))
    tmp.replace(folder / "qtable.safetensors")


def load_qtable(q: np.ndarray, ckpt: Path, agent: str) -> None:
    """The checkpoint's Q-table into ``q`` (the agent's table, of the shape its state grid and actions give)."""
    saved = safetensors.numpy.load_file(str(ckpt / "qtable.safetensors"))["q"]
    if saved.shape != q.shape:
        raise IncompatibleModelError(f"{ckpt}: Q-table of shape {saved.shape}, the agent {agent} needs {q.shape}")
    q[:] = saved


def _policy_tensors(model: Any) -> dict[str, Any]:
    """The policy's tensors, each stored once: PPO's actor and critic share one feature extractor under three names
    (``features_extractor``, ``pi_…``, ``vf_…``), and safetensors refuses tensors that share memory."""
    tensors, seen = {}, set()
    for name, t in model.policy.state_dict().items():
        key = (t.data_ptr(), tuple(t.shape))
        if t.numel() and key in seen:
            continue
        seen.add(key)
        tensors[name] = t
    if getattr(model, "log_ent_coef", None) is not None:
        tensors["sac.log_ent_coef"] = model.log_ent_coef.detach()
    return tensors


def _optimizers(model: Any) -> dict[str, Any]:
    if hasattr(model, "q_net") or not hasattr(model, "actor"):  # DQN, PPO: one optimizer for the whole policy
        return {"policy": model.policy.optimizer}
    opts = {"actor": model.actor.optimizer, "critic": model.critic.optimizer}
    if getattr(model, "ent_coef_optimizer", None) is not None:
        opts["ent_coef"] = model.ent_coef_optimizer
    return opts


def save_sb3_policy(model: Any, folder: Path, state: dict[str, Any]) -> None:
    """The weights and state.json only: what the RL pilot loads (``RUN/best``)."""
    save_tensors(_policy_tensors(model), folder / "model.safetensors")
    write_json(folder / "state.json", dict(state, policy_only=True))


def save_sb3_checkpoint(model: Any, ckpt: Path, state: dict[str, Any], with_replay: bool) -> None:
    tensors = _policy_tensors(model)
    opt_tensors: dict[str, Any] = {}
    opt_meta: dict[str, Any] = {}
    for name, opt in _optimizers(model).items():
        t, m = optimizer_tensors(name, opt)
        opt_tensors.update(t)
        opt_meta[name] = m
    save_tensors(tensors, ckpt / "model.safetensors")
    save_tensors(opt_tensors, ckpt / "optimizers.safetensors") if opt_tensors else None
    state = dict(
        state,
        n_updates=int(model._n_updates),
        n_calls=int(getattr(model, "_n_calls", 0)),
        exploration_rate=float(getattr(model, "exploration_rate", 0.0)),
        optimizers=opt_meta,
        replay=bool(with_replay and getattr(model, "replay_buffer", None) is not None),
    )
    if state["replay"]:
        save_replay(model.replay_buffer, ckpt / "replay.npz")
    write_json(ckpt / "state.json", state)


def load_policy_weights(model: Any, ckpt: Path) -> dict[str, Any]:
    """Load a checkpoint's weights into a freshly built model; a model of another shape is refused clearly."""
    import torch

    tensors = load_tensors(ckpt / "model.safetensors")
    log_ent = tensors.pop("sac.log_ent_coef", None)
    own = model.policy.state_dict()
    stored = {(t.data_ptr(), tuple(t.shape)): name for name, t in own.items() if name in tensors}
    for name, t in own.items():  # a name stored once under another (:func:`_policy_tensors`)
        alias = stored.get((t.data_ptr(), tuple(t.shape)))
        if name not in tensors and alias is not None and t.numel():
            tensors[name] = tensors[alias]
    bad = sorted(set(own) ^ set(tensors)) + [k for k in own if k in tensors and own[k].shape != tensors[k].shape]
    if bad:
        raise IncompatibleModelError(f"{ckpt}: the checkpoint does not fit this agent's network (first mismatch: {bad[0]})")
    model.policy.load_state_dict(tensors)
    if log_ent is not None and getattr(model, "log_ent_coef", None) is not None:
        with torch.no_grad():
            model.log_ent_coef.copy_(log_ent)
    return read_state(ckpt)


def load_sb3_checkpoint(model: Any, ckpt: Path) -> dict[str, Any]:
    state = load_policy_weights(model, ckpt)
    if (ckpt / "optimizers.safetensors").exists():
        opt_tensors = load_tensors(ckpt / "optimizers.safetensors")
        for name, opt in _optimizers(model).items():
            if name in state["optimizers"]:
                load_optimizer(name, opt, opt_tensors, state["optimizers"][name])
    model.num_timesteps = int(state["num_timesteps"])
    model._n_updates = int(state["n_updates"])
    if hasattr(model, "_n_calls"):
        model._n_calls = int(state["n_calls"])
    if hasattr(model, "exploration_rate"):
        model.exploration_rate = float(state["exploration_rate"])
    if state.get("replay") and (ckpt / "replay.npz").exists():
        load_replay(model.replay_buffer, ckpt / "replay.npz")
    return state
