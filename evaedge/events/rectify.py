"""DSEC rectification: from the distorted sensor frame to the rectified frame of the ground truth.

`rectify_map.h5` holds `rectify_map` [H, W, 2] (float): for each distorted pixel (y, x) its
rectified (x, y). The official loader (uzh-rpg/DSEC `scripts/dataset/
sequence.py` `rectify_events` + `representations.py` `VoxelGrid.convert`) looks every event up in
the map and splats it bilinearly at its rectified, fractional position into the voxel grid.

The runtime bins events at their distorted pixel first (one bin per τ, streaming), then calls
`Rectifier.rectify_bin`: every distorted pixel's value is splatted bilinearly at its rectified
position. Splatting is linear, so this equals the official per-event splat of the same events
exactly (all events of a pixel share its rectified position); normalise *after* rectifying, as
the official loader does (`normalize_bin(rectifier.rectify_bin(raw_bin))`).
Bilinear weights use floor(): for a rectified coordinate in (-1, 0) the official code's int()
truncation gives a negative weight to pixel 1; here that event part falls outside the image
(dropped), the standard bilinear rule. Non-finite map entries are dropped pixels.
"""

from __future__ import annotations

import os

import hdf5plugin  # noqa: F401  (DSEC files use its filters)
import h5py
import numpy as np

from evaedge.errors import EvaedgeError


class Rectifier:
    """`Rectifier("rectify_map.h5")` or `Rectifier(map_array)`; `rectify_bin(bin[H, W])`."""

    def __init__(self, source: str | os.PathLike | np.ndarray, dataset: str = "rectify_map"):
        if isinstance(source, np.ndarray):
            self.path = "<array>"
            rmap = source
        else:
            self.path = os.fspath(source)
            rmap = _load_map(self.path, dataset)
        if rmap.ndim != 3 or rmap.shape[2] != 2:
            raise EvaedgeError(f"{self.path}: rectify map has shape {rmap.shape}, "
                               f"expected [H, W, 2]")
        self.height, self.width = int(rmap.shape[0]), int(rmap.shape[1])
        self.map = rmap.astype(np.float64)
        self._table = None  # rectify_bin's splat table, built on its first call (events need none)

    @classmethod
    def from_map(cls, rectify_map: np.ndarray) -> "Rectifier":
        return cls(np.asarray(rectify_map))

    def rectify_events(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Rectified (x, y) float32 of events at integer distorted pixels (as the DSEC loader)."""
        xy = self.map[np.asarray(y, np.intp), np.asarray(x, np.intp)]
        return xy[:, 0].astype(np.float32), xy[:, 1].astype(np.float32)

    def prepare_bins(self):
        """Build rectify_bin's splat table now (the runtime does, so a stream's first bin does
        not pay for it); returns (targets, weights)."""
        if self._table is None:
            self._table = _splat_table(self.map, self.height, self.width)
        return self._table

    def rectify_bin(self, bin_hw: np.ndarray) -> np.ndarray:
        """[H, W] bin at distorted pixels -> [H, W] float32 bin in the rectified frame."""
        b = np.asarray(bin_hw)
        if b.shape != (self.height, self.width):
            raise EvaedgeError(f"{self.path}: bin of shape {b.shape} does not match the "
                               f"{self.height}x{self.width} rectify map")
        flat = b.reshape(-1)
        src = np.flatnonzero(flat)  # bins are sparse: only pixels with events contribute
        targets, weights = self.prepare_bins()
        values = (weights[src] * flat[src, None].astype(np.float64)).ravel()
        out = np.bincount(targets[src].ravel(), weights=values,
                          minlength=self.height * self.width)
        return out.reshape(self.height, self.width).astype(np.float32)

    def rectify_bins(self, bins: np.ndarray) -> np.ndarray:
        """[N, H, W] -> [N, H, W], bin by bin."""
        return np.stack([self.rectify_bin(b) for b in bins])


def _load_map(path: str, dataset: str) -> np.ndarray:
    try:
        with h5py.File(path, "r") as f:
            if dataset not in f:
                raise EvaedgeError(f"{path}: no '{dataset}' dataset (not a DSEC rectify_map.h5)")
            return f[dataset][()]
    except OSError as exc:
        raise EvaedgeError(f"{path}: cannot open as HDF5 ({exc})") from None


def _splat_table(rmap: np.ndarray, h: int, w: int) -> tuple[np.ndarray, np.ndarray]:
    """For every distorted pixel, its 4 target pixels (flat index) and bilinear weights
    (0 where the target lies outside the image or the map entry is not finite)."""
    xr, yr = rmap[..., 0].ravel(), rmap[..., 1].ravel()
    finite = np.isfinite(xr) & np.isfinite(yr)
    xr, yr = np.where(finite, xr, -10.0), np.where(finite, yr, -10.0)
    x0, y0 = np.floor(xr), np.floor(yr)
    fx, fy = xr - x0, yr - y0
    targets, weights = [], []
    for dx, dy, wgt in ((0, 0, (1 - fx) * (1 - fy)), (1, 0, fx * (1 - fy)),
                        (0, 1, (1 - fx) * fy), (1, 1, fx * fy)):
        tx, ty = x0 + dx, y0 + dy
        inside = finite & (tx >= 0) & (tx < w) & (ty >= 0) & (ty < h)
        targets.append(np.where(inside, ty * w + tx, 0).astype(np.int64))
        weights.append(np.where(inside, wgt, 0.0))
    return np.stack(targets, axis=1), np.stack(weights, axis=1)
