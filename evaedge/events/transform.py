"""Spatial transforms of event arrays: crop and integer downscale (for running a model trained at
another resolution on a larger sensor).

crop(X, Y, W, H) keeps the events with X <= x < X+W and Y <= y < Y+H and shifts them to the
origin: a W×H sensor. downscale(K) maps x -> x // K, y -> y // K on a ceil(W/K)×ceil(H/K) sensor
(every event is kept; a K×K block of pixels becomes one, so per-pixel event counts grow ~K²;
the per-bin normalisation of the voxel grid absorbs that). Crop is applied before downscale.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from evaedge.errors import EvaedgeError
from evaedge.events.array import EventArray


def parse_crop(text: str) -> tuple[int, int, int, int]:
    """"X,Y,W,H" -> (x, y, w, h); ValueError with the expected form otherwise."""
    parts = text.replace(" ", "").split(",")
    if len(parts) != 4 or not all(p.isdigit() for p in parts):
        raise ValueError(f"crop must be X,Y,W,H (non-negative integers), got {text!r}")
    x, y, w, h = map(int, parts)
    if w == 0 or h == 0:
        raise ValueError(f"crop width and height must be positive, got {text!r}")
    return x, y, w, h


def crop(events: EventArray, x0: int, y0: int, w: int, h: int) -> EventArray:
    """Events inside the window, shifted to it; the window must lie inside the sensor."""
    if x0 + w > events.width or y0 + h > events.height:
        raise EvaedgeError(f"crop {x0},{y0},{w},{h} reaches outside the "
                           f"{events.width}x{events.height} sensor")
    x, y = np.asarray(events.x), np.asarray(events.y)
    keep = (x >= x0) & (x < x0 + w) & (y >= y0) & (y < y0 + h)
    return EventArray((x[keep] - x0).astype(x.dtype), (y[keep] - y0).astype(y.dtype),
                      events.t_us[keep], events.p[keep], w, h)


def downscale(events: EventArray, k: int) -> EventArray:
    """x // k, y // k on a ceil(width / k) × ceil(height / k) sensor."""
    if k < 1:
        raise EvaedgeError(f"downscale factor must be >= 1, got {k}")
    if k == 1:
        return events
    x, y = np.asarray(events.x), np.asarray(events.y)
    return EventArray((x // k).astype(x.dtype), (y // k).astype(y.dtype), events.t_us, events.p,
                      -(-events.width // k), -(-events.height // k))


@dataclass(frozen=True)
class SpatialTransform:
    """Crop (optional) then downscale, with the output sensor size known up front."""

    width: int  # input sensor
    height: int
    crop: tuple[int, int, int, int] | None = None
    factor: int = 1

    def __post_init__(self):
        if self.crop is not None:
            x0, y0, w, h = self.crop
            if x0 + w > self.width or y0 + h > self.height:
                raise EvaedgeError(f"crop {x0},{y0},{w},{h} reaches outside the "
                                   f"{self.width}x{self.height} sensor")
        if self.factor < 1:
            raise EvaedgeError(f"downscale factor must be >= 1, got {self.factor}")

    @property
    def out_size(self) -> tuple[int, int]:
        w, h = (self.crop[2], self.crop[3]) if self.crop else (self.width, self.height)
        return -(-w // self.factor), -(-h // self.factor)

    def __call__(self, events: EventArray) -> EventArray:
        if self.crop is not None:
            events = crop(events, *self.crop)
        return downscale(events, self.factor)
