"""MVSEC `*_data.hdf5`: `davis/{left,right}/events`, an N×4 float64 array [x, y, t, p], t absolute
in seconds (ROS time), p ∈ {-1, +1} (FORMATS.md §3.2, tub-rip/event_based_optical_flow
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

from ..errors import EvaedgeError
from .scan import Decoded, ScannedSource, seconds_to_monotonic_us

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
        try:
            self._file = h5py.File(self.path, "r")
        except OSError as exc:
            raise EvaedgeError(f"{self.path}: cannot open as HDF5 ({exc})") from None
        name = mvsec_dataset(self._file, camera)
        if name is None:
            self.close()
            raise EvaedgeError(f"{self.path}: no davis/{camera}/events dataset (not MVSEC)")
        self._d = self._file[name]
        if self._d.ndim != 2 or self._d.shape[1] < 4:
            self.close()
            raise EvaedgeError(f"{self.path}: {name} has shape {self._d.shape}, expected N×4")
        self._block_rows = block_rows
        try:
            self._index()
        except (OSError, RuntimeError, ValueError) as exc:
            self.close()
            raise EvaedgeError(f"{self.path}: cannot read {name}, truncated or corrupt "
                               f"({exc})") from None
        except EvaedgeError:
            self.close()
            raise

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
        if t.size:
            if scanning and (x.min() < 0 or y.min() < 0 or not np.isfinite(rows).all()):
                raise EvaedgeError(f"{self.path}: negative or non-finite values in rows "
                                   f"{start}..{stop}")
        return Decoded(x.astype(np.uint16), y.astype(np.uint16), t, (p > 0).astype(np.uint8))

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
