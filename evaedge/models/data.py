"""Labelled training data as an index: every window listed once (where its events and ground truth
live), its bins and flows read and built only when a sample asks for them (models/stream.py).

Sources, chosen per path:
- a synth recording directory (`events.h5` + `flow_gt.h5` from `evaedge synth`): time-dense GT,
  a flow for every bin of every window;
- a DSEC-layout sequence directory: `events.h5` (or `events/left/events.h5`, with an optional
  `rectify_map.h5`), flow PNGs (`flow/forward/*.png` or `optical_flow_forward_event/*.png`) and
  their timestamps file (`forward_timestamps.txt`): GT for the final bin only;
- a DSEC root as published (`train_events/<seq>/events/left/{events,rectify_map}.h5` beside
  `train_optical_flow/<seq>/flow/forward/*.png` + `forward_timestamps.txt`): every sequence of it.

Files are opened lazily, once per process (a DataLoader worker opens its own handles), at most
16 at a time, so memory holds the index and one window at a time, whatever the data's length. A window read for a crop
reads only the crop of its flows; its bins are built over the whole sensor and then cropped, since
per-bin normalisation ("bin") depends on the whole frame, except without normalisation, where only
the crop's events are binned.
"""

from __future__ import annotations

import glob
import itertools
import os
from collections import OrderedDict
from dataclasses import dataclass, field

import hdf5plugin  # noqa: F401  (flow_gt.h5 and DSEC files use its filters)
import h5py
import numpy as np

from evaedge.errors import EvaedgeError
from evaedge.events.dsec import DsecReader
from evaedge.events.rectify import Rectifier
from evaedge.io.dsecflow import png_size, read_dsec_flow_png, read_flow_timestamps
from evaedge.uvg import UVGStream, unified_voxel_grid

Box = tuple[int, int, int, int]  # y0, x0, height, width


@dataclass(frozen=True)
class Timing:
    """How windows are binned: N bins of τ, normalised as the model expects."""

    bins: int
    tau_us: int
    normalize: str = "bin"


class _OpenFiles:
    """The files this process has open, the least recently used closed beyond `limit`: each open
    HDF5 file keeps chunk caches, so memory would otherwise grow with the number of recordings.
    After a fork (a DataLoader worker) the parent's handles are left alone and reopened."""

    def __init__(self, limit: int = 16):
        self.limit, self.pid, self.handles = limit, None, OrderedDict()

    def get(self, key, opener):
        if self.pid != os.getpid():
            self.pid, self.handles = os.getpid(), OrderedDict()
        if key in self.handles:
            self.handles.move_to_end(key)
            return self.handles[key]
        handle = self.handles[key] = opener()
        while len(self.handles) > self.limit:
            _, old = self.handles.popitem(last=False)
            if hasattr(old, "close"):
                old.close()
        return handle


_OPEN = _OpenFiles()
_TOKENS = itertools.count()


class _Source:
    """One recording or sequence: its windows' start times, its files opened when read."""

    name: str
    starts: list[int]
    size: tuple[int, int]

    def _handle(self, kind: str, opener):
        if not hasattr(self, "_token"):  # one per source object: a re-indexed file is read afresh
            self._token = next(_TOKENS)
        return _OPEN.get((self._token, kind), opener)

    def read(self, k: int, box: Box, timing: Timing):
        raise NotImplementedError

    def _bins(self, events_path, t0, box, timing, rectifier=None) -> np.ndarray:
        """UVG bins [N,h,w] float32 of the window starting at t0 (absolute µs), cropped to box."""
        src = self._handle("events", lambda: DsecReader(events_path, validate=False))
        n, tau = timing.bins, timing.tau_us
        ev = src.read(t0 - tau, t0 + n * tau)  # the supports (t_j − τ, t_j + τ) of every bin
        x, y, t, p = ev.x, ev.y, ev.t_us, ev.p
        height, width = self.size
        y0, x0, h, w = box
        if rectifier is not None:
            x, y, t, p = _rectify(rectifier, x, y, t, p, width, height)
            grid = unified_voxel_grid(x, y, t, p, t0_us=t0, tau_us=tau, bins=n, height=height,
                                      width=width, normalize=timing.normalize)
        elif timing.normalize == "none":  # no frame-wide statistics: bin only the crop's events
            inside = (x >= x0) & (x < x0 + w) & (y >= y0) & (y < y0 + h)
            return _window_bins(x[inside] - x0, y[inside] - y0, t[inside], p[inside], t0, timing, h, w)
        else:
            grid = _window_bins(x, y, t, p, t0, timing, height, width)
        return np.ascontiguousarray(grid[:, y0:y0 + h, x0:x0 + w])


