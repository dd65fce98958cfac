"""The sweep's table and plot: each setting's figures as mean ± std over its seeds (``sweep.csv``, ``sweep.md``, one row
per trial in ``sweep_trials.csv``), and the learning curves of every trial (``learning_curves.png``: one colour per
setting, seeds thin, their mean thick). Written from the trials' records alone (:mod:`drivelab.rl.sweep`)."""

from __future__ import annotations

import csv
import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from drivelab._io import atomic_write_text

if TYPE_CHECKING:
    from drivelab.rl.sweep import Trial

#: the figures of a trial that the table gives as mean ± std over seeds: (key, heading)
FIGURES: tuple[tuple[str, str], ...] = (
    ("best_clean_laps", "best val. clean laps"),
    ("best_autonomy_pct", "best val. autonomy %"),
    ("best_rmse_m", "best val. RMSE m"),
    ("best_env_steps", "best at env steps"),
    ("last_clean_laps", "last val. clean laps"),
    ("last_autonomy_pct", "last val. autonomy %"),
    ("env_steps_per_s", "env steps/s"),
    ("train_min", "training min"),
    ("wall_min", "training + validation min"),
)


def mean_std(values: Sequence[float]) -> tuple[float, float]:
    """Mean and sample standard deviation (n − 1) of the finite values; (nan, nan) for none, std nan for one."""
    v = np.array([x for x in values if x is not None and math.isfinite(x)], float)
    if len(v) == 0:
        return math.nan, math.nan
    return float(v.mean()), float(v.std(ddof=1)) if len(v) > 1 else math.nan


def _cell(mean: float, std: float, digits: int) -> str:
    if not math.isfinite(mean):
        return "—"
    return f"{mean:.{digits}f}" + (f" ± {std:.{digits}f}" if math.isfinite(std) else "")


_DIGITS = {"best_rmse_m": 3, "best_env_steps": 0, "env_steps_per_s": 0, "train_min": 2, "wall_min": 2}


def _figure(rec: dict[str, Any], key: str) -> float:
    v = rec.get(key)
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else math.nan


def write_tables(out: Path, trials: Sequence[Trial], records: dict[str, dict[str, Any]]) -> tuple[list[dict[str, Any]], str]:
    """sweep_trials.csv (a row per recorded trial), sweep.csv and sweep.md (a row per agent × setting, mean ± std over
    its recorded seeds); returns sweep.csv's rows and the markdown."""
    keys = list(dict.fromkeys(k for t in trials for k, _ in t.hyper))
    per_trial = [records[t.name] for t in trials if t.name in records]
    trial_fields = ["trial", "agent", "setting", *keys, "seed", "env_steps", "episodes", "best_tracks"] + [k for k, _ in FIGURES]
    _write_csv(
        out / "sweep_trials.csv",
        trial_fields,
        [{**{k: rec.get(k, "") for k in trial_fields}, **dict(map(tuple, rec["hyper"]))} for rec in per_trial],
    )
    groups: dict[tuple[str, str], list[Trial]] = {}
    for t in trials:
        groups.setdefault((t.agent, t.setting), []).append(t)
    rows: list[dict[str, Any]] = []
    for (agent, setting), members in groups.items():
        recs = [records[t.name] for t in members if t.name in records]
        row: dict[str, Any] = {"agent": agent, "setting": setting, **dict(members[0].hyper)}
        row["seeds"] = " ".join(str(r["seed"]) for r in recs)
        row["n"] = len(recs)
        row["val_tracks"] = int(max((_figure(r, "best_tracks") for r in recs), default=0) or 0) if recs else 0
        for key, _ in FIGURES:
            mean, std = mean_std([_figure(r, key) for r in recs])
            row[f"{key}_mean"], row[f"{key}_std"] = round(mean, 6), round(std, 6)
        rows.append(row)
    fields = ["agent", "setting", *keys, "seeds", "n", "val_tracks"] + [f"{k}_{s}" for k, _ in FIGURES for s in ("mean", "std")]
    _write_csv(out / "sweep.csv", fields, rows)
    head = ["agent", "setting", "seeds"] + [h for _, h in FIGURES]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for row in rows:
        cells = [row["agent"], f"`{row['setting']}`", row["seeds"] or "—"]
        for key, _ in FIGURES:
            cell = _cell(row[f"{key}_mean"], row[f"{key}_std"], _DIGITS.get(key, 1))
            cells.append(f"{cell} / {row['val_tracks']}" if key.endswith("clean_laps") and cell != "—" else cell)
        lines.append("| " + " | ".join(cells) + " |")
    markdown = "\n".join(lines) + "\n"
    atomic_write_text(out / "sweep.md", markdown)
    return rows, markdown


