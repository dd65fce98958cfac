"""Obstacle perception from the center camera: is an obstacle on the car's lane ahead, and how far?

A small CNN (:class:`ObstacleNet`, four strided convolutions and a head) looks at the center
frame downscaled to 80×160 and outputs an in-path logit and the distance from the front bumper
(metres / ``RANGE_M``) — and, since ``obstacle-net-v2``, the same two for the car's own *lane*
(:func:`drivelab.sim.avoidance.nearest_in_lane`): from the other lane, during a pass, whether the
lane it would return to is free. It is trained on frames the simulator labels itself — the same
ground truth the recorder writes to ``obstacles.csv`` (:func:`drivelab.sim.avoidance.nearest_in_path`)
— collected from the avoiding expert's drives over training tracks and scenario seeds, with
steering noise so that the car is not always centred. :class:`PerceptionEstimator` is the
:class:`drivelab.driving.warning.ObstacleEstimator` the warning logic runs on.

A model folder holds ``model.safetensors`` and ``model.json`` (architecture, input size,
range, threshold, training settings): loading never executes code from it.
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch
from torch import nn

from drivelab.driving.episodes import EpisodeContext
from drivelab.driving.loop import BasePart, Step, drive
from drivelab.driving.pilots import AvoidingExpertPilot, ExpertSpec
from drivelab.driving.warning import ObstacleEstimate
from drivelab.errors import FileFormatError, MissingFileError
from drivelab.sim.avoidance import ObstacleAhead, nearest_in_lane, nearest_in_path
from drivelab.sim.expert import ExpertConfig
from drivelab.sim.scenario import Scenario
from drivelab.sim.simulator import SimConfig, Simulator
from drivelab.types import MPH_TO_MPS, Observation

#: v1: in path (logit, distance); v2 adds the car's lane (logit, distance). Both load; training makes v2
ARCHITECTURES = {"obstacle-net-v1": 2, "obstacle-net-v2": 4}
ARCHITECTURE = "obstacle-net-v2"
INPUT_HW = (80, 160)
RANGE_M = 40.0  #: farther than this counts as "no obstacle in the path"
MODEL_FILE, CARD_FILE = "model.safetensors", "model.json"
#: label columns: in path (0/1), its distance / RANGE_M, in the car's lane (0/1; nan: not labelled), its distance / RANGE_M,
#: in the other lane (0/1; nan: not labelled), its distance / RANGE_M — the car's lane on the mirrored frame
LABEL_COLUMNS = ("in_path", "path_distance", "in_lane", "lane_distance", "in_other_lane", "other_lane_distance")


class ObstacleNet(nn.Module):
    """uint8-range RGB (N, 3, 80, 160) -> (N, outputs): in-path logit, distance / RANGE_M [, in-lane logit, distance / RANGE_M]."""

    def __init__(self, outputs: int = 4) -> None:
        super().__init__()
        if outputs not in ARCHITECTURES.values():
            raise ValueError(f"ObstacleNet outputs must be one of {sorted(set(ARCHITECTURES.values()))}, got {outputs}")
        self.outputs = outputs
        ch = (3, 16, 32, 48, 64)
        layers: list[nn.Module] = []
        for a, b in zip(ch[:-1], ch[1:], strict=True):
            layers += [nn.Conv2d(a, b, 3, stride=2, padding=1), nn.BatchNorm2d(b), nn.ReLU(inplace=True)]
        self.features = nn.Sequential(*layers)  # -> (64, 5, 10)
        self.head = nn.Sequential(nn.Flatten(), nn.Linear(64 * 5 * 10, 64), nn.ReLU(inplace=True), nn.Linear(64, outputs))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.head(self.features(x / 127.5 - 1.0))


def preprocess(frame: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8 -> (3, 80, 160) uint8."""
    return cv2.resize(frame, (INPUT_HW[1], INPUT_HW[0]), interpolation=cv2.INTER_AREA).transpose(2, 0, 1)


