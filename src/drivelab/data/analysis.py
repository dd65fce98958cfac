"""Looking at driving data: a summary table, the steering histogram (the paper's Figure 10),
steering and speed over time, and a grid of raw / preprocessed / augmented frames (Figure 11)."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from drivelab._draw import put_label
from drivelab.data.augment import AugmentConfig, Augmenter, rig_cameras
from drivelab.data.preprocess import PreprocessConfig, preprocess, read_rgb
from drivelab.data.reader import DrivingLog

NEAR_ZERO = 0.02  #: |steering| below this counts as driving straight


def balance_zero_steering(log: DrivingLog, keep_fraction: float = 0.25, threshold: float = NEAR_ZERO, seed: int = 0) -> DrivingLog:
    """Keep only ``keep_fraction`` of the near-zero-steering rows (a lane-following log is dominated by them)."""
    if not 0 < keep_fraction <= 1:
        raise ValueError(f"keep fraction must be in (0, 1], got {keep_fraction}")
    rng = np.random.default_rng(seed)
    zero = np.abs(log.steering) < threshold
    keep = ~zero | (rng.random(len(log)) < keep_fraction)
    return log.subset(np.nonzero(keep)[0])


@dataclass
class LogStats:
    rows: int
    duration_s: float
    effective_fps: float
    mean_speed_mph: float
    max_speed_mph: float
    steering_mean: float
    steering_std: float
    near_zero_share: float
    dropped_rows: int

    def table(self) -> str:
        lines = [
            ("rows", f"{self.rows}"),
            ("duration", f"{self.duration_s:.1f} s"),
            ("effective fps", f"{self.effective_fps:.1f}"),
            ("mean speed", f"{self.mean_speed_mph:.1f} mph"),
            ("max speed", f"{self.max_speed_mph:.1f} mph"),
            ("steering mean", f"{self.steering_mean:+.4f}"),
            ("steering std", f"{self.steering_std:.4f}"),
            (f"|steering| < {NEAR_ZERO}", f"{100 * self.near_zero_share:.1f} %"),
            ("rows dropped (images)", f"{self.dropped_rows}"),
        ]
        return "\n".join(f"  {k:24s} {v}" for k, v in lines)


def stats(log: DrivingLog) -> LogStats:
    t = log.timestamps_s()
    duration, intervals = 0.0, 0
    for src in np.unique(log.source):  # sum per log; gaps between appended recordings do not count
        ts = np.sort(t[(log.source == src) & np.isfinite(t)])
        if len(ts) > 1:
            gaps = np.diff(ts)
            kept = gaps[gaps <= 5 * np.median(gaps)]  # pauses between appended drives do not count
            duration += float(kept.sum())
            intervals += len(kept)
    fps = intervals / duration if duration > 0 else float("nan")
    s = log.steering.astype(np.float64)
    return LogStats(
        rows=len(log),
        duration_s=duration,
        effective_fps=fps,
        mean_speed_mph=float(log.speed_mph.mean()),
        max_speed_mph=float(log.speed_mph.max()),
        steering_mean=float(s.mean()),
        steering_std=float(s.std()),
        near_zero_share=float((np.abs(s) < NEAR_ZERO).mean()),
        dropped_rows=log.dropped,
    )


def _plt():  # noqa: ANN202 - matplotlib stays a lazy, headless import
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_histogram(logs: dict[str, DrivingLog], path: Path) -> None:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 4))
    bins = np.linspace(-1, 1, 81)
    for name, log in logs.items():
        ax.hist(log.steering, bins=bins, alpha=0.6, label=f"{name} ({len(log)} rows)")
    ax.set_xlabel("steering (normalised, + = right)")
    ax.set_ylabel("rows")
    ax.set_yscale("log")
    ax.set_title("Frequency of the steering angles")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_time_series(log: DrivingLog, path: Path, fps: float | None) -> None:
    plt = _plt()
    t = log.timestamps_s()
    if not np.isfinite(t).all():
        t = np.arange(len(log)) / (fps or 30.0)
    # appended recordings: lay them end to end
    offset, tt = 0.0, np.empty(len(log))
    for src in np.unique(log.source):
        sel = log.source == src
        tt[sel] = t[sel] + offset
        offset = tt[sel].max() + 1.0
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(10, 5), sharex=True)
    a1.plot(tt, log.steering, lw=0.6)
    a1.set_ylabel("steering")
    a1.axhline(0, color="k", lw=0.4)
    a2.plot(tt, log.speed_mph, lw=0.8, color="tab:orange")
    a2.set_ylabel("speed (mph)")
    a2.set_xlabel("time (s)")
    fig.suptitle("Steering and speed over time")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def sample_grid(
    log: DrivingLog, path: Path, n: int = 4, seed: int = 0, augment: AugmentConfig | None = None, pre: PreprocessConfig | None = None
) -> None:
    """Rows of (raw center frame, preprocessed, augmented + preprocessed) with their labels."""
    rng = np.random.default_rng(seed)
    aug = Augmenter(augment or AugmentConfig(), rig_cameras(log.recording))
    pre = pre or PreprocessConfig()
    picks = rng.choice(len(log), size=min(n, len(log)), replace=False)
    tiles = []
    for i in sorted(picks):
        raw = read_rgb(log.center[i])
        cam = aug.choose_camera([c for c in ("center", "left", "right") if log.images(c)[i]], rng)
        img_aug, s_aug = aug(read_rgb(log.images(cam)[i]), cam, float(log.steering[i]), float(log.speed_mph[i]), rng, pre)
        p = preprocess(raw, pre)
        if pre.color == "yuv":  # shown as the model sees it, converted back for the eye
            p, pa = cv2.cvtColor(p, cv2.COLOR_YUV2RGB), cv2.cvtColor(img_aug, cv2.COLOR_YUV2RGB)
        else:
            pa = img_aug
        h = raw.shape[0]
        scale = h / p.shape[0]
        size = (int(p.shape[1] * scale), h)
        row = [
            _label(raw, f"raw {float(log.steering[i]):+.3f}"),
            _label(cv2.resize(p, size, interpolation=cv2.INTER_NEAREST), "preprocessed"),
            _label(cv2.resize(pa, size, interpolation=cv2.INTER_NEAREST), f"augmented ({cam}) {s_aug:+.3f}"),
        ]
        tiles.append(np.hstack(row))
    grid = np.vstack(tiles)
    cv2.imwrite(str(path), cv2.cvtColor(grid, cv2.COLOR_RGB2BGR))


def _label(img: np.ndarray, text: str) -> np.ndarray:
    out = img.copy()
    put_label(out, text, (6, 16))
    return out


def analyze(
    paths: list[str | os.PathLike[str]], out_dir: str | os.PathLike[str], balance: float | None = None, strict: bool = False, seed: int = 0
) -> tuple[LogStats, list[Path]]:
    """Read logs, print-ready stats, and write the PNGs; returns (stats, written files)."""
    from drivelab.data.reader import read_logs

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    log = read_logs(list(paths), strict=strict)
    st = stats(log)
    logs = {"recorded": log}
    if balance is not None:
        logs["balanced"] = balance_zero_steering(log, balance, seed=seed)
    fps = log.recording.fps if log.recording else None
    files = [out / "steering_histogram.png", out / "steering_speed.png", out / "samples.png"]
    plot_histogram(logs, files[0])
    plot_time_series(log, files[1], fps)
    sample_grid(log, files[2], seed=seed)
    return st, files