# --- synth ------------------------------------------------------------------------------------

class SynthRecording(_Source):
    """`evaedge synth` output: windows with ground truth at every bin of `gt_bins`."""

    def __init__(self, path: str, timing: Timing, gt_bins: tuple[int, ...]):
        self.name, self.events = path, os.path.join(path, "events.h5")
        self.gt_path = os.path.join(path, "flow_gt.h5")
        with h5py.File(self.gt_path, "r") as gt:
            self._check(gt, timing)
            t_us, ws = gt["t_us"][:], gt["window_start_us"][:]
            frame = {(int(w), int(t)): k for k, (w, t) in enumerate(zip(ws, t_us))}
            tau = timing.tau_us
            self.starts = [int(w) for w in np.unique(ws)
                           if all((int(w), int(w) + j * tau) in frame for j in gt_bins)]
            if not self.starts:
                raise EvaedgeError(f"{self.gt_path}: no window with ground truth at all bins {list(gt_bins)}")
            self.frames = np.array([[frame[(w, w + j * tau)] for j in gt_bins] for w in self.starts])
            self.size = tuple(int(s) for s in gt["flow"].shape[-2:])
            self.has_valid = "valid" in gt

    def _check(self, gt, timing: Timing) -> None:
        for key in ("flow", "t_us", "window_start_us"):
            if key not in gt:
                raise EvaedgeError(f"{self.gt_path}: missing dataset '{key}'")
        if int(gt.attrs.get("tau_us", -1)) != timing.tau_us:
            raise EvaedgeError(f"{self.gt_path}: ground truth has tau_us={gt.attrs.get('tau_us')}, "
                               f"training asks for {timing.tau_us}")
        if int(gt.attrs.get("bins_per_window", 0)) < timing.bins:
            raise EvaedgeError(f"{self.gt_path}: ground-truth windows have "
                               f"{gt.attrs.get('bins_per_window')} bins, training needs {timing.bins}")

    def read(self, k: int, box: Box, timing: Timing):
        # no chunk cache: a sample reads each chunk once (frames are whole chunks)
        gt = self._handle("gt", lambda: h5py.File(self.gt_path, "r", rdcc_nbytes=0))
        y0, x0, h, w = box
        frames = self.frames[k]
        flows = _frames(gt["flow"], frames, (slice(None), slice(y0, y0 + h), slice(x0, x0 + w)))
        if self.has_valid:
            valid = _frames(gt["valid"], frames, (slice(y0, y0 + h), slice(x0, x0 + w))).astype(bool)
        else:
            valid = np.ones((len(frames), h, w), bool)
        return self._bins(self.events, self.starts[k], box, timing), flows.astype(np.float32), valid


def _frames(dataset, frames: np.ndarray, box: tuple) -> np.ndarray:
    """dataset[frames][box]: one read for consecutive frames (h5py's per-call cost is a
    millisecond or more), else frame by frame."""
    if np.all(np.diff(frames) == 1):
        return dataset[(slice(int(frames[0]), int(frames[-1]) + 1),) + box]
    return np.stack([dataset[(int(f),) + box] for f in frames])


# --- DSEC layout --------------------------------------------------------------------------------

