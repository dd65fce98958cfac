"""Training samples from driving logs: a torch ``Dataset`` and a ``DataLoader`` with workers.

Each sample is (image uint8 CHW 66×200 in the preprocessing colour space, label float32), and
with ``SampleSpec(commands=True)`` also the route command's branch index (int64; a flipped
sample's left is right). Augmentation randomness comes from ``Generator([seed, draw, index])``,
so a sample does not depend on which worker made it, and the same seed gives the same epoch. The
draw (the epoch, or for :class:`CommandBalancedSampler` the epoch and repeat) travels in the index
(``draw * len + row``), since persistent workers hold their own copy of the dataset. Frames come
from a :class:`~drivelab.data.frame_cache.FrameCache` when one is given (decoded once per log),
else from the JPEG files (decoded per sample); both give the same samples.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, NamedTuple

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset, Sampler

from drivelab.data.augment import AugmentConfig, Augmenter, rig_cameras
from drivelab.data.commands import MIRRORED, command_indices
from drivelab.data.frame_cache import FrameCache
from drivelab.data.preprocess import PreprocessConfig, preprocess, read_rgb
from drivelab.data.reader import DrivingLog
from drivelab.data.udacity import GROUND_TRUTH_NAME, IMAGE_COLUMNS
from drivelab.sim.vehicle import SteeringGeometry

Label = Literal["steering", "curvature"]


@dataclass(frozen=True)
class SampleSpec:
    preprocess: PreprocessConfig = PreprocessConfig()
    label: Label = "steering"  #: normalised steering, or the paper's and NVIDIA's curvature 1/r (1/m, right +)
    throttle: bool = False  #: a second output for throttle
    commands: bool = False  #: samples carry the route command's branch index (a third tensor)


class Sample(NamedTuple):
    image: np.ndarray  #: preprocessed HWC uint8
    label: float
    throttle: float
    command: int  #: branch index (drivelab.data.commands.COMMANDS), mirrored with the image; 0 (follow) without commands


class DrivingDataset(Dataset):
    """Rows of a log as training samples; ``augment=None`` gives plain center frames (validation).

    ``frames``: cached frames of the log this one is a subset of (:func:`~drivelab.data.frame_cache.cache_frames`).
    """

    def __init__(
        self,
        log: DrivingLog,
        spec: SampleSpec | None = None,
        augment: AugmentConfig | None = None,
        seed: int = 0,
        frames: FrameCache | None = None,
    ) -> None:
        self.log, self.spec, self.seed, self.frames = log, spec or SampleSpec(), seed, frames
        self.epoch = 0
        self.augmenter = Augmenter(augment, rig_cameras(log.recording)) if augment is not None else None
        self.geometry = SteeringGeometry()
        self._paths = {c: log.images(c) for c in IMAGE_COLUMNS}
        indices = command_indices(log)
        if self.spec.commands and indices is None:
            raise ValueError(f"{', '.join(map(str, log.logs))}: samples with commands need a 'command' column in {GROUND_TRUTH_NAME}")
        self.commands = indices if indices is not None else np.zeros(len(log), np.int64)  # a loop: follow

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def __len__(self) -> int:
        return len(self.log)

    def sample(self, i: int, epoch: int | None = None) -> Sample:
        """Row i in an epoch (default: the current one); ``epoch`` is the draw of augmentation randomness."""
        log = self.log
        steering = float(log.steering[i])
        command = int(self.commands[i])
        available = [c for c in IMAGE_COLUMNS if self._paths[c][i]]
        if self.augmenter is not None:
            rng = np.random.default_rng([self.seed, self.epoch if epoch is None else epoch, int(i)])
            cam = self.augmenter.choose_camera(available, rng)
            frame = self.frame(cam, i)
            x, steering, flipped = self.augmenter.augment(frame, cam, steering, float(log.speed_mph[i]), rng, self.spec.preprocess)
            command = int(MIRRORED[command]) if flipped else command
        else:
            cam = "center" if "center" in available else available[0]
            x = preprocess(self.frame(cam, i), self.spec.preprocess)
        label = self.geometry.curvature(steering) if self.spec.label == "curvature" else steering
        return Sample(x, label, float(log.throttle[i]), command)

    def frame(self, camera: str, i: int) -> np.ndarray:
        """Row i's full RGB frame of a camera: cached, or decoded from its file."""
        cached = self.frames.frame(camera, int(self.log.source[i]), int(self.log.row[i])) if self.frames is not None else None
        return cached if cached is not None else read_rgb(self._paths[camera][i])

    def __getitem__(self, k: int) -> tuple[torch.Tensor, ...]:
        """(image, target) or, with ``spec.commands``, (image, target, command index)."""
        draw, i = divmod(int(k), len(self))
        s = self.sample(i, self.epoch + draw)
        target = [s.label, s.throttle] if self.spec.throttle else [s.label]
        # (3, 66, 200) as a view of the HWC image: channels-last memory, which the convolutions prefer
        out = (torch.from_numpy(s.image).permute(2, 0, 1), torch.tensor(target, dtype=torch.float32))
        return (*out, torch.tensor(s.command, dtype=torch.long)) if self.spec.commands else out


def cameras_read(log: DrivingLog, augment: AugmentConfig | None) -> list[str]:
    """The camera columns whose frames the samples of ``log`` read, with ``augment`` (None: validation)."""
    if augment is not None and augment.side_cameras:
        return [c for c in IMAGE_COLUMNS if (log.images(c) != "").any()]
    # Augmenter.choose_camera without side cameras: center, or a row's first camera where it has none
    no_center = log.center == ""
    firsts = {"left" if left else "right" for left in log.left[no_center]}
    return [c for c in IMAGE_COLUMNS if (c == "center" and not no_center.all()) or c in firsts]


