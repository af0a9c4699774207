"""Augmentations of event windows that keep the physics exact, each with its flow transform (numpy).

An augmentation maps a window's events (x, y, t_us, p on an H×W sensor) and, where there is one,
its flow (displacements [..., 2, H, W] from the window start) so that warping the new events by the
new flow sharpens them exactly as the old flow sharpened the old events:

- `flip_x` / `flip_y`: a mirrored sensor; u (or v) negated and the field mirrored.
- `rot90`: the sensor turned by 90° (H and W swap); (u, v) → (v, −u) and the field turned.
- `time_scale`: t → t0 + s·(t − t0). Motion looks 1/s as fast: over a fixed duration the flow is
  the old flow at time (t − t0)/s (`scaled_flow_targets` reads it off time-dense ground truth).
  s < 1 is the lever against under-reading magnitude: real slow motion becomes fast motion.
- `reverse`: t → t0 + t1 − t, polarity swapped (a brightness rise seen backwards is a fall); the
  flow from the new start is the negated flow, read at the positions the events reach at t1.
- `downscale`: a sensor of half (1/k) the size; coordinates and flow divided by k.
- `dropout`, `add_noise`, `add_hot_pixels`: fewer events, background activity, hot pixels (no flow
  change: they carry no motion).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np


@dataclass(frozen=True)
class Events:
    """A window's events: integer pixels x, y (int64), t_us (int64), p (uint8 0/1), sensor H×W."""

    x: np.ndarray
    y: np.ndarray
    t_us: np.ndarray
    p: np.ndarray
    height: int
    width: int

    def __len__(self) -> int:
        return int(self.t_us.shape[0])

    def subset(self, index) -> "Events":
        return replace(self, x=self.x[index], y=self.y[index], t_us=self.t_us[index], p=self.p[index])

    def sorted(self) -> "Events":
        return self.subset(np.argsort(self.t_us, kind="stable"))

    @classmethod
    def of(cls, x, y, t_us, p, height: int, width: int) -> "Events":
        return cls(np.asarray(x, np.int64), np.asarray(y, np.int64), np.asarray(t_us, np.int64),
                   np.asarray(p, np.uint8), int(height), int(width))


# --- geometry: exact pixel permutations ---------------------------------------------------------

def flip_x(ev: Events, flow: np.ndarray | None = None):
    """Mirror left-right: x → W−1−x; flow field mirrored, u negated."""
    out = replace(ev, x=ev.width - 1 - ev.x)
    if flow is None:
        return out, None
    f = flow[..., ::-1].copy()
    f[..., 0, :, :] *= -1
    return out, f


def flip_y(ev: Events, flow: np.ndarray | None = None):
    """Mirror top-bottom: y → H−1−y; flow field mirrored, v negated."""
    out = replace(ev, y=ev.height - 1 - ev.y)
    if flow is None:
        return out, None
    f = flow[..., ::-1, :].copy()
    f[..., 1, :, :] *= -1
    return out, f


def rot90(ev: Events, flow: np.ndarray | None = None, k: int = 1):
    """Turn the sensor k quarter turns (new x = y, new y = W−1−x per turn; H and W swap):
    a displacement (u, v) becomes (v, −u), and the field turns with np.rot90."""
    for _ in range(k % 4):
        ev = Events(ev.y, ev.width - 1 - ev.x, ev.t_us, ev.p, ev.width, ev.height)
        if flow is not None:
            turned = np.rot90(flow, 1, axes=(-2, -1))  # new[i, j] = old[j, W-1-i]
            flow = np.stack([turned[..., 1, :, :], -turned[..., 0, :, :]], axis=-3)
    return ev, (None if flow is None else np.ascontiguousarray(flow))