class DsecSequence(_Source):
    """A DSEC sequence: events (+ rectify map), one flow PNG per timestamps row (final bin only)."""

    def __init__(self, name: str, events: str, rectify_map: str | None, pngs: list[str], stamps_path: str,
                 timing: Timing):
        self.name, self.events, self.rectify_map, self.pngs = name, events, rectify_map, pngs
        stamps = read_flow_timestamps(stamps_path)
        if len(stamps) != len(pngs):
            raise EvaedgeError(f"{stamps_path}: {len(stamps)} rows but {len(pngs)} flow PNGs")
        spans = stamps[:, 1] - stamps[:, 0]
        window = (timing.bins - 1) * timing.tau_us
        if np.any(spans != window):
            raise EvaedgeError(f"{stamps_path}: flow intervals of {sorted(set(spans.tolist()))} µs do not "
                               f"equal (bins − 1)·τ = {window} µs; pick --bins/--tau to match")
        self.starts = [int(t) for t in stamps[:, 0]]
        self.size = self._checked_size()

    def _checked_size(self) -> tuple[int, int]:
        """The sensor size, which every flow PNG (header only) and the rectify map must share."""
        size = png_size(self.pngs[0])
        for path in self.pngs:
            if png_size(path) != size:
                raise EvaedgeError(f"{path}: flow PNG is {png_size(path)[1]}x{png_size(path)[0]}, the "
                                   f"sequence's first ({self.pngs[0]}) is {size[1]}x{size[0]}")
        with DsecReader(self.events, validate=False) as src:
            if src.height > size[0] or src.width > size[1]:
                raise EvaedgeError(f"{self.events}: events of a {src.width}x{src.height} sensor, but its "
                                   f"flow PNGs are {size[1]}x{size[0]}")
        if self.rectify_map is not None:
            shape = Rectifier(self.rectify_map)
            if (shape.height, shape.width) != size:
                raise EvaedgeError(f"{self.rectify_map}: rectify map is {shape.width}x{shape.height}, "
                                   f"the flow PNGs {size[1]}x{size[0]}")
        return size

    def read(self, k: int, box: Box, timing: Timing):
        flow, valid = read_dsec_flow_png(self.pngs[k])
        if flow.shape[-2:] != self.size:
            raise EvaedgeError(f"{self.pngs[k]}: flow PNG is {flow.shape[2]}x{flow.shape[1]}, "
                               f"expected {self.size[1]}x{self.size[0]}")
        y0, x0, h, w = box
        rectifier = (self._handle("rectify", lambda: Rectifier(self.rectify_map))
                     if self.rectify_map else None)
        bins = self._bins(self.events, self.starts[k], box, timing, rectifier)
        return (bins, flow[None, :, y0:y0 + h, x0:x0 + w].copy(), valid[None, y0:y0 + h, x0:x0 + w].copy())


def _first(path, patterns):
    for pattern in patterns:
        hits = sorted(glob.glob(os.path.join(path, pattern)))
        if hits:
            return hits
    return None


def _dsec_sequence_files(path):
    """(events, rectify_map or None, pngs, timestamps) of a DSEC-layout sequence dir, else None."""
    events = _first(path, ["events.h5", "events/left/events.h5"])
    pngs = _first(path, ["flow/forward/*.png", "optical_flow_forward_event/*.png", "flow/*.png"])
    stamps = _first(path, ["flow/forward_timestamps.txt", "forward_timestamps.txt",
                           "*timestamps*.txt"])
    if not (events and pngs and stamps):
        return None
    rect = _first(path, ["rectify_map.h5", "events/left/rectify_map.h5"])
    return events[0], rect[0] if rect else None, pngs, stamps[0]


def is_dsec_root(path) -> bool:
    return os.path.isdir(os.path.join(path, "train_events")) or os.path.isdir(
        os.path.join(path, "train_optical_flow"))


def _dsec_root_sequences(root: str, timing: Timing) -> list[DsecSequence]:
    """Every sequence of a published DSEC tree that has flow; a missing part names its path."""
    flows_dir, events_dir = os.path.join(root, "train_optical_flow"), os.path.join(root, "train_events")
    for part in (flows_dir, events_dir):
        if not os.path.isdir(part):
            raise EvaedgeError(f"{part}: missing; a DSEC root holds train_events/ and train_optical_flow/")
    names = sorted(d for d in os.listdir(flows_dir) if os.path.isdir(os.path.join(flows_dir, d)))
    if not names:
        raise EvaedgeError(f"{flows_dir}: no sequence folders")
    sequences = []
    for name in names:
        events = os.path.join(events_dir, name, "events", "left", "events.h5")
        rect = os.path.join(events_dir, name, "events", "left", "rectify_map.h5")
        stamps = os.path.join(flows_dir, name, "flow", "forward_timestamps.txt")
        pngs = sorted(glob.glob(os.path.join(flows_dir, name, "flow", "forward", "*.png")))
        for need in (events, rect, stamps):
            if not os.path.isfile(need):
                raise EvaedgeError(f"{need}: missing (sequence {name} of the DSEC tree {root})")
        if not pngs:
            raise EvaedgeError(f"{os.path.join(flows_dir, name, 'flow', 'forward')}: no flow PNGs "
                               f"(sequence {name} of the DSEC tree {root})")
        sequences.append(DsecSequence(name, events, rect, pngs, stamps, timing))
    return sequences


# --- the index ------------------------------------------------------------------------------------

