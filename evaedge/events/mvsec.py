"""MVSEC `*_data.hdf5`: `davis/{left,right}/events`, an N×4 float64 array [x, y, t, p], t absolute
in seconds (ROS time), p ∈ {-1, +1} (tub-rip/event_based_optical_flow
`src/data_loader/mvsec.py`). DAVIS 346×260 when the events fit, else max+1.

t_us = round(t · 10^6) (float64 seconds near 1.5e9 keep µs: the spacing of doubles there is
0.24 µs); p = 1 if p > 0 else 0. Time that steps back is clamped to the running maximum (a step
of more than 1 s is an error). Read in row blocks, so memory stays bounded.
"""

from __future__ import annotations

import os

import hdf5plugin  # noqa: F401  (registers compression filters before h5py opens a file)
import h5py
import numpy as np

from evaedge.errors import EvaedgeError
from evaedge.events.limits import H5_ERRORS, MAX_SENSOR_SIDE
from evaedge.events.scan import Decoded, ScannedSource, seconds_to_monotonic_us

BLOCK_ROWS = 1 << 20
MVSEC_SIZE = (346, 260)


def mvsec_dataset(f: h5py.File, camera: str = "left") -> str | None:
    name = f"davis/{camera}/events"
    return name if name in f else None


class MvsecReader(ScannedSource):
    """An open MVSEC hdf5 file (one camera's events)."""

    known_size = MVSEC_SIZE

    def __init__(self, path: str | os.PathLike, camera: str = "left", block_rows: int = BLOCK_ROWS):
        self.path = os.fspath(path)
        self.camera = camera
        self._block_rows = block_rows
        try:
            self._file = h5py.File(self.path, "r")
        except H5_ERRORS as exc:
            raise EvaedgeError(f"{self.path}: cannot open as HDF5 ({exc})") from None
        try:
            self._d = self._events_dataset()
            self._index()
        except EvaedgeError:
            self.close()
            raise
        except H5_ERRORS as exc:
            self.close()
            raise EvaedgeError(f"{self.path}: cannot read davis/{camera}/events, truncated or "
                               f"corrupt ({exc})") from None

    def _events_dataset(self) -> h5py.Dataset:
        """davis/<camera>/events, checked to be a real-valued N×4 (or wider) dataset."""
        name = mvsec_dataset(self._file, self.camera)
        if name is None:
            raise EvaedgeError(f"{self.path}: no davis/{self.camera}/events dataset (not MVSEC)")
        d = self._file[name]
        if not isinstance(d, h5py.Dataset):
            raise EvaedgeError(f"{self.path}: {name} is a {type(d).__name__}, expected a dataset")
        if d.ndim != 2 or d.shape[1] < 4:
            raise EvaedgeError(f"{self.path}: {name} has shape {d.shape}, expected N×4")
        if d.dtype.kind not in "fiu":
            raise EvaedgeError(f"{self.path}: {name} has dtype {d.dtype}, expected numbers")
        return d

    def _scan(self):
        t_max = -1
        for start in range(0, self._d.shape[0], self._block_rows):
            handle = (start, min(start + self._block_rows, self._d.shape[0]), t_max)
            dec = self._decode(handle, scanning=True)
            t_max = int(dec.t_us[-1]) if len(dec) else t_max
            yield handle, dec

    def _decode(self, handle, scanning: bool = False) -> Decoded:
        start, stop, t_before = handle
        rows = self._d[start:stop]
        x, y, t_s, p = rows[:, 0], rows[:, 1], rows[:, 2], rows[:, 3]
        t = seconds_to_monotonic_us(t_s, t_before, scanning, self.path, f"rows {start}..{stop}")
        if scanning:
            self._check_rows(x, y, p, start)
        return Decoded(x.astype(np.uint16), y.astype(np.uint16), t, (p > 0).astype(np.uint8))

    def _check_rows(self, x: np.ndarray, y: np.ndarray, p: np.ndarray, start: int) -> None:
        """Whole pixels inside the bound and p in {-1, 0, 1}, else the first bad row is named
        (a cast to uint16 would turn NaN, 1e20 or 70000 into some pixel)."""
        bad_xy = ~((x >= 0) & (x < MAX_SENSOR_SIDE) & (y >= 0) & (y < MAX_SENSOR_SIDE)
                   & (x == np.floor(x)) & (y == np.floor(y)))
        bad = bad_xy | ~((p == 1) | (p == -1) | (p == 0))
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            what = f"pixel ({x[i]:g}, {y[i]:g})" if bad_xy[i] else f"polarity {p[i]:g}"
            raise EvaedgeError(f"{self.path}: row {start + i} of davis/{self.camera}/events: "
                               f"{what} out of range (x, y whole pixels < {MAX_SENSOR_SIDE}, "
                               f"p ±1)")

    def close(self) -> None:
        f = getattr(self, "_file", None)
        if f is not None:
            f.close()
            self._file = None


def write_mvsec(path: str | os.PathLike, x, y, t_s, p, camera: str = "left") -> None:
    """Write an MVSEC-like file (for tests): davis/<camera>/events = [x, y, t (s), p (±1)]."""
    with h5py.File(path, "w") as f:
        f.create_dataset(f"davis/{camera}/events",
                         data=np.stack([x, y, t_s, p], axis=1).astype(np.float64))