def downscale(ev: Events, flow: np.ndarray | None = None, factor: int = 2):
    """A sensor 1/factor the size: pixel (x // k, y // k), flow averaged over k×k blocks and / k."""
    h, w = ev.height // factor, ev.width // factor
    keep = (ev.x // factor < w) & (ev.y // factor < h)
    out = Events(ev.x[keep] // factor, ev.y[keep] // factor, ev.t_us[keep], ev.p[keep], h, w)
    if flow is None:
        return out, None
    f = flow[..., :h * factor, :w * factor]
    f = f.reshape(f.shape[:-2] + (h, factor, w, factor)).mean(axis=(-3, -1)) / factor
    return out, f.astype(flow.dtype)


def crop(ev: Events, y0: int, x0: int, height: int, width: int, flow: np.ndarray | None = None):
    """The events inside the box, in its coordinates; the flow cut to it."""
    x, y = ev.x - x0, ev.y - y0
    keep = (x >= 0) & (x < width) & (y >= 0) & (y < height)
    out = Events(x[keep], y[keep], ev.t_us[keep], ev.p[keep], height, width)
    return out, None if flow is None else flow[..., y0:y0 + height, x0:x0 + width]


# --- time -------------------------------------------------------------------------------------

def time_scale(ev: Events, s: float, t0_us: int) -> Events:
    """t → t0 + s·(t − t0): the same events played s times as long (motion 1/s as fast)."""
    t = t0_us + np.rint((ev.t_us - t0_us) * float(s)).astype(np.int64)
    return replace(ev, t_us=t)


def scaled_flow_targets(flows: np.ndarray, s: float) -> np.ndarray:
    """Time-dense flows after `time_scale(s)`, from time-dense ground truth before it.

    flows: [N, 2, H, W], flows[j] = F(t0 → t0 + j·τ) (flows[0] = 0). After scaling, bin j covers the
    old time j·τ/s: F'(j) = F(j/s), read by linear interpolation between the old bins (the motion
    inside a bin taken as uniform). Needs s >= 1 (the old window must cover the new one)."""
    n = flows.shape[0]
    if s < 1:
        raise ValueError(f"time scale {s} < 1 needs flow beyond the window; use s >= 1")
    pos = np.arange(n) / float(s)
    lo = np.floor(pos).astype(int)
    hi = np.minimum(lo + 1, n - 1)
    frac = (pos - lo)[:, None, None, None]
    return ((1 - frac) * flows[lo] + frac * flows[hi]).astype(flows.dtype)


def reverse(ev: Events, t0_us: int, t1_us: int, flow: np.ndarray | None = None):
    """Play [t0, t1] backwards: t → t0 + t1 − t, polarity swapped; events sorted again.

    flow (F(t0 → t1) [2, H, W]) becomes the flow from the new start (the old t1): −F, moved to the
    pixels the events reach at t1 (nearest pixel; for a translation it is −F everywhere)."""
    out = replace(ev, t_us=t0_us + t1_us - ev.t_us, p=(1 - ev.p).astype(np.uint8)).sorted()
    if flow is None:
        return out, None
    h, w = flow.shape[-2:]
    ys, xs = np.mgrid[0:h, 0:w]
    xt = np.clip(np.rint(xs + flow[0]), 0, w - 1).astype(int)
    yt = np.clip(np.rint(ys + flow[1]), 0, h - 1).astype(int)
    back = -flow.copy()
    back[:, yt, xt] = -flow[:, ys, xs]
    return out, back


# --- events that carry no motion ------------------------------------------------------------------

def dropout(ev: Events, keep: float, rng: np.random.Generator) -> Events:
    """Each event kept with probability `keep` (a less sensitive camera)."""
    return ev.subset(np.flatnonzero(rng.random(len(ev)) < keep))


def add_noise(ev: Events, rate_hz_px: float, t0_us: int, t1_us: int, rng: np.random.Generator) -> Events:
    """Background activity: uniform random events at rate_hz_px per pixel over [t0, t1)."""
    count = rng.poisson(rate_hz_px * ev.height * ev.width * (t1_us - t0_us) / 1e6)
    return _merge(ev, rng.integers(0, ev.width, count), rng.integers(0, ev.height, count),
                  rng.integers(t0_us, max(t1_us, t0_us + 1), count), rng.integers(0, 2, count))


def add_hot_pixels(ev: Events, pixels: int, rate_hz: float, t0_us: int, t1_us: int,
                   rng: np.random.Generator) -> Events:
    """`pixels` hot pixels firing at ~rate_hz each over [t0, t1) (random times, either polarity)."""
    hx, hy = rng.integers(0, ev.width, pixels), rng.integers(0, ev.height, pixels)
    counts = rng.poisson(rate_hz * (t1_us - t0_us) / 1e6, pixels)
    idx = np.repeat(np.arange(pixels), counts)
    return _merge(ev, hx[idx], hy[idx], rng.integers(t0_us, max(t1_us, t0_us + 1), len(idx)),
                  rng.integers(0, 2, len(idx)))


def _merge(ev: Events, x, y, t, p) -> Events:
    return Events(np.concatenate([ev.x, x]), np.concatenate([ev.y, y]),
                  np.concatenate([ev.t_us, t]), np.concatenate([ev.p, np.asarray(p, np.uint8)]),
                  ev.height, ev.width).sorted()