def _write_csv(path: Path, fields: list[str], rows: list[dict[str, Any]]) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    with tmp.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=fields, extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)
    os.replace(tmp, path)


def _smooth(y: np.ndarray) -> tuple[np.ndarray, int]:
    k = max(1, min(20, len(y) // 5))
    return np.convolve(y, np.ones(k) / k, mode="valid"), k


def _mean_curve(curves: list[tuple[np.ndarray, np.ndarray]], points: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray] | None:
    """The seeds' mean on the env steps they all reached (``points``, or 60 steps across that range)."""
    curves = [(x, y) for x, y in curves if len(x)]
    if not curves:
        return None
    lo, hi = max(float(x[0]) for x, _ in curves), min(float(x[-1]) for x, _ in curves)
    if hi < lo:
        return None
    grid = np.linspace(lo, hi, 60) if points is None else np.array(sorted(p for p in set(points.tolist()) if lo <= p <= hi), float)
    if len(grid) == 0:
        return None
    return grid, np.mean([np.interp(grid, x, y) for x, y in curves], axis=0)


def plot_learning_curves(png: Path, trials: Sequence[Trial], records: dict[str, dict[str, Any]]) -> None:
    """learning_curves.png: the episode return (running mean), clean validation laps % and validation autonomy % against
    env steps; one colour per agent × setting, each seed a thin line, the mean over the seeds thick."""
    import matplotlib  # imported only to draw

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups: dict[str, list[dict[str, Any]]] = {}
    for t in trials:
        groups.setdefault(f"{t.agent} · {t.setting}", [])
        if t.name in records:
            groups[f"{t.agent} · {t.setting}"].append(records[t.name])
    fig, axes = plt.subplots(1, 3, figsize=(16, 4.8))
    colours = plt.get_cmap("tab10")
    for i, (label, recs) in enumerate(groups.items()):
        colour = colours(i % 10)
        returns, clean, auto = [], [], []
        for rec in recs:
            eps = np.array(rec["curve"]["episodes"], float).reshape(-1, 4)
            if len(eps):
                y, k = _smooth(eps[:, 2])
                returns.append((eps[k - 1 :, 0], y))
            vals = np.array(rec["curve"]["validations"], float).reshape(-1, 8)
            if len(vals):
                clean.append((vals[:, 0], 100 * vals[:, 2] / np.maximum(vals[:, 3], 1)))
                auto.append((vals[:, 0], vals[:, 4]))
        n = len(recs)
        for ax, curves, marker, points in (
            (axes[0], returns, None, None),
            (axes[1], clean, "o", True),
            (axes[2], auto, "s", True),
        ):
            for x, y in curves:
                ax.plot(x, y, color=colour, lw=0.8, alpha=0.45, marker=marker, ms=3)
            union = np.concatenate([x for x, _ in curves]) if points and curves else None
            mean = _mean_curve(curves, union)
            if mean is not None:
                ax.plot(*mean, color=colour, lw=2.4, label=f"{label} (mean of {n} seed{'s' if n != 1 else ''})")
    tracks = sorted(
        {int(r["best_tracks"]) for r in (records[t.name] for t in trials if t.name in records) if math.isfinite(_figure(r, "best_tracks"))}
    )
    on = f" on {'/'.join(map(str, tracks))} track{'s' if tracks != [1] else ''}" if tracks else ""
    titles = ("episode return (running mean)", f"validation{on}: clean laps %", f"validation{on}: autonomy %")
    for ax, title in zip(axes, titles, strict=True):
        ax.set_title(title)
        ax.set_xlabel("env steps")
        ax.set_xlim(left=0)
        ax.grid(alpha=0.3)
    for ax in axes[1:]:
        ax.set_ylim(-3, 103)
    if any(ax.get_legend_handles_labels()[0] for ax in axes):
        handles, labels = next(ax.get_legend_handles_labels() for ax in axes if ax.get_legend_handles_labels()[0])
        fig.legend(handles, labels, loc="lower center", ncol=min(3, len(labels)), fontsize=8, frameon=False)
    fig.suptitle("drivelab rl sweep: thin lines one seed, thick the mean over the seeds")
    fig.tight_layout(rect=(0, 0.08 + 0.03 * ((len(groups) - 1) // 3), 1, 1))
    fig.savefig(png, dpi=110)
    plt.close(fig)
