"""Training samples streamed from disk: a torch Dataset whose items are built in DataLoader
worker processes, beside the compute.

Every sample has a key (step, slot): its random draw (which window, the crop, the flip; for a
self-supervised slot, the whole augmented real window) is seeded by (seed, step, slot) alone, so a
run is the same whatever the number of workers, a resumed run continues exactly where it stopped,
and under torchrun rank r takes slots r·B … r·B + B − 1 of each step's global batch (a
deterministic shard: 2 processes of batch B see the samples of one process of batch 2B).
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset, Sampler

from evaedge.errors import EvaedgeError
from evaedge.models.data import WindowIndex

SYNTH, REAL = 0, 1  # slot kinds


@dataclass(frozen=True)
class Shard:
    """This process's part of every step: `batch` labelled and `real_batch` real slots."""

    batch: int
    real_batch: int = 0
    rank: int = 0
    world: int = 1

    def keys(self, step: int) -> list[tuple[int, int, int]]:
        synth = [(SYNTH, step, self.rank * self.batch + j) for j in range(self.batch)]
        real = [(REAL, step, self.rank * self.real_batch + j) for j in range(self.real_batch)]
        return synth + real


class StepBatches(Sampler):
    """The keys of steps start … stop − 1, one list per step (a DataLoader batch_sampler)."""

    def __init__(self, shard: Shard, start: int, stop: int):
        self.shard, self.start, self.stop = shard, start, stop

    def __iter__(self):
        return (self.shard.keys(step) for step in range(self.start, self.stop))

    def __len__(self) -> int:
        return max(self.stop - self.start, 0)


class TrainSamples(Dataset):
    """Keys (kind, step, slot) -> a labelled crop (SYNTH: synth or DSEC windows) or an augmented
    real window (REAL: realpool.RealEventPool, for the self-supervised loss)."""

    def __init__(self, labelled: WindowIndex | None, crop: tuple[int, int], seed: int = 0,
                 real=None, real_events: int = 30_000, flip: bool = True):
        self.labelled, self.crop, self.seed, self.flip = labelled, tuple(crop), seed, flip
        self.real, self.real_events = real, real_events
        if labelled is not None and len(labelled):
            h, w = labelled.size
            if crop[0] > h or crop[1] > w:
                raise EvaedgeError(f"crop {crop[0]}x{crop[1]} is larger than the data ({h}x{w})")

    def __getitem__(self, key):
        kind, step, slot = key
        rng = np.random.default_rng([self.seed, kind, step, slot])
        if kind == REAL:
            return kind, self.real.sample(self.crop, rng, self.real_events)
        return kind, labelled_crop(self.labelled, self.crop, rng, self.flip)


def labelled_crop(index: WindowIndex, crop, rng: np.random.Generator, flip: bool = True):
    """A random window, a random crop of it, and a horizontal flip (u negated) half the time:
    (bins [N,h,w], flows [G,2,h,w], valid [G,h,w])."""
    h, w = index.size
    ch, cw = crop
    i = int(rng.integers(0, len(index)))
    y0, x0 = int(rng.integers(0, h - ch + 1)), int(rng.integers(0, w - cw + 1))
    bins, flows, valid = index.read(i, (y0, x0, ch, cw))
    if flip and rng.random() < 0.5:
        bins, flows, valid = bins[..., ::-1], flows[..., ::-1], valid[..., ::-1]
        flows = flows * np.array([-1, 1], np.float32)[:, None, None]
    return np.ascontiguousarray(bins), np.ascontiguousarray(flows), np.ascontiguousarray(valid)


@dataclass
class Batch:
    """One step's samples on the CPU: labelled (bins, flows, valid) tensors or None, real bins
    [R,N,h,w] and their events [(x, y, t_us, p)] or None."""

    labelled: tuple[torch.Tensor, torch.Tensor, torch.Tensor] | None
    real_bins: torch.Tensor | None = None
    real_events: list | None = None

    def pin_memory(self) -> "Batch":
        """Page-locked copies (the DataLoader's pin_memory=True on a GPU: faster, async copies)."""
        labelled = tuple(t.pin_memory() for t in self.labelled) if self.labelled is not None else None
        real = self.real_bins.pin_memory() if self.real_bins is not None else None
        return Batch(labelled, real, self.real_events)


def collate(items) -> Batch:
    synth = [s for kind, s in items if kind == SYNTH]
    real = [s for kind, s in items if kind == REAL]
    labelled = tuple(torch.from_numpy(np.stack(parts)) for parts in zip(*synth)) if synth else None
    if not real:
        return Batch(labelled)
    return Batch(labelled, torch.from_numpy(np.stack([b for b, _ in real])), [e for _, e in real])


def _quiet_worker(_):
    torch.set_num_threads(1)  # the workers build bins in numpy; the compute keeps its threads


def step_loader(samples: TrainSamples, shard: Shard, start: int, stop: int, workers: int,
                pin_memory: bool = False) -> DataLoader:
    """Batches of steps start … stop − 1 for this process, built by `workers` processes (0: here)."""
    return DataLoader(samples, batch_sampler=StepBatches(shard, start, stop), collate_fn=collate,
                      num_workers=workers, worker_init_fn=_quiet_worker if workers else None,
                      pin_memory=pin_memory, prefetch_factor=4 if workers else None,
                      persistent_workers=False)


# --- whole windows, for validation -------------------------------------------------------------

class WholeWindows(Dataset):
    """Window i of an index over the whole sensor, unaugmented: (bins, flows, valid)."""

    def __init__(self, index: WindowIndex):
        self.index = index

    def __len__(self) -> int:
        return len(self.index)

    def __getitem__(self, i):
        return self.index.read(int(i))


def whole_windows(index: WindowIndex, batch: int = 4, workers: int = 0) -> DataLoader:
    return DataLoader(WholeWindows(index), batch_size=batch, shuffle=False, num_workers=workers,
                      worker_init_fn=_quiet_worker if workers else None)


def default_workers() -> int:
    """Half the cores this process may use, at most 8: the rest run the compute."""
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    return max(1, min(8, cores // 2))
