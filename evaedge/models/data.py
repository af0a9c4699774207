"""Training data: windows of N UVG bins with their ground-truth flow, precomputed into memory.

Two sources, chosen per path:
- a synth recording directory (`events.h5` + `flow_gt.h5` from `evaedge synth`): time-dense GT,
  a flow for every bin of every window;
- a DSEC-layout sequence directory: `events.h5` (or `events/left/events.h5`, with an optional
  `rectify_map.h5`), flow PNGs (`flow/forward/*.png` or `optical_flow_forward_event/*.png`) and
  their timestamps file (`forward_timestamps.txt`): GT for the final bin only.
UVG bins are built once per window (the training loop is then compute-bound). Bins and flows are
kept as float16 to halve memory; valid masks as bool.
"""

from __future__ import annotations

import glob
import os
from dataclasses import dataclass, field

import hdf5plugin  # noqa: F401  (flow_gt.h5 and DSEC files use its filters)
import h5py
import numpy as np

from evaedge.errors import EvaedgeError
from evaedge.events import open_events
from evaedge.events.rectify import Rectifier
from evaedge.models.pngflow import read_dsec_flow_png, read_flow_timestamps
from evaedge.uvg import unified_voxel_grid


@dataclass
class WindowSet:
    """K windows: bins [K,N,H,W] f16; flows [K,G,2,H,W] f16 and valid [K,G,H,W] at bins gt_bins."""

    bins: np.ndarray
    flows: np.ndarray
    valid: np.ndarray
    gt_bins: tuple[int, ...]
    sources: list[str] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.bins)

    @property
    def size(self) -> tuple[int, int]:
        return self.bins.shape[-2], self.bins.shape[-1]


def load_windows(paths, *, bins: int, tau_us: int, normalize: str = "bin", dense: bool = False,
                 progress=None) -> WindowSet:
    """All windows of all paths. dense: keep GT for every bin 1..N-1 (synth only)."""
    gt_bins = tuple(range(1, bins)) if dense else (bins - 1,)
    parts = []
    for path in paths:
        path = os.fspath(path)
        if os.path.isfile(os.path.join(path, "flow_gt.h5")):
            parts.append(_synth_windows(path, bins, tau_us, normalize, gt_bins, progress))
        elif _dsec_files(path) is not None:
            if dense:
                raise EvaedgeError(f"{path}: DSEC ground truth has the final flow only; "
                                   "--all-bins-loss needs time-dense (synth) data")
            parts.append(_dsec_windows(path, bins, tau_us, normalize, progress))
        else:
            raise EvaedgeError(f"{path}: neither a synth recording (events.h5 + flow_gt.h5) nor a "
                               "DSEC-layout sequence (events.h5 + flow PNGs + timestamps)")
    if not parts:
        raise EvaedgeError("no training data given")
    sizes = {p.size for p in parts}
    if len(sizes) > 1:
        raise EvaedgeError(f"training data mixes sensor sizes {sorted(sizes)}; convert them to one")
    return _concatenate(parts, gt_bins)


def _concatenate(parts: list[WindowSet], gt_bins) -> WindowSet:
    """One window set from `parts`, emptying the list: each part is freed once copied, so memory
    peaks at the whole set plus one recording's (np.concatenate would hold both whole sets)."""
    total = sum(len(p) for p in parts)

    def empty(array):
        return np.empty((total,) + array.shape[1:], array.dtype)

    first = parts[0]
    out = WindowSet(empty(first.bins), empty(first.flows), empty(first.valid), gt_bins,
                    [s for p in parts for s in p.sources])
    at = 0
    while parts:
        part = parts.pop(0)
        k = len(part)
        out.bins[at:at + k], out.flows[at:at + k], out.valid[at:at + k] = part.bins, part.flows, part.valid
        at += k
    return out


# --- synth ------------------------------------------------------------------------------------

def _synth_windows(path, n, tau_us, normalize, gt_bins, progress) -> WindowSet:
    gt_path = os.path.join(path, "flow_gt.h5")
    with h5py.File(gt_path, "r") as gt:
        for key in ("flow", "t_us", "window_start_us"):
            if key not in gt:
                raise EvaedgeError(f"{gt_path}: missing dataset '{key}'")
        if int(gt.attrs.get("tau_us", -1)) != tau_us:
            raise EvaedgeError(f"{gt_path}: ground truth has tau_us={gt.attrs.get('tau_us')}, "
                               f"training asks for {tau_us}")
        if int(gt.attrs.get("bins_per_window", 0)) < n:
            raise EvaedgeError(f"{gt_path}: ground-truth windows have "
                               f"{gt.attrs.get('bins_per_window')} bins, training needs {n}")
        t_us, ws = gt["t_us"][:], gt["window_start_us"][:]
        frame = {(int(w), int(t)): k for k, (w, t) in enumerate(zip(ws, t_us))}
        starts = [int(w) for w in np.unique(ws)
                  if all((int(w), int(w) + j * tau_us) in frame for j in gt_bins)]
        if not starts:
            raise EvaedgeError(f"{gt_path}: no window with ground truth at all bins {list(gt_bins)}")
        idx = np.array([[frame[(w, w + j * tau_us)] for j in gt_bins] for w in starts])
        flows, valid = _gt_frames(gt, idx)
    bins = _uvg_windows(os.path.join(path, "events.h5"), starts, n, tau_us, normalize, None,
                        progress, label=os.path.basename(path.rstrip("/")))
    return WindowSet(bins, flows, valid, gt_bins, [f"{path}@{w}" for w in starts])