class EpochSampler(Sampler[int]):
    """Row order of an epoch (seeded permutation, or in order), with the epoch encoded in each index."""

    def __init__(self, n: int, seed: int = 0, shuffle: bool = True) -> None:
        self.n, self.seed, self.shuffle, self.epoch = n, seed, shuffle, 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def __iter__(self):  # noqa: ANN204
        order = np.random.default_rng([self.seed, self.epoch]).permutation(self.n) if self.shuffle else np.arange(self.n)
        return iter((self.epoch * self.n + order).tolist())

    def __len__(self) -> int:
        return self.n


class CommandBalancedSampler(Sampler[int]):
    """An epoch of ``len(classes)`` draws in which every class present is drawn equally often (± 1), in a seeded order.

    Conditional imitation learning balances commands in its batches: turns are a few per cent of the frames.
    Each class's share of the epoch's draws is filled with its rows in a fresh seeded permutation, repeated where
    the class has fewer rows than draws, so its rows are drawn as evenly as they can be; the common class is thinned
    to its share, a different subset each epoch. A repeated row is a new draw of augmentation randomness:
    each index is ``(epoch · stride + repeat) · n + row``. One class alone gives :class:`EpochSampler`'s order.
    """

    def __init__(self, classes: np.ndarray, seed: int = 0) -> None:
        self.classes = np.asarray(classes)
        self.n, self.seed, self.epoch = len(self.classes), seed, 0
        self.groups = [np.flatnonzero(self.classes == c) for c in np.unique(self.classes)]
        share = math.ceil(self.n / max(len(self.groups), 1))
        self.stride = max((math.ceil(share / len(g)) for g in self.groups), default=1)  # the most repeats of a row

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def __iter__(self):  # noqa: ANN204
        rng = np.random.default_rng([self.seed, self.epoch])
        if len(self.groups) <= 1:
            return iter((self.epoch * self.n + rng.permutation(self.n)).tolist())
        k = len(self.groups)
        shares = np.full(k, self.n // k)
        shares[rng.permutation(k)[: self.n % k]] += 1
        keys = []
        for rows, share in zip(self.groups, shares, strict=True):
            repeats = math.ceil(share / len(rows))
            drawn = np.concatenate([rng.permutation(rows) for _ in range(repeats)])[:share]
            repeat = np.arange(share) // len(rows)
            keys.append((self.epoch * self.stride + repeat) * self.n + drawn)
        return iter(rng.permutation(np.concatenate(keys)).tolist())

    def __len__(self) -> int:
        return self.n


def make_loader(
    dataset: DrivingDataset,
    batch_size: int = 64,
    shuffle: bool = True,
    workers: int = 2,
    seed: int = 0,
    drop_last: bool = False,
    balance: np.ndarray | None = None,
) -> DataLoader:
    """A DataLoader with background workers (``workers=0``: in the main process); ``loader.sampler.set_epoch(e)``.

    ``balance``: a class per row (the command indices) drawn equally often in each epoch (:class:`CommandBalancedSampler`).
    """
    # workers start from a clean interpreter ("forkserver"/"spawn"): forking a process whose OpenCV and
    # torch thread pools are running can deadlock the children
    ctx = None
    if workers > 0:
        import multiprocessing as mp

        ctx = "forkserver" if "forkserver" in mp.get_all_start_methods() else "spawn"
    return DataLoader(
        dataset,
        batch_size=batch_size,
        sampler=CommandBalancedSampler(balance, seed) if balance is not None else EpochSampler(len(dataset), seed, shuffle),
        num_workers=workers,
        drop_last=drop_last,
        persistent_workers=workers > 0,
        prefetch_factor=4 if workers > 0 else None,
        pin_memory=False,
        worker_init_fn=_worker_init if workers > 0 else None,
        multiprocessing_context=ctx,
        collate_fn=collate_channels_last,
    )


def collate_channels_last(batch: list[tuple[torch.Tensor, ...]]) -> tuple[torch.Tensor, ...]:
    """Stack (3, H, W) channels-last views into an (N, 3, H, W) batch in channels-last memory, without a copy back;
    the sample's other tensors (target, command index) stacked as they are."""
    x = torch.stack([b[0].permute(1, 2, 0) for b in batch]).permute(0, 3, 1, 2)
    return (x, *(torch.stack([b[k] for b in batch]) for k in range(1, len(batch[0]))))


def _worker_init(_: int) -> None:
    import os

    import cv2

    cv2.setNumThreads(1)  # one decode thread per worker: the workers already run in parallel
    torch.set_num_threads(1)
    if hasattr(os, "nice"):
        os.nice(5)  # training threads first; the workers fill the gaps (the queue is prefetched)


def split_by_row(n: int, val_fraction: float, seed: int = 0, block: int = 300) -> tuple[np.ndarray, np.ndarray]:
    """Train/validation indices by contiguous blocks of rows (10 s at 30 fps), so that nearly identical
    neighbouring frames do not land on both sides of the split."""
    if not 0 <= val_fraction < 1:
        raise ValueError(f"val fraction must be in [0, 1), got {val_fraction}")
    blocks = np.arange(n) // block
    nb = int(blocks.max()) + 1 if n else 0
    rng = np.random.default_rng(seed)
    n_val = int(round(nb * val_fraction))
    if val_fraction > 0 and nb > 1:
        n_val = max(n_val, 1)
    val_blocks = rng.permutation(nb)[:n_val]
    is_val = np.isin(blocks, val_blocks)
    return np.nonzero(~is_val)[0], np.nonzero(is_val)[0]
