"""Self-supervised training windows drawn afresh every step from real recordings, augmented.

Each recording's training span is listed (path, span, event count), and a draw reads only its own
window's events from the file (opened once per process: DataLoader workers open their own), so
memory does not grow with the recordings' length. A window may start at any microsecond, so a 1 s recording gives ~1,000 distinct 50 ms windows instead of 20, and each
draw is augmented with the exact transforms of augment.py (time scaling, time reversal with polarity
swap, quarter turns, mirrors, 2× downscaling, event dropout, background noise, hot pixels). The UVG
bins are built from the augmented events over the whole (transformed) sensor, then cropped, so
their per-bin normalisation is the one the runtime sees.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field, replace

import numpy as np

from evaedge.errors import EvaedgeError
from evaedge.events import open_events
from evaedge.uvg import unified_voxel_grid
from evaedge.models import augment as aug
from evaedge.models.augment import Events


@dataclass(frozen=True)
class AugmentPolicy:
    """How a draw is augmented. time_scale: log-uniform s in this range (s < 1 speeds motion up)."""

    time_scale: tuple[float, float] = (0.4, 1.6)
    reverse: float = 0.5  # probability of playing the window backwards
    turns: bool = True  # random quarter turns (where the crop fits the turned sensor)
    mirror: float = 0.5
    downscale: float = 0.15  # probability of a 2× smaller sensor (where the crop still fits)
    keep: tuple[float, float] = (0.6, 1.0)  # event dropout: share kept
    noise_hz_px: float = 1.0  # background activity up to this rate per pixel
    hot_pixels: float = 0.3  # probability of adding 1-4 hot pixels at 100-2,000 Hz

    @classmethod
    def none(cls) -> "AugmentPolicy":
        return cls(time_scale=(1.0, 1.0), reverse=0.0, turns=False, mirror=0.0, downscale=0.0,
                   keep=(1.0, 1.0), noise_hz_px=0.0, hot_pixels=0.0)


@dataclass
class _Recording:
    name: str
    reader_kwargs: dict
    start_us: int  # absolute: the span's start; draws' times are relative to it
    span_us: int
    count: int  # events in the span (busy recordings are drawn more often)
    height: int
    width: int


@dataclass
class RealEventPool:
    """The training spans of real recordings, sampled into augmented windows of N bins of τ."""

    bins: int
    tau_us: int
    normalize: str = "bin"
    policy: AugmentPolicy = field(default_factory=AugmentPolicy)
    recordings: list[_Recording] = field(default_factory=list)
    _readers: dict = field(default_factory=dict, repr=False, compare=False)
    _pid: int | None = field(default=None, repr=False, compare=False)

    def __getstate__(self):  # open readers stay behind: each process opens its own
        return {**self.__dict__, "_readers": {}, "_pid": None}

    def __len__(self) -> int:
        return len(self.recordings)

    @property
    def window_us(self) -> int:
        return (self.bins - 1) * self.tau_us

    def add(self, path: str, start_us: int | None = None, end_us: int | None = None,
            reader_kwargs: dict | None = None) -> None:
        """Keep the events of [first + start, first + end) of `path` (durations from its first event)."""
        with open_events(os.fspath(path), **(reader_kwargs or {})) as src:
            lo = src.t_start_us + (start_us or 0)
            hi = src.t_end_us if end_us is None else min(src.t_end_us, src.t_start_us + end_us)
            need = (self.bins + 1) * self.tau_us * self.policy.time_scale[1]
            if hi - lo < need:
                raise EvaedgeError(f"{path}: {max(hi - lo, 0) / 1e3:g} ms to train on; a window with its "
                                   f"support and time scaling needs {need / 1e3:g} ms")
            count = sum(len(chunk) for chunk in src.chunks(1_000_000, lo, hi))
            rec = _Recording(os.fspath(path), dict(reader_kwargs or {}), int(lo), int(hi - lo), count,
                             src.height, src.width)
        self.recordings.append(rec)

    def _events(self, rec: _Recording, t0_us: int, t1_us: int) -> Events:
        """The events of [t0, t1) of a recording's span (times relative to its start)."""
        if self._pid != os.getpid():
            self._pid, self._readers = os.getpid(), {}
        if rec.name not in self._readers:
            self._readers[rec.name] = open_events(rec.name, **rec.reader_kwargs)
        ev = self._readers[rec.name].read(rec.start_us + t0_us, rec.start_us + t1_us)
        return Events.of(ev.x, ev.y, ev.t_us - rec.start_us, ev.p, rec.height, rec.width)

    def check_crop(self, crop: tuple[int, int]) -> None:
        for rec in self.recordings:
            h, w = rec.height, rec.width
            if crop[0] > h or crop[1] > w:
                raise EvaedgeError(f"{rec.name}: crop {crop[0]}x{crop[1]} is larger than the sensor "
                                   f"({h}x{w}); pick --crop HxW (multiples of 32) inside it")

    def sample_batch(self, batch: int, crop: tuple[int, int], rng: np.random.Generator,
                     max_events: int = 30_000):
        """(bins [B,N,h,w] float32, [(x, y, t_us from the window start, p)] per window)."""
        draws = [self.sample(crop, rng, max_events) for _ in range(batch)]
        return np.stack([b for b, _ in draws]), [e for _, e in draws]

    def sample(self, crop, rng: np.random.Generator, max_events: int):
        """One augmented window: (bins [N,h,w] float32, (x, y, t_us, p) inside the crop and window)."""
        weights = np.array([r.count for r in self.recordings], float)  # busy recordings teach more
        rec = self.recordings[int(rng.choice(len(self.recordings), p=weights / weights.sum()))]
        ev = self._time_augmented(rec, rng)
        ev = self._geometry(ev, crop, rng)
        ev = self._sensor_effects(ev, rng)
        grid = unified_voxel_grid(ev.x, ev.y, ev.t_us, ev.p, t0_us=0, tau_us=self.tau_us, bins=self.bins,
                                  height=ev.height, width=ev.width, normalize=self.normalize)
        ch, cw = crop
        y0, x0 = int(rng.integers(0, ev.height - ch + 1)), int(rng.integers(0, ev.width - cw + 1))
        inside = ev.subset((ev.t_us >= 0) & (ev.t_us <= self.window_us))
        box, _ = aug.crop(inside, y0, x0, ch, cw)
        if len(box) > max_events:
            box = box.subset(np.sort(rng.choice(len(box), max_events, replace=False)))
        bins = np.ascontiguousarray(grid[:, y0:y0 + ch, x0:x0 + cw])
        return bins, (box.x, box.y, box.t_us, box.p)

    def _time_augmented(self, rec: _Recording, rng) -> Events:
        """A window's events (with the UVG support τ either side), times from its start, scaled by a
        random s and maybe played backwards."""
        lo_s, hi_s = self.policy.time_scale
        s = math.exp(rng.uniform(math.log(lo_s), math.log(hi_s)))
        before, after = self.tau_us / s, self.bins * self.tau_us / s  # original µs either side of t0
        t0 = int(rng.integers(int(before), max(int(rec.span_us - after), int(before) + 1)))
        ev = self._events(rec, math.ceil(t0 - before), math.ceil(t0 + after))  # [t0 − before, t0 + after)
        ev = aug.time_scale(replace(ev, t_us=ev.t_us - t0), s, 0)
        if rng.random() < self.policy.reverse:
            ev, _ = aug.reverse(ev, 0, self.window_us)
        return ev

    def _geometry(self, ev: Events, crop, rng) -> Events:
        ch, cw = crop
        if self.policy.turns:
            fits = [k for k in range(4) if (ev.height, ev.width)[k % 2] >= ch and (ev.width, ev.height)[k % 2] >= cw]
            ev, _ = aug.rot90(ev, k=int(rng.choice(fits)))
        if rng.random() < self.policy.mirror:
            ev, _ = aug.flip_x(ev)
        if (rng.random() < self.policy.downscale and ev.height // 2 >= ch and ev.width // 2 >= cw):
            ev, _ = aug.downscale(ev, factor=2)
        return ev

    def _sensor_effects(self, ev: Events, rng) -> Events:
        p = self.policy
        if p.keep[0] < 1.0:
            ev = aug.dropout(ev, rng.uniform(*p.keep), rng)
        span = (-self.tau_us, self.bins * self.tau_us)
        if p.noise_hz_px > 0:
            ev = aug.add_noise(ev, rng.uniform(0, p.noise_hz_px), *span, rng)
        if rng.random() < p.hot_pixels:
            ev = aug.add_hot_pixels(ev, int(rng.integers(1, 5)), rng.uniform(100, 2000), *span, rng)
        return ev