def _gt_frames(gt, idx):
    """Flows [K,G,2,H,W] f16 and valid [K,G,H,W] for a [K,G] index table, read frame by frame."""
    _, _, h, w = gt["flow"].shape
    flows = np.empty(idx.shape + (2, h, w), np.float16)
    valid = np.ones(idx.shape + (h, w), bool)
    for k, g in np.ndindex(idx.shape):
        flows[k, g] = gt["flow"][idx[k, g]]
        if "valid" in gt:
            valid[k, g] = gt["valid"][idx[k, g]]
    return flows, valid


# --- DSEC layout --------------------------------------------------------------------------------

def _first(path, patterns):
    for pattern in patterns:
        hits = sorted(glob.glob(os.path.join(path, pattern)))
        if hits:
            return hits
    return None


def _dsec_files(path):
    """(events, rectify_map or None, pngs, timestamps) of a DSEC-layout sequence, else None."""
    events = _first(path, ["events.h5", "events/left/events.h5"])
    pngs = _first(path, ["flow/forward/*.png", "optical_flow_forward_event/*.png", "flow/*.png"])
    stamps = _first(path, ["flow/forward_timestamps.txt", "forward_timestamps.txt",
                           "*timestamps*.txt"])
    if not (events and pngs and stamps):
        return None
    rect = _first(path, ["rectify_map.h5", "events/left/rectify_map.h5"])
    return events[0], rect[0] if rect else None, pngs, stamps[0]


def _dsec_windows(path, n, tau_us, normalize, progress) -> WindowSet:
    events, rect, pngs, stamps_path = _dsec_files(path)
    stamps = read_flow_timestamps(stamps_path)
    if len(stamps) != len(pngs):
        raise EvaedgeError(f"{stamps_path}: {len(stamps)} rows but {len(pngs)} flow PNGs")
    spans = stamps[:, 1] - stamps[:, 0]
    if np.any(spans != (n - 1) * tau_us):
        raise EvaedgeError(f"{stamps_path}: flow intervals of {sorted(set(spans.tolist()))} µs do not "
                           f"equal (bins − 1)·τ = {(n - 1) * tau_us} µs; pick --bins/--tau to match")
    gts = [read_dsec_flow_png(p) for p in pngs]
    flows = np.stack([f for f, _ in gts])[:, None].astype(np.float16)
    valid = np.stack([v for _, v in gts])[:, None]
    rectifier = Rectifier(rect) if rect else None
    starts = [int(t) for t in stamps[:, 0]]
    bins = _uvg_windows(events, starts, n, tau_us, normalize, rectifier, progress,
                        label=os.path.basename(path.rstrip("/")), size=flows.shape[-2:])
    return WindowSet(bins, flows, valid, (n - 1,), [f"{p}" for p in pngs])


# --- UVG ------------------------------------------------------------------------------------------

def _uvg_windows(events_path, starts, n, tau_us, normalize, rectifier, progress, label, size=None):
    """UVG bins [K,N,H,W] f16 for windows starting at `starts` (absolute µs)."""
    with open_events(events_path) as src:
        height, width = size if size is not None else (src.height, src.width)
        out = np.empty((len(starts), n, height, width), np.float16)
        for k, t0 in enumerate(starts):
            ev = src.read(t0 - tau_us, t0 + n * tau_us)  # supports (t_j − τ, t_j + τ) of every bin
            x, y = ev.x, ev.y
            t, p = ev.t_us, ev.p
            if rectifier is not None:
                x, y, t, p = _rectify(rectifier, x, y, t, p, width, height)
            out[k] = unified_voxel_grid(x, y, t, p, t0_us=t0, tau_us=tau_us, bins=n, height=height,
                                        width=width, normalize=normalize)
            if progress is not None:
                progress(label, k + 1, len(starts))
    return out


def _rectify(rectifier: Rectifier, x, y, t, p, width, height):
    """Distorted pixel -> rectified float coordinates; events that leave the image are dropped."""
    xr, yr = rectifier.rectify_events(x, y)
    keep = (xr >= 0) & (xr <= width - 1) & (yr >= 0) & (yr <= height - 1)
    return xr[keep], yr[keep], t[keep], p[keep]
