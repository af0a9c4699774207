"""`flows.h5` (from `run`) and `flow_gt.h5` (from `synth`): one layout, so `eval` compares them.

flow float32 (or float16) [K,2,H,W] (displacement from window_start_us to t_us), t_us int64 [K],
window_start_us int64 [K]; ground truth adds valid bool [K,H,W]. Attributes: tau_us,
bins_per_window, store ("all": every bin's frame, "final": only each window's last) and, for model
output, the model contract. Layout and a plain-h5py reading example: docs/flows-h5.md.

Written with HDF5's built-in gzip (deflate) + byte shuffle, so any HDF5 reader opens it (h5py
without hdf5plugin, MATLAB, h5dump); older files written with Blosc still read here (hdf5plugin).
The writer shuffles and deflates each frame itself and stores it as the chunk (write_direct_chunk):
with ISA-L's deflate (the `isal` package) a 346×260 frame takes ~2 ms where HDF5's zlib level 1
took ~15, for a 3 % larger file (benchmarks/flows_h5_filters.py); without isal, zlib level 1 gives
the very bytes HDF5's own filters would.
"""

from __future__ import annotations

import os
import queue
import threading
from dataclasses import dataclass, field
from time import perf_counter

import hdf5plugin  # noqa: F401  (registers Blosc before h5py reads or writes a flows file)
import h5py
import numpy as np

from evaedge.errors import EvaedgeError
from evaedge.events.limits import H5_ERRORS
from evaedge.fileio import AtomicOutput
from evaedge.io.flowbag import FlowBagWriter

try:  # a standard zlib stream, ~6x faster than zlib's level 1 here
    from isal import isal_zlib as _deflate
    _DEFLATE_LEVEL = 2
except ImportError:  # pragma: no cover - isal is a dependency; zlib keeps a bare install working
    import zlib as _deflate
    _DEFLATE_LEVEL = 1

# The filters the datasets declare, gzip + shuffle: built into every HDF5 (lzf is h5py-only, Blosc
# needs a plugin). Flow chunks are deflated by FlowWriter._write itself (ISA-L); `valid` by HDF5.
_COMPRESSION = dict(compression="gzip", compression_opts=1, shuffle=True)
FLOW_DTYPES = ("float32", "float16")
STORE_MODES = ("all", "final")