class Frames:
    """Preprocessed frames and their labels, gathered row by row into chunks of :attr:`CHUNK` frames.

    :meth:`join` copies chunks into the one array training takes, freeing each as it goes: the frames are held about
    once (plus a chunk) where a list of frames stacked, then concatenated with another source, held them twice — 14.4 GiB
    resident for 20 training tracks.
    """

    CHUNK = 1024

    def __init__(self) -> None:
        self._x: list[np.ndarray] = []
        self._y: list[np.ndarray] = []
        self._n: list[int] = []  # rows used of each chunk

    def __len__(self) -> int:
        return sum(self._n)

    def append(self, frame: np.ndarray, label: Sequence[float]) -> None:
        """One (3, 80, 160) uint8 frame and its label (2 or 6 columns of :data:`LABEL_COLUMNS`; the rest nan)."""
        if not self._x or self._n[-1] == len(self._x[-1]):
            self._n.append(0)
            self._x.append(np.empty((self.CHUNK, 3, *INPUT_HW), np.uint8))
            self._y.append(np.full((self.CHUNK, len(LABEL_COLUMNS)), np.nan, np.float32))
        i = self._n[-1]
        self._x[-1][i] = frame
        self._y[-1][i, : len(label)] = label
        self._n[-1] = i + 1

    def extend(self, x: np.ndarray, y: np.ndarray) -> None:
        """Whole arrays as they are (no copy until :meth:`join`): (N, 3, 80, 160) uint8, (N, 6) float32 labels."""
        if len(x) != len(y) or x.shape[1:] != (3, *INPUT_HW) or y.shape[1:] != (len(LABEL_COLUMNS),):
            want = f"frames (N, 3, {INPUT_HW[0]}, {INPUT_HW[1]}) and labels (N, {len(LABEL_COLUMNS)})"
            raise ValueError(f"{want} expected, got {x.shape} and {y.shape}")
        self._x.append(x)
        self._y.append(y)
        self._n.append(len(x))

    @staticmethod
    def join(*parts: Frames) -> tuple[np.ndarray, np.ndarray]:
        """The parts' rows in order as (N, 3, 80, 160) uint8 and (N, 6) float32 arrays; the parts are left empty."""
        n = sum(len(p) for p in parts)
        x = np.empty((n, 3, *INPUT_HW), np.uint8)
        y = np.empty((n, len(LABEL_COLUMNS)), np.float32)
        at = 0
        for p in parts:
            for k in p._n:
                x[at : at + k], y[at : at + k] = p._x[0][:k], p._y[0][:k]
                del p._x[0], p._y[0]  # freed as soon as copied
                at += k
            p._n = []
        return x, y


class _Collect(BasePart):
    def __init__(self, every: int, into: Frames) -> None:
        self.every, self.frames = every, into

    def cameras(self, index: int, time_s: float) -> tuple[str, ...]:
        return ("center",) if index % self.every == 0 else ()

    def on_step(self, step: Step) -> None:
        if step.index % self.every:
            return
        sim, gt = step.sim, step.gt
        frame = preprocess(step.observation.frame("center"))
        if not sim.scenario.obstacles:
            self.frames.append(frame, (0.0, 1.0) * 3)
            return
        track, sc, car = sim.track, sim.scenario, sim.config.vehicle
        path = nearest_in_path(track, sc, gt, car, max_distance_m=RANGE_M)
        lane = nearest_in_lane(track, sc, gt, car, max_distance_m=RANGE_M)
        other = nearest_in_lane(track, sc, gt, car, max_distance_m=RANGE_M, other=True)
        self.frames.append(frame, (*_label(path), *_label(lane), *_label(other)))


def _label(o: ObstacleAhead | None) -> tuple[float, float]:
    """(1, distance / RANGE_M) for an obstacle, (0, 1) for none."""
    return (0.0, 1.0) if o is None else (1.0, max(o.distance_m, 0.0) / RANGE_M)


def collect(
    tracks: Sequence[int], scenarios: Sequence[str], seeds: Sequence[int], sim_config: SimConfig | None = None, **options: Any
) -> Frames:
    """:func:`collect_drives` over every drive of tracks × scenarios × seeds (``options``: its keywords)."""
    return collect_drives([(t, n, s) for t in tracks for n in scenarios for s in seeds], sim_config, **options)