@dataclass
class WindowIndex:
    """Windows (source, k) of labelled sources, all of one sensor size; ground truth at gt_bins."""

    timing: Timing
    gt_bins: tuple[int, ...]
    sources: list[_Source] = field(default_factory=list)
    windows: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), np.int64))  # (source, k)

    def __len__(self) -> int:
        return len(self.windows)

    @property
    def size(self) -> tuple[int, int]:
        return self.sources[0].size

    def read(self, i: int, box: Box | None = None):
        """Window i: bins [N,h,w] f32, flows [G,2,h,w] f32, valid [G,h,w] bool (box: a crop)."""
        s, k = self.windows[i]
        return self.sources[s].read(int(k), box or (0, 0, *self.size), self.timing)

    def name(self, i: int) -> str:
        s, k = self.windows[i]
        return f"{self.sources[s].name}@{self.sources[s].starts[k]}"

    def subset(self, rows) -> "WindowIndex":
        return WindowIndex(self.timing, self.gt_bins, self.sources, self.windows[np.asarray(rows, np.int64)])

    def split(self, share: float, seed: int = 0) -> tuple["WindowIndex", "WindowIndex"]:
        """(train, validation): a random share of the windows (fixed seed) and the rest, as the
        paper splits DSEC's training set 4:1."""
        order = np.random.default_rng(seed).permutation(len(self))
        cut = int(round(share * len(self)))
        if cut in (0, len(self)):
            raise EvaedgeError(f"--dsec-split {share:g} of {len(self)} windows leaves one side empty")
        return self.subset(np.sort(order[:cut])), self.subset(np.sort(order[cut:]))


def index_windows(paths, *, bins: int, tau_us: int, normalize: str = "bin",
                  dense: bool = False) -> WindowIndex:
    """The windows of all paths (nothing binned yet). dense: GT for every bin 1..N-1 (synth only)."""
    timing = Timing(bins, tau_us, normalize)
    gt_bins = tuple(range(1, bins)) if dense else (bins - 1,)
    sources: list[_Source] = []
    for path in map(os.fspath, paths):
        sources += _sources_of(path, timing, gt_bins, dense)
    if not sources:
        raise EvaedgeError("no training data given")
    sizes = {s.size for s in sources}
    if len(sizes) > 1:
        raise EvaedgeError(f"training data mixes sensor sizes {sorted(sizes)}; convert them to one")
    windows = np.array([(s, k) for s, src in enumerate(sources) for k in range(len(src.starts))], np.int64)
    return WindowIndex(timing, gt_bins, sources, windows.reshape(-1, 2))


def _sources_of(path: str, timing: Timing, gt_bins, dense: bool) -> list[_Source]:
    if os.path.isfile(os.path.join(path, "flow_gt.h5")):
        return [SynthRecording(path, timing, gt_bins)]
    dsec = is_dsec_root(path) or _dsec_sequence_files(path) is not None
    if dsec and dense:
        raise EvaedgeError(f"{path}: DSEC ground truth has the final flow only; "
                           "--all-bins-loss needs time-dense (synth) data")
    if is_dsec_root(path):
        return list(_dsec_root_sequences(path, timing))
    files = _dsec_sequence_files(path)
    if files is not None:
        return [DsecSequence(path, *files, timing)]
    raise EvaedgeError(f"{path}: neither a synth recording (events.h5 + flow_gt.h5), a "
                       "DSEC-layout sequence (events.h5 + flow PNGs + timestamps) nor a DSEC root "
                       "(train_events/ + train_optical_flow/)")


def _window_bins(x, y, t, p, t0: int, timing: Timing, height: int, width: int) -> np.ndarray:
    """The N bins of a window of integer-pixel events (sorted by time) from the streaming UVG
    builder: the same bins as unified_voxel_grid, about twice as fast here (docs/benchmarks.md)."""
    n, tau = timing.bins, timing.tau_us
    stream = UVGStream(t0, tau, height, width, normalize=timing.normalize)
    ready = stream.push(x, y, t, p) + stream.advance_to(t0 + n * tau)
    if len(ready) < n:  # no events at all: nothing was pushed to start the bins
        return unified_voxel_grid(x, y, t, p, t0_us=t0, tau_us=tau, bins=n, height=height, width=width,
                                  normalize=timing.normalize)
    return np.stack([b for _, b in ready[:n]])


def _rectify(rectifier: Rectifier, x, y, t, p, width, height):
    """Distorted pixel -> rectified float coordinates; events that leave the image are dropped."""
    xr, yr = rectifier.rectify_events(x, y)
    keep = (xr >= 0) & (xr <= width - 1) & (yr >= 0) & (yr <= height - 1)
    return xr[keep], yr[keep], t[keep], p[keep]