@dataclass
class FlowFile:
    flow: np.ndarray
    t_us: np.ndarray
    window_start_us: np.ndarray
    valid: np.ndarray | None
    attrs: dict = field(default_factory=dict)

    @property
    def bin_index(self) -> np.ndarray:
        """Index of each frame's bin inside its window (1 .. N-1)."""
        tau = int(self.attrs["tau_us"])
        return ((self.t_us - self.window_start_us) // tau).astype(np.int64)


_QUEUE_FRAMES = 4  # frames waiting for the writer thread: bounds memory (4 x 2.4 MB at 640x480)


class FlowWriter:
    """Appends frames to a flows file under a temporary name; `close()` renames it into place.

    Used as a context manager: on an exception the temporary file is removed and nothing at `path`
    changes. Frames are deflated and written by a thread of the writer's own, beside the caller's
    next steps (ISA-L and zlib release the GIL while they compress): `append` copies the frame and
    returns, waiting only when _QUEUE_FRAMES are already queued. An error on that thread is raised
    by the next `append` or by `close`; `thread_s` holds its time per frame. `threaded=False`
    writes each frame inside `append` instead.
    """

    def __init__(self, path, height: int, width: int, attrs: dict, with_valid: bool = False,
                 store: str = "all", dtype: str = "float32", threaded: bool = True):
        self.path = os.fspath(path)
        self._final_bin = _final_bin(attrs, store, dtype, self.path)
        self._output = AtomicOutput(self.path)
        self._file = h5py.File(self._output.open_latched(), "w")
        self._create_datasets(height, width, dtype, with_valid)
        for key, value in attrs.items():
            self._file.attrs[key] = value
        self._file.attrs["store"] = store
        self.count = 0
        # the frame's shape and type, kept here: append asks HDF5 nothing (its lock is the thread's)
        self._frame_shape, self._dtype = (2, height, width), np.dtype(dtype)
        self.thread_s: list[float] = []
        self._error: BaseException | None = None
        self._queue: queue.Queue = queue.Queue(_QUEUE_FRAMES)
        self._thread = None
        if threaded:
            self._thread = threading.Thread(target=self._write_queued, name="evaedge-flows-writer",
                                            daemon=True)
            self._thread.start()

    def _create_datasets(self, height: int, width: int, dtype: str, with_valid: bool) -> None:
        f = self._file
        self._flow = f.create_dataset("flow", (0, 2, height, width), np.dtype(dtype),
                                      maxshape=(None, 2, height, width), chunks=(1, 2, height, width),
                                      **_COMPRESSION)
        self._t = f.create_dataset("t_us", (0,), np.int64, maxshape=(None,), chunks=(1024,))
        self._w = f.create_dataset("window_start_us", (0,), np.int64, maxshape=(None,), chunks=(1024,))
        self._valid = None
        if with_valid:
            self._valid = f.create_dataset("valid", (0, height, width), bool, maxshape=(None, height, width),
                                           chunks=(1, height, width), **_COMPRESSION)

    def append(self, flow: np.ndarray, t_us: int, window_start_us: int,
               valid: np.ndarray | None = None) -> None:
        if self._final_bin and (t_us - window_start_us) != self._final_bin:
            return  # --store final: only each window's last bin
        if self._error is not None:
            self._output.check()  # the write fault behind the thread's error, named
            raise self._error
        self._output.check()
        frame = np.array(flow, self._dtype)  # a copy: the caller may reuse its array
        if frame.shape != self._frame_shape:
            raise EvaedgeError(f"{self.path}: a flow frame of shape {frame.shape}, the file holds "
                               f"{self._frame_shape}")
        item = (self.count, frame, int(t_us), int(window_start_us),
                None if self._valid is None else np.array(valid, bool))
        if self._thread is None:
            with self._output.faults():
                self._write(*item)
        else:
            self._queue.put(item)
        self.count += 1

    def _write_queued(self) -> None:
        """The writer thread: frames in order until close() queues None; after an error it only
        drains the queue (the error is the caller's to raise)."""
        while (item := self._queue.get()) is not None:
            if self._error is None:
                t0 = perf_counter()
                try:
                    self._write(*item)
                except BaseException as exc:  # raised again in the caller's thread
                    self._error = exc
                self.thread_s.append(perf_counter() - t0)

    def _write(self, k: int, frame: np.ndarray, t_us: int, window_start_us: int, valid) -> None:
        """Frame k, its chunk stored as the dataset's filters (shuffle, then deflate) would."""
        shuffled = np.ascontiguousarray(frame.reshape(-1).view(np.uint8).reshape(-1, frame.itemsize).T)
        chunk = _deflate.compress(shuffled.data, _DEFLATE_LEVEL)
        for dset in (self._flow, self._t, self._w) + ((self._valid,) if self._valid else ()):
            dset.resize(k + 1, axis=0)
        self._flow.id.write_direct_chunk((k, 0, 0, 0), chunk)
        self._t[k] = t_us
        self._w[k] = window_start_us
        if self._valid is not None:
            self._valid[k] = valid

    def close(self, ok: bool = True) -> None:
        """ok: the file is renamed into place (an error of the writer thread is raised instead);
        else the temporary file is removed."""
        if self._file is None:
            return
        if self._thread is not None:
            self._queue.put(None)
            self._thread.join()
        error, self._error = self._error, None
        try:
            with self._output.committing(ok and error is None), self._file:
                pass
        finally:
            self._file = None
        if ok and error is not None:
            self._output.check()
            raise error

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close(ok=exc_type is None)


def _final_bin(attrs: dict, store: str, dtype: str, path: str) -> int:
    """t − window start of a window's last frame when only those are kept (store="final"), else 0."""
    if store not in STORE_MODES or dtype not in FLOW_DTYPES:
        raise EvaedgeError(f"{path}: store must be one of {STORE_MODES} and dtype one of "
                           f"{FLOW_DTYPES}, got {store!r}, {dtype!r}")
    if store == "all":
        return 0
    return (int(attrs["bins_per_window"]) - 1) * int(attrs["tau_us"])


def open_flow_writer(path, height: int, width: int, attrs: dict, store: str = "all",
                     dtype: str = "float32", threaded: bool = True):
    """The writer for `path`'s kind: a ROS 2 bag for `.mcap` (flowbag.FlowBagWriter, float32, every
    frame unless store="final"), else a flows.h5 FlowWriter."""
    if os.fspath(path).lower().endswith(".mcap"):
        return FlowBagWriter(path, height, width, attrs, final_bin=_final_bin(attrs, store, "float32",
                                                                             os.fspath(path)))
    return FlowWriter(path, height, width, attrs, store=store, dtype=dtype, threaded=threaded)


def write_flow_file(path, flow, t_us, window_start_us, attrs: dict, valid=None) -> None:
    """Write a whole flows file at once (atomically)."""
    flow = np.asarray(flow, np.float32)
    with FlowWriter(path, flow.shape[2], flow.shape[3], attrs, with_valid=valid is not None) as w:
        for k in range(flow.shape[0]):
            w.append(flow[k], int(t_us[k]), int(window_start_us[k]),
                     None if valid is None else valid[k])


def read_flow_file(path) -> FlowFile:
    """Read a flows/flow_gt file, with one clear error for a missing or malformed one."""
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise EvaedgeError(f"{path}: no such file")
    try:
        with h5py.File(path, "r") as f:
            missing = [k for k in ("flow", "t_us", "window_start_us") if k not in f]
            if missing:
                raise EvaedgeError(f"{path}: not a flows file (missing {', '.join(missing)})")
            _check_layout(path, f)
            valid = f["valid"][()] if "valid" in f else None
            result = FlowFile(f["flow"][()], f["t_us"][()].astype(np.int64),
                              f["window_start_us"][()].astype(np.int64), valid, dict(f.attrs))
    except H5_ERRORS as exc:
        raise EvaedgeError(f"{path}: cannot read as HDF5 ({exc})") from None
    _check_tau(path, result.attrs)
    return result


class FlowFrames:
    """A flows file opened for reading frame by frame (memory: one frame, not the whole file):
    t_us, window_start_us, attrs and bin_index as FlowFile's, `frame(k)` float32 [2, H, W].
    A context manager; `open_flow_frames(path)` opens it with read_flow_file's checks."""

    def __init__(self, path: str, f):
        self.path, self._file, self._flow = path, f, f["flow"]
        self.t_us = f["t_us"][()].astype(np.int64)
        self.window_start_us = f["window_start_us"][()].astype(np.int64)
        self.attrs = dict(f.attrs)
        self.size = tuple(self._flow.shape[-2:])

    bin_index = FlowFile.bin_index

    def __len__(self) -> int:
        return len(self.t_us)

    def frame(self, k: int) -> np.ndarray:
        try:
            return np.asarray(self._flow[int(k)], np.float32)
        except H5_ERRORS as exc:
            raise EvaedgeError(f"{self.path}: cannot read flow frame {k} ({exc})") from None

    def close(self) -> None:
        self._file.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def open_flow_frames(path) -> FlowFrames:
    """A flows file for reading one frame at a time, with read_flow_file's checks and errors."""
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise EvaedgeError(f"{path}: no such file")
    try:
        f = h5py.File(path, "r")
    except H5_ERRORS as exc:
        raise EvaedgeError(f"{path}: cannot read as HDF5 ({exc})") from None
    try:
        missing = [k for k in ("flow", "t_us", "window_start_us") if k not in f]
        if missing:
            raise EvaedgeError(f"{path}: not a flows file (missing {', '.join(missing)})")
        _check_layout(path, f)
        frames = FlowFrames(path, f)
        _check_tau(path, frames.attrs)
    except H5_ERRORS as exc:
        f.close()
        raise EvaedgeError(f"{path}: cannot read as HDF5 ({exc})") from None
    except BaseException:
        f.close()
        raise
    return frames


def _check_tau(path: str, attrs: dict) -> None:
    tau = attrs.get("tau_us")
    if tau is None:
        raise EvaedgeError(f"{path}: flows file has no tau_us attribute")
    if not isinstance(tau, (int, np.integer)) or tau <= 0:
        raise EvaedgeError(f"{path}: tau_us attribute {tau!r} is not a positive integer")


def _check_layout(path: str, f) -> None:
    """flow float [K,2,H,W], t_us and window_start_us integer [K], valid [K,H,W] (if present)."""
    names = ("flow", "t_us", "window_start_us") + (("valid",) if "valid" in f else ())
    d = {}
    for name in names:
        d[name] = f[name]
        if not isinstance(d[name], h5py.Dataset):
            raise EvaedgeError(f"{path}: {name} is not a dataset")
    flow = d["flow"]
    if flow.ndim != 4 or flow.shape[1] != 2 or flow.dtype.kind != "f":
        raise EvaedgeError(f"{path}: flow is {flow.dtype} {list(flow.shape)}, expected float [K,2,H,W]")
    k = flow.shape[0]
    for name in ("t_us", "window_start_us"):
        if d[name].shape != (k,) or d[name].dtype.kind not in "iu":
            raise EvaedgeError(f"{path}: {name} is {d[name].dtype} {list(d[name].shape)}, expected "
                               f"integers [{k}] (one per flow frame)")
    if "valid" in d and (d["valid"].shape != (k, *flow.shape[2:]) or d["valid"].dtype.kind not in "bui"):
        raise EvaedgeError(f"{path}: valid is {d['valid'].dtype} {list(d['valid'].shape)}, expected "
                           f"bool [{k},{flow.shape[2]},{flow.shape[3]}]")