def collect_drives(
    drives: Sequence[tuple[int, str, int]],
    sim_config: SimConfig | None = None,
    every: int = 6,
    noise_std: float = 0.05,
    speed_mph: float = 9.0,
    progress: bool = True,
    avoid: bool = True,
    max_seconds: float | None = None,
    into: Frames | None = None,
) -> Frames:
    """Auto-labelled center frames from the avoiding expert's listed drives (track, scenario name, scenario seed; e.g.
    :func:`~drivelab.agv.record.bend_drives`), appended to ``into`` (None: new :class:`Frames`) and returned:
    (3, 80, 160) uint8 frames with 6-column labels (:data:`LABEL_COLUMNS`); :meth:`Frames.join` makes arrays.

    ``avoid=False`` drives the plain expert instead (straight at the obstacles, as the warning sees them);
    ``max_seconds`` caps each drive (simulated s; None: the route at 4 m/s and 5 s more).
    """
    from drivelab.driving.backends import InProcess, run_episodes
    from drivelab.driving.episodes import Episode
    from drivelab.sim.scenario import ScenarioConfig
    from drivelab.sim.track import Track

    cfg = sim_config or SimConfig()
    tracks: dict[int, Track] = {}
    episodes = []
    for t, name, seed in drives:
        if t not in tracks:
            tracks[t] = Track.generate(t, cfg.track)
        track = tracks[t]
        obstacles = ScenarioConfig(name, seed)
        route = obstacles.build(track).route_m or track.length_m
        cap = route / 4.0 + 5.0 if max_seconds is None else min(route / 4.0 + 5.0, max_seconds)
        pilot = ExpertSpec(ExpertConfig(speed_mph=speed_mph, noise_std=noise_std), seed=seed, avoiding=avoid)
        episodes.append(
            Episode(pilot, t, sim_config=sim_config, laps=None, max_seconds=cap, obstacles=obstacles, parts=(FramesRecipe(every),))
        )
    frames = Frames() if into is None else into
    for r in run_episodes(episodes, InProcess(in_order=True), progress=progress, desc="collecting"):
        frames.extend(*r.outputs[0])
    return frames


@dataclass(frozen=True)
class FramesRecipe:
    """The part that gathers an episode's labelled frames (every ``every``-th step), as an episode's part recipe: it
    gives back (N, 3, 80, 160) uint8 frames and (N, 6) float32 labels."""

    every: int = 6

    def build(self, context: EpisodeContext) -> _Collect:
        return _Collect(self.every, Frames())

    def collect(self, part: _Collect, context: EpisodeContext) -> tuple[np.ndarray, np.ndarray]:
        return Frames.join(part.frames)


def from_recordings(
    folders: Sequence[str | os.PathLike[str]],
    every: int = 3,
    skip_tracks: Sequence[int] = (),
    min_offset_m: float = 0.0,
    progress: bool = True,
) -> tuple[np.ndarray, np.ndarray, int]:
    """Center frames of recordings with their ``obstacles.csv`` labels (e.g. DAgger drives of a camera pilot, which see
    the road from the offset, yawed poses a pilot gets into and the expert's drives lack).

    Every ``every``-th labelled row of each folder, rows on ``skip_tracks`` left out (the validation
    tracks of the threshold); ``min_offset_m`` > 0 keeps only rows where the car was at least that
    far from its lane center (``ground_truth.csv``): the poses after a swerve, without the pilot's
    own approaches in the lane, which the expert's drives already cover. Returns (N, 3, 80, 160)
    uint8, (N, 6) float32 labels as :func:`collect`'s — the lane columns nan: ``obstacles.csv`` labels the path
    only, and training leaves them out — and the number of rows skipped for their track.
    """
    from tqdm import tqdm

    from drivelab.data.preprocess import read_rgb
    from drivelab.data.reader import read_obstacle_labels, resolve_image

    if every < 1:
        raise ValueError(f"every must be >= 1, got {every}")
    skip, picked, skipped = set(skip_tracks), [], 0
    for folder in folders:
        labels = read_obstacle_labels(folder)
        if not labels:
            raise MissingFileError(Path(folder), "no obstacles.csv (record it with drivelab agv record)")
        offsets = _lateral_offsets(Path(folder)) if min_offset_m > 0 else {}
        for i, (center, lab) in enumerate(labels.items()):
            if lab["track"] in skip:
                skipped += 1
            elif i % every == 0 and (min_offset_m <= 0 or abs(offsets.get(os.path.basename(center), 0.0)) >= min_offset_m):
                picked.append((resolve_image(center, Path(folder)), lab))
    x = np.empty((len(picked), 3, *INPUT_HW), np.uint8)
    y = np.full((len(picked), len(LABEL_COLUMNS)), np.nan, np.float32)
    for n, (path, lab) in enumerate(tqdm(picked, unit="frame", desc="reading recordings", disable=not progress)):
        x[n] = preprocess(read_rgb(path))
        d = float(lab["distance_m"])  # type: ignore[arg-type]
        y[n, :2] = (1.0, max(d, 0.0) / RANGE_M) if lab["in_path"] and d <= RANGE_M else (0.0, 1.0)
    return x, y, skipped


