"""learning_curve.csv (one row per episode and per validation, appended on resume) and its plot, learning_curve.png."""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Any

import numpy as np

EPISODE_FIELDS = ("env_steps", "wall_s", "episode", "return", "length", "progress_m", "lap_fraction", "laps", "end_reason", "track")
#: a validation row (``episode`` empty): clean laps of laps driven on the validation tracks, autonomy, RMSE, speed, 1 if it became the best
#: (a foreign env's validation: ``val_laps`` holds its episodes, ``val_return`` their mean return; an obstacle agent's:
#: ``val_laps`` its scenario runs, ``val_driving_score`` their mean driving score, ``val_collisions``)
VAL_FIELDS = (
    "val_clean_laps",
    "val_laps",
    "val_autonomy_pct",
    "val_rmse_m",
    "val_mph",
    "val_best",
    "val_return",
    "val_driving_score",
    "val_collisions",
)
CURVE_FIELDS = EPISODE_FIELDS + VAL_FIELDS


class CurveWriter:
    """learning_curve.csv, one row per episode and per validation (appended on resume), and its plot."""

    def __init__(self, out: Path, resume: bool) -> None:
        self.path = out / "learning_curve.csv"
        rows = read_curve(self.path) if resume else []
        if not resume or not self.path.exists() or _header(self.path) != list(CURVE_FIELDS):
            # a fresh curve, or one written before the validation columns: rewrite it with today's header
            tmp = self.path.with_suffix(".csv.tmp")
            with tmp.open("w", newline="") as f:
                w = csv.writer(f)
                w.writerow(CURVE_FIELDS)
                w.writerows([[r.get(k) or "" for k in CURVE_FIELDS] for r in rows])
            tmp.replace(self.path)
        self.rows = read_curve(self.path)

    def add(self, row: dict[str, Any]) -> None:
        row = {k: row.get(k, "") for k in CURVE_FIELDS}
        self.rows.append(row)
        with self.path.open("a", newline="") as f:
            csv.writer(f).writerow([row[k] for k in CURVE_FIELDS])

    def recent(self, key: str, n: int = 10) -> float:
        vals = [float(r[key]) for r in episode_rows(self.rows)[-n:]]
        return float(np.mean(vals)) if vals else float("nan")


def _header(path: Path) -> list[str]:
    with path.open(newline="") as f:
        return next(csv.reader(f), [])


def read_curve(path: Path) -> list[dict[str, Any]]:
    """The rows of learning_curve.csv (episodes and validations; see :func:`episode_rows`, :func:`validation_rows`)."""
    if not path.exists():
        return []
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def episode_rows(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [r for r in rows if r.get("episode") not in (None, "")]


def validation_rows(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [r for r in rows if r.get("val_laps") not in (None, "")]


def episode_row(env_steps: int, wall_s: float, episode: int, ret: float, length: int, info: dict[str, Any]) -> dict[str, Any]:
    """The row of an episode that ended with ``info`` (a foreign env's info has no progress or laps)."""
    progress = float(info.get("progress_m", math.nan))
    return {
        "env_steps": int(env_steps),
        "wall_s": round(wall_s, 2),
        "episode": episode,
        "return": round(float(ret), 4),
        "length": int(length),
        "progress_m": round(progress, 2),
        "lap_fraction": round(progress / (info.get("track_length_m") or math.nan), 4),
        "laps": int(info.get("lap", 0)),
        "end_reason": info.get("end_reason") or "",
        "track": info.get("track", ""),
    }


def plot_curve(csv_path: Path, png_path: Path, title: str) -> None:
    import matplotlib  # imported only to draw: it is slow to import and nothing else here needs it

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    every = read_curve(csv_path)
    rows, vals = episode_rows(every), validation_rows(every)
    # a foreign env has no laps: its episodes' row is the return only
    curves = [("return", "episode return")] + (
        [("lap_fraction", "lap completed (fraction)")] if any(math.isfinite(float(r["lap_fraction"] or "nan")) for r in rows) else []
    )
    n_rows = len(curves) + bool(vals)
    fig, axes = plt.subplots(n_rows, 2, figsize=(10, 1.0 + 2.85 * n_rows), sharey="row", squeeze=False)
    if vals:  # clean laps (%) and autonomy on the validation tracks, the best checkpoint ringed
        vx = np.array([float(r["env_steps"]) for r in vals])
        vw = np.array([float(r["wall_s"]) for r in vals]) / 60
        foreign = vals[-1].get("val_return") not in (None, "")  # a foreign env: its mean return
        scenarios = vals[-1].get("val_driving_score") not in (None, "")  # an obstacle agent: its driving score
        if foreign:
            series = [(np.array([float(r["val_return"]) for r in vals]), "o-", "tab:green", "mean return")]
        elif scenarios:
            ds = np.array([float(r["val_driving_score"]) for r in vals])
            hit = np.array([100 * float(r["val_collisions"]) / max(float(r["val_laps"]), 1) for r in vals])
            series = [(ds, "o-", "tab:green", "driving score"), (hit, "s--", "tab:red", "collisions per 100 runs")]
        else:
            clean = np.array([100 * float(r["val_clean_laps"]) / max(float(r["val_laps"]), 1) for r in vals])
            auto = np.array([float(r["val_autonomy_pct"]) for r in vals])
            series = [(clean, "o-", "tab:green", "clean laps %"), (auto, "s--", "tab:purple", "autonomy %")]
        best = np.array([r["val_best"] == "1" for r in vals])
        for j, (x, xlabel) in enumerate(((vx, "env steps"), (vw, "wall time (min, validation excluded)"))):
            ax = axes[-1, j]
            for y, style, color, label in series:
                ax.plot(x, y, style, ms=4, color=color, label=label)
            for k, xb in enumerate(x[best]):  # the policies that became RUN/best
                ax.axvline(xb, color="black", ls=":", lw=1, label="new best checkpoint" if k == 0 else None)
            if not foreign:
                ax.set_ylim(-3, 103)
            ax.set_xlim(left=0)
            ax.set_xlabel(xlabel)
            unit = "episode" if foreign else "scenario run" if scenarios else "track"
            ax.set_ylabel(f"validation, {vals[-1]['val_laps']} {unit}(s)")
            ax.grid(alpha=0.3)
        axes[-1, 0].legend(loc="lower right", fontsize=8)
    if rows:
        steps = np.array([float(r["env_steps"]) for r in rows])
        wall = np.array([float(r["wall_s"]) for r in rows]) / 60
        for i, (key, label) in enumerate(curves):
            y = np.array([float(r[key]) for r in rows])
            k = max(1, min(20, len(y) // 5))
            smooth = np.convolve(y, np.ones(k) / k, mode="valid")
            for j, (x, xlabel) in enumerate(((steps, "env steps"), (wall, "wall time (min)"))):
                ax = axes[i, j]
                ax.plot(x, y, ".", ms=3, alpha=0.35, color="tab:blue")
                ax.plot(x[k - 1 :], smooth, color="tab:red", lw=1.5, label=f"mean of {k}")
                ax.set_xlabel(xlabel)
                ax.set_ylabel(label)
                ax.grid(alpha=0.3)
        axes[0, 0].legend(loc="lower right")
    from matplotlib.ticker import EngFormatter

    for ax in axes[:, 0]:  # env steps as 200k, 1M: the full digits of long runs overlap
        ax.xaxis.set_major_formatter(EngFormatter(sep=""))
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(png_path, dpi=110)
    plt.close(fig)