def _lateral_offsets(folder: Path) -> dict[str, float]:
    """``lateral_offset_m`` of a recording's rows (its ``ground_truth.csv``, as the log reader reads it), by image file name."""
    from drivelab.data.reader import read_log
    from drivelab.data.udacity import GROUND_TRUTH_NAME

    log = read_log(folder)
    if log.ground_truth is None or "lateral_offset_m" not in log.ground_truth:
        raise MissingFileError(folder / GROUND_TRUTH_NAME, "a lateral_offset_m for every row is needed to pick rows by offset")
    return {os.path.basename(c): float(d) for c, d in zip(log.center, log.ground_truth["lateral_offset_m"], strict=True)}


@dataclass(frozen=True)
class PerceptionCard:
    architecture: str = ARCHITECTURE
    input_hw: tuple[int, int] = INPUT_HW
    range_m: float = RANGE_M
    threshold: float = 0.5
    lane_threshold: float = 0.5  #: the in-lane probability above which the car's lane counts as occupied (v2)
    train_tracks: tuple[int, ...] = ()
    train_scenarios: tuple[str, ...] = ()
    train_seeds: tuple[int, ...] = ()
    #: (track, scenario, seed) drives trained on too (``--bend-tracks``): in-path obstacles after tight bends, by both
    #: experts; the shoulder's and an obstacle-free lap on the same tracks, by the avoiding expert
    train_bend_drives: tuple[tuple[int, str, int], ...] = ()
    train_recordings: tuple[str, ...] = ()  #: recording folders whose frames were trained on too ...
    recording_min_offset_m: float = 0.0  #: ... their rows with the car at least this far from its lane center
    samples: int = 0
    epochs: int = 0  #: planned; ``steps`` < ``steps_planned``: the training stopped at its time limit before the end
    seconds: float = 0.0
    steps: int = 0  #: optimizer steps done (0: not recorded, a card from before they were)
    steps_planned: int = 0
    val_accuracy: float = 0.0
    val_distance_mae_m: float = 0.0
    val_lane_accuracy: float | None = None  #: v2: the lane head's, on the validation frames that have lane labels
    val_lane_distance_mae_m: float | None = None
    val_lane_mirrored_accuracy: float | None = None  #: v2: the lane head's on the mirrored validation frames (the other lane's label)
    calibration: dict | None = None  #: how ``threshold`` was chosen (validation tracks and seeds, the table); None: not calibrated


def _batch(frames: torch.Tensor, rows: np.ndarray | torch.Tensor) -> torch.Tensor:
    """``frames[rows]`` as float, in channels-last memory: the layout of :func:`preprocess`'s frames, as the estimator
    sees them. The convolutions' sums run in another order in another layout, so without this the same frames and seed
    trained another network when they came C-ordered (:class:`Frames`, :func:`from_recordings`; until the frames were
    gathered in chunks, collected frames were stacked channels-last) — measured: validation accuracy 0.869 against
    0.853 on one small training."""
    return frames[rows].float().contiguous(memory_format=torch.channels_last)


def train(
    x: np.ndarray,
    y: np.ndarray,
    epochs: int = 6,
    batch: int = 64,
    lr: float = 2e-3,
    seed: int = 0,
    max_seconds: float | None = 240.0,
    progress: bool = True,
    pos_weight: float | None = None,
    near_m: float = 15.0,
    lane: bool = True,
) -> tuple[ObstacleNet, dict[str, float]]:
    """Fit an :class:`ObstacleNet` (BCE on in-path + smooth L1 on distance for in-path samples); 10 % held out for the figures.

    ``pos_weight`` weighs the in-path samples in the BCE (default: negatives / positives in the
    training split, so that the rarer class is not ignored); distances within ``near_m`` (where
    the warning decides) count three times in the distance loss. The figures also give the
    distance error within ``near_m`` and the in-path precision and recall. Labels with 6 columns
    (:data:`LABEL_COLUMNS`) train the lane head the same way, on the rows whose lane labels are not nan, at half
    the path's weight (the path is what the warning and the speed run on); 2 columns or ``lane=False``: an
    ``obstacle-net-v1`` (no lane head), trained exactly as before the lane head existed.

    Half of each batch's lane-labelled rows are mirrored for the lane head, with the other lane's label: the mirrored
    frame of a car in its lane is a car in the other lane, and the expert's drives show the car there only while it
    passes something in its own lane — trained on those alone, the head read the lane as taken whenever the car was in
    the other lane (traced). The path head trains on the frames as they are (its label does not change under the
    mirror, but the pilot's measured perceptions never saw one).

    ``max_seconds`` (None: no limit; 0 stops after the first step — the CLI's ``--max-seconds 0`` means None) stops the
    training early, mid-schedule (the learning rate not yet annealed): the figures' ``steps`` are then fewer than their
    ``steps_planned``.
    """
    from tqdm import tqdm

    g = torch.Generator().manual_seed(seed)
    torch.manual_seed(seed)
    n = len(x)
    order = torch.randperm(n, generator=g).numpy()
    n_val = max(n // 10, 1)
    val, tr = order[:n_val], order[n_val:]
    cols = len(LABEL_COLUMNS)
    if y.ndim != 2 or y.shape[1] not in (2, cols) or len(y) != n:
        raise ValueError(f"labels must be (N, 2) or (N, {cols}) for {n} frames, got {y.shape}")
    lane = lane and y.shape[1] == cols
    if not lane:  # nan lane labels: no row trains a lane head, and none is built
        y = np.concatenate([y[:, :2], np.full((n, cols - 2), np.nan, np.float32)], axis=1)
    net = ObstacleNet(4 if lane else 2)
    opt = torch.optim.AdamW(net.parameters(), lr=lr, weight_decay=1e-4)
    xt, yt = torch.from_numpy(x), torch.from_numpy(y)
    labelled = ~torch.isnan(yt[:, 2])  # rows with a lane label

    trt = torch.from_numpy(tr)
    if pos_weight is None:
        pos = float((yt[trt, 0] > 0.5).sum())
        pos_weight = (len(trt) - pos) / max(pos, 1.0)
    pw = torch.tensor(float(pos_weight))
    # the lane head sees the car's lane's labels on half of its rows and the other lane's (mirrored) on the rest
    rows = trt[labelled[trt]]
    pos_lane = float(((yt[rows, 2] > 0.5).float().mean() + (yt[rows, 4] > 0.5).float().mean()) / 2) if len(rows) else 0.5
    pw_lane = torch.tensor((1.0 - pos_lane) / max(pos_lane, 1.0 / max(len(rows), 1)))
    near = near_m / RANGE_M

    def head_loss(out: torch.Tensor, yb: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
        """BCE on the logit (column 0) + the near-weighted smooth L1 on the distance (column 1) of the positives."""
        loss = nn.functional.binary_cross_entropy_with_logits(out[:, 0], yb[:, 0], pos_weight=weight)
        m = yb[:, 0] > 0.5
        if m.any():
            w = 1.0 + 2.0 * (yb[m, 1] <= near).float()
            d = nn.functional.smooth_l1_loss(out[m, 1], yb[m, 1], beta=0.05, reduction="none")
            loss = loss + 4.0 * (w * d).sum() / w.sum()
        return loss

    t0 = time.monotonic()
    limit_s = math.inf if max_seconds is None else max_seconds
    steps = epochs * math.ceil(len(tr) / batch)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, lr, total_steps=steps)
    bar = tqdm(total=steps, unit="step", desc="training", disable=not progress)
    done = 0
    for _ in range(epochs):
        net.train()
        perm = tr[torch.randperm(len(tr), generator=g).numpy()]
        for i in range(0, len(perm), batch):
            idx = perm[i : i + batch]
            xb = _batch(xt, idx)
            if torch.rand(1, generator=g).item() < 0.5:  # brightness jitter
                xb = (xb * (0.7 + 0.6 * torch.rand(len(idx), 1, 1, 1, generator=g))).clamp(0, 255)
            yb = yt[idx].clone()
            lab = labelled[idx]
            # mirrored: the other lane's label is the car's lane's (no draw without a lane head: v1 trains as it did)
            flip = lab & (torch.rand(len(idx), generator=g) < 0.5) if lane else torch.zeros_like(lab)
            if flip.any():
                xb[flip] = xb[flip].flip(-1)
                yb[flip, 2:4] = yb[flip, 4:6]
            out = net(xb)
            loss = head_loss(out[~flip, :2], yb[~flip, :2], pw) if bool((~flip).any()) else out.sum() * 0.0
            if lab.any():
                loss = loss + 0.5 * head_loss(out[lab, 2:4], yb[lab, 2:4], pw_lane)
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
            done += 1
            bar.update(1)
            if done % 50 == 0:
                bar.set_postfix(loss=f"{loss.item():.3f}")
            if time.monotonic() - t0 > limit_s:
                break
        if time.monotonic() - t0 > limit_s:
            break
    bar.close()
    net.eval()
    with torch.no_grad():
        out = torch.cat([net(_batch(xt, val[i : i + 256])) for i in range(0, len(val), 256)])
    yv = yt[val]
    pred, m = out[:, 0] > 0, yv[:, 0] > 0.5
    acc = float((pred == m).float().mean())
    err = (out[:, 1] - yv[:, 1]).abs() * RANGE_M
    mae = float(err[m].mean()) if m.any() else 0.0
    mn = m & (yv[:, 1] <= near)
    lv = labelled[torch.from_numpy(val)]
    lane_figures: dict[str, float] = {}
    if lv.any():
        ml = yv[lv, 2] > 0.5
        lane_figures["val_lane_accuracy"] = float(((out[lv, 2] > 0) == ml).float().mean())
        lane_figures["val_lane_distance_mae_m"] = float(((out[lv, 3] - yv[lv, 3]).abs() * RANGE_M)[ml].mean()) if ml.any() else 0.0
        rows = torch.from_numpy(val)[lv]
        with torch.no_grad():  # the mirrored frames, against the other lane's label
            mir = torch.cat([net(_batch(xt, rows[i : i + 256]).flip(-1)) for i in range(0, len(rows), 256)])
        lane_figures["val_lane_mirrored_accuracy"] = float(((mir[:, 2] > 0) == (yt[rows, 4] > 0.5)).float().mean())
    return net, {
        **lane_figures,
        "val_accuracy": acc,
        "val_precision": float((pred & m).sum() / max(int(pred.sum()), 1)),
        "val_recall": float((pred & m).sum() / max(int(m.sum()), 1)),
        "val_distance_mae_m": mae,
        "val_distance_mae_near_m": float(err[mn].mean()) if mn.any() else 0.0,
        "val_samples": float(n_val),
        "seconds": time.monotonic() - t0,
        "steps": done,
        "steps_planned": steps,
    }


def architecture_of(net: ObstacleNet) -> str:
    """The card's ``architecture`` for a network: v1 without the lane head, v2 with it."""
    return next(a for a, n in ARCHITECTURES.items() if n == net.outputs)


def save(net: ObstacleNet, card: PerceptionCard, folder: str | os.PathLike[str]) -> None:
    from safetensors.torch import save_file

    from drivelab._io import atomic_write_text

    if card.architecture != architecture_of(net):
        raise ValueError(f"the card says {card.architecture!r}, the network is an {architecture_of(net)!r}")
    out = Path(folder)
    out.mkdir(parents=True, exist_ok=True)
    tmp = out / f".{MODEL_FILE}.tmp"
    save_file({k: v.contiguous() for k, v in net.state_dict().items()}, str(tmp))
    os.replace(tmp, out / MODEL_FILE)
    atomic_write_text(out / CARD_FILE, json.dumps(asdict(card), indent=2))


def load(folder: str | os.PathLike[str]) -> tuple[ObstacleNet, PerceptionCard]:
    """A saved perception model (safetensors weights + JSON card; no code is executed)."""
    from safetensors.torch import load_file

    p = Path(folder)
    if not (p / MODEL_FILE).exists() or not (p / CARD_FILE).exists():
        raise MissingFileError(p, f"not an obstacle perception model folder (expected {MODEL_FILE} and {CARD_FILE})")
    try:
        raw = json.loads((p / CARD_FILE).read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise FileFormatError(p / CARD_FILE, f"not valid JSON ({e})") from None
    if not isinstance(raw, dict) or raw.get("architecture") not in ARCHITECTURES:
        got = raw.get("architecture") if isinstance(raw, dict) else raw
        raise FileFormatError(p / CARD_FILE, f"architecture {got!r}; this drivelab reads {sorted(ARCHITECTURES)}")
    known = {f.name for f in fields(PerceptionCard)}
    if set(raw) - known:
        raise FileFormatError(p / CARD_FILE, f"unknown fields {sorted(set(raw) - known)}; known: {sorted(known)}")
    try:
        card = PerceptionCard(**{**raw, "input_hw": tuple(raw["input_hw"])})
    except (TypeError, KeyError) as e:
        raise FileFormatError(p / CARD_FILE, f"a field is missing or invalid ({e})") from None
    for k in ("threshold", "lane_threshold"):
        if not isinstance(getattr(card, k), int | float) or not 0.0 < float(getattr(card, k)) < 1.0:
            raise FileFormatError(p / CARD_FILE, f"field {k!r} must be in (0, 1), got {getattr(card, k)!r}")
    for k in ("train_tracks", "train_scenarios", "train_seeds", "train_recordings"):
        card = PerceptionCard(**{**asdict(card), k: tuple(getattr(card, k))})
    try:
        bends = tuple((int(t), str(n), int(s)) for t, n, s in card.train_bend_drives)
    except (TypeError, ValueError):
        got = card.train_bend_drives
        raise FileFormatError(p / CARD_FILE, f"train_bend_drives: [track, scenario, seed] triples expected, got {got!r}") from None
    card = replace(card, train_bend_drives=bends)
    net = ObstacleNet(ARCHITECTURES[card.architecture])
    try:
        net.load_state_dict(load_file(str(p / MODEL_FILE)))
    except (RuntimeError, OSError) as e:  # a weights file of another architecture, or not safetensors
        raise FileFormatError(p / MODEL_FILE, f"not the weights of a {card.architecture} ({str(e).splitlines()[0]})") from None
    net.eval()
    return net, card


@dataclass(frozen=True)
class PerceptionSpec:
    """The recipe of a :class:`PerceptionEstimator` (a model folder), for episodes that run elsewhere
    (:mod:`drivelab.driving.episodes`: its folder travels with it to a Ray worker)."""

    path: str

    def build(self) -> PerceptionEstimator:
        return PerceptionEstimator(self.path)


class PerceptionEstimator:
    """The camera model as the warning's estimator (center camera only, no ground truth).

    A v2 model also reads the car's own lane: :attr:`lane_estimate` is that head's estimate of the frame
    :meth:`estimate` last looked at (None for a v1 model), :meth:`lane` the same for another frame.
    """

    cameras: tuple[str, ...] = ("center",)

    def __init__(
        self,
        folder: str | os.PathLike[str] | None = None,
        net: ObstacleNet | None = None,
        threshold: float = 0.5,
        lane_threshold: float = 0.5,
    ) -> None:
        if net is None:
            if folder is None:
                raise ValueError("give a model folder or a network")
            net, card = load(folder)
            threshold, lane_threshold = card.threshold, card.lane_threshold
        self.net, self.threshold, self.lane_threshold = net, threshold, lane_threshold
        self.reads_lane = net.outputs == 4
        self.lane_estimate: ObstacleEstimate | None = None
        torch.set_num_threads(1)

    def reset(self) -> None:
        self.lane_estimate = None

    def _outputs(self, observation: Observation) -> list[float]:
        x = torch.from_numpy(preprocess(observation.frame("center"))[None]).float()
        with torch.no_grad():
            return self.net(x)[0].tolist()

    @staticmethod
    def _thresholded(logit: float, distance: float, threshold: float) -> ObstacleEstimate:
        p = float(torch.sigmoid(torch.tensor(logit)))  # float32, as the threshold was calibrated on
        return ObstacleEstimate(True, max(distance * RANGE_M, 0.0), p) if p >= threshold else ObstacleEstimate(False, math.inf, p)

    def raw(self, observation: Observation) -> tuple[float, float]:
        """(in-path probability, distance m) before the threshold."""
        out = self._outputs(observation)
        return float(torch.sigmoid(torch.tensor(out[0]))), max(out[1] * RANGE_M, 0.0)

    def estimate(self, observation: Observation) -> ObstacleEstimate:
        out = self._outputs(observation)
        self.lane_estimate = self._thresholded(out[2], out[3], self.lane_threshold) if self.reads_lane else None
        return self._thresholded(out[0], out[1], self.threshold)

    def lane(self, observation: Observation) -> ObstacleEstimate | None:
        """The nearest obstacle in the car's own lane, ahead or beside (None: the model does not read the lane)."""
        if not self.reads_lane:
            return None
        out = self._outputs(observation)
        return self._thresholded(out[2], out[3], self.lane_threshold)


# --- choosing the threshold on validation drives --------------------------------------------------

CALIBRATION_THRESHOLDS = (0.5, 0.6, 0.7, 0.8, 0.85, 0.9, 0.93, 0.95, 0.97)


class _Trace(BasePart):
    """The network's raw outputs at every step of a drive (what a threshold is applied to)."""

    def __init__(self, estimator: PerceptionEstimator) -> None:
        self.estimator, self.values = estimator, []

    def cameras(self, index: int, time_s: float) -> tuple[str, ...]:
        return ("center",)

    def on_step(self, step: Step) -> None:
        self.values.append(self.estimator.raw(step.observation))


class _Replay:
    """A traced drive's outputs, thresholded, as an estimator (needs no camera: the replayed drive renders nothing)."""

    cameras: tuple[str, ...] = ()

    def __init__(self, values: list[tuple[float, float]], threshold: float) -> None:
        self.values, self.threshold, self.i = values, threshold, 0

    def reset(self) -> None:
        self.i = 0

    def estimate(self, observation: Observation) -> ObstacleEstimate:
        p, d = self.values[min(self.i, len(self.values) - 1)]
        self.i += 1
        return ObstacleEstimate(True, d, p) if p >= self.threshold else ObstacleEstimate(False, math.inf, p)


def calibrate(
    net: ObstacleNet,
    tracks: Sequence[int],
    scenarios: Sequence[str],
    seeds: Sequence[int],
    sim_config: SimConfig | None = None,
    thresholds: Sequence[float] = CALIBRATION_THRESHOLDS,
    max_false_per_km: float = 0.05,
    speed_mph: float = 9.0,
    progress: bool = True,
    max_seconds: float | None = None,
) -> tuple[float, dict]:
    """Choose the in-path threshold on validation drives of *training* tracks and seeds; returns it and the table.

    The avoiding expert drives each (track, scenario, seed) once while the network's raw outputs
    are traced; then the drive is replayed (the expert's driving does not depend on the warning,
    so the replay is the same drive) with each threshold through the real
    :class:`~drivelab.driving.warning.WarningPart`. The choice: among thresholds with at most
    ``max_false_per_km`` false warnings per km, the fewest missed hazards (obstacle groups), then the longest
    worst lead time, then the higher threshold; if none is that quiet, the quietest.
    """
    from tqdm import tqdm

    from drivelab.agv.record import check_training_split, scenario_drives
    from drivelab.driving.warning import WarningPart

    check_training_split(tracks, seeds, "perception calibration")

    def expert_drive(sim: Simulator, part: BasePart, sc: Scenario, limit: float) -> None:
        """The avoiding expert over the route (the same drive each time: its driving ignores the warning)."""
        pilot = AvoidingExpertPilot(ExpertConfig(speed_mph=speed_mph))
        drive(sim, pilot, laps=None, max_seconds=limit, parts=[part], scenario=sc, progress=False)

    est = PerceptionEstimator(net=net, threshold=0.5)
    traces = []
    for sim, name, seed, sc, route in scenario_drives(tracks, scenarios, seeds, sim_config, "validation drives", progress):
        limit = min(route / (speed_mph * MPH_TO_MPS) + 5.0, max_seconds or math.inf)
        trace = _Trace(est)
        expert_drive(sim, trace, sc, limit)
        traces.append((sim.track_seed, name, seed, sc, limit, trace.values))
    rows = []
    sims = {t: Simulator(t, sim_config) for t in tracks}
    for th in tqdm(thresholds, unit="threshold", desc="replaying", disable=not progress):
        lead, missed, false, km = [], 0, 0, 0.0
        for t, _name, _seed, sc, limit, values in traces:
            part = WarningPart(_Replay(values, th))
            expert_drive(sims[t], part, sc, limit)
            lead += [part.lead_s[i] for i in sorted(part.lead_s)]
            missed += len(part.missed)
            false += part.false_warnings
            km += part.distance_m / 1000.0
        rows.append(
            {
                "threshold": th,
                "missed": missed,
                "lead_time_min_s": min(lead) if lead else None,
                "lead_time_median_s": float(np.median(lead)) if lead else None,
                "false_warnings": false,
                "false_warnings_per_km": false / km if km > 0 else 0.0,
                "km": km,
            }
        )
    quiet = [r for r in rows if r["false_warnings_per_km"] <= max_false_per_km]
    if quiet:
        best = min(quiet, key=lambda r: (r["missed"], -(r["lead_time_min_s"] or 0.0), -r["threshold"]))
    else:
        best = min(rows, key=lambda r: (r["false_warnings_per_km"], r["missed"], -r["threshold"]))
    info = {
        "tracks": list(tracks),
        "scenarios": list(scenarios),
        "seeds": list(seeds),
        "pilot": "expert-avoid",
        "max_false_warnings_per_km": max_false_per_km,
        "chosen": best["threshold"],
        "table": rows,
    }
    return float(best["threshold"]), info


def with_calibration(card: PerceptionCard, threshold: float, info: dict) -> PerceptionCard:
    return replace(card, threshold=threshold, calibration=info)
