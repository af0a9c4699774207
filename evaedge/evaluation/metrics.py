"""Optical-flow metrics (numpy only): EPE, AE, nPE against ground truth; IWE, FWL and RFWL without.

Flow is float32 [2, H, W] (or [K, 2, H, W]) in pixels, channel 0 along x (width). `valid` is a bool
mask [H, W] (or [K, H, W]); None means every pixel. Ground-truth metrics are pixel-weighted means
over the valid pixels, computed in float64:

- EPE: mean ‖flow − gt‖₂.
- AE: mean angle in degrees between the 3-D vectors (u, v, 1) and (u_gt, v_gt, 1), as E-RAFT/DSEC.
- nPE (1PE, 3PE, 5PE): percent of valid pixels with EPE > n px.

Unsupervised, from events alone (paper Sec. 3.4): events with t0 <= t <= t1 are moved to t0 by
x' = x − (t − t0)/(t1 − t0)·flow(x), the flow (displacement t0 → t1) sampled at the event's integer
pixel (float coordinates: the nearest pixel), and splatted bilinearly (vote="nearest": counted whole
at the nearest pixel) into a count image (polarity ignored). A vote counts where it lands inside
the image: an event warped a little past the edge still counts in the edge pixel it rounds to
(bilinear: in the corners it touches inside), so a hot pixel on the sensor's border is not lost
from the warped image under a tiny flow; votes that leave the image are dropped. FWL =
var(IWE(flow)) / var(IWE(0)); RFWL divides each image by its sum first, so events lost at the
border do not lower it. Both equal 1 for zero flow; a flow that sharpens the image gives > 1.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from evaedge.errors import EvaedgeError

NPE_THRESHOLDS = (1, 3, 5)
METRIC_NAMES = ("EPE", "AE") + tuple(f"{n}PE" for n in NPE_THRESHOLDS)


# -- against ground truth ------------------------------------------------------------------------

def _valid_mask(gt: np.ndarray, valid: np.ndarray | None) -> np.ndarray:
    """Pixels to score: the given mask (or all) and a finite ground truth."""
    finite = np.isfinite(gt).all(axis=-3)
    return finite if valid is None else finite & np.asarray(valid, bool)


def _endpoint_errors(flow, gt, valid) -> tuple[np.ndarray, np.ndarray]:
    """(EPE, AE in degrees) at the valid pixels, float64, flattened."""
    flow, gt = np.asarray(flow, np.float64), np.asarray(gt, np.float64)
    if flow.shape != gt.shape or flow.ndim < 3 or flow.shape[-3] != 2:
        raise ValueError(f"flow {flow.shape} and ground truth {gt.shape} must both be [..., 2, H, W]")
    mask = _valid_mask(gt, valid)
    u, v = flow[..., 0, :, :][mask], flow[..., 1, :, :][mask]
    ug, vg = gt[..., 0, :, :][mask], gt[..., 1, :, :][mask]
    err = np.hypot(u - ug, v - vg)
    cos = (u * ug + v * vg + 1.0) / np.sqrt((u * u + v * v + 1.0) * (ug * ug + vg * vg + 1.0))
    return err, np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def _mean(a: np.ndarray) -> float:
    return float(a.mean()) if a.size else float("nan")


def epe(flow, gt, valid=None) -> float:
    """Mean end-point error (px) over the valid pixels."""
    return _mean(_endpoint_errors(flow, gt, valid)[0])


def angular_error(flow, gt, valid=None) -> float:
    """Mean angle (degrees) between (u, v, 1) and (u_gt, v_gt, 1) over the valid pixels."""
    return _mean(_endpoint_errors(flow, gt, valid)[1])


def npe(flow, gt, valid=None, n: float = 3) -> float:
    """Percent of valid pixels whose end-point error exceeds n px."""
    err = _endpoint_errors(flow, gt, valid)[0]
    return 100.0 * _mean(err > n) if err.size else float("nan")


def error_sums(flow, gt, valid=None) -> dict:
    """Additive tallies (pixels, ΣEPE, ΣAE, counts over n px), so frames can be pooled."""
    err, ang = _endpoint_errors(flow, gt, valid)
    sums = {"pixels": int(err.size), "EPE": float(err.sum()), "AE": float(ang.sum())}
    sums.update({f"{n}PE": int(np.count_nonzero(err > n)) for n in NPE_THRESHOLDS})
    return sums


def metrics_from_sums(sums: dict) -> dict:
    """EPE, AE, 1PE, 3PE, 5PE (and the pixel count) from pooled tallies."""
    n = sums["pixels"]
    if n == 0:
        return {"pixels": 0, **{k: float("nan") for k in METRIC_NAMES}}
    out = {"pixels": n, "EPE": sums["EPE"] / n, "AE": sums["AE"] / n}
    out.update({f"{k}PE": 100.0 * sums[f"{k}PE"] / n for k in NPE_THRESHOLDS})
    return out


def flow_metrics(flow, gt, valid=None) -> dict:
    """dict(EPE, AE, 1PE, 3PE, 5PE, pixels) over the valid pixels."""
    return metrics_from_sums(error_sums(flow, gt, valid))


# -- from events: IWE, FWL, RFWL -----------------------------------------------------------------

def _event_pixels(x, y, height: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    """Integer pixel of each event (float coordinates: nearest), clipped to the image."""
    xi, yi = np.asarray(x), np.asarray(y)
    if not np.issubdtype(xi.dtype, np.integer):
        xi, yi = np.rint(xi), np.rint(yi)
    return (np.clip(xi, 0, width - 1).astype(np.int64), np.clip(yi, 0, height - 1).astype(np.int64))


@dataclass(frozen=True)
class WindowEvents:
    """The events of [t0, t1] as iwe warps them: float coordinates x, y, the pixel xi, yi their
    flow is read at, and alpha = (t − t0) / (t1 − t0), the share of the flow each one moves back."""

    x: np.ndarray
    y: np.ndarray
    xi: np.ndarray
    yi: np.ndarray
    alpha: np.ndarray

    def __len__(self) -> int:
        return len(self.x)

    def warped(self, flow) -> tuple[np.ndarray, np.ndarray]:
        """Positions at t0 along `flow` [2, H, W] (displacement t0 -> t1), read at each event's pixel."""
        u = np.asarray(flow[0][self.yi, self.xi], np.float64)
        v = np.asarray(flow[1][self.yi, self.xi], np.float64)
        return self.x - self.alpha * u, self.y - self.alpha * v


def window_events(x, y, t_us, *, t0_us: int, t1_us: int, height: int, width: int) -> WindowEvents:
    """The events with t0 <= t <= t1, ready to warp (WindowEvents)."""
    if t1_us <= t0_us:
        raise ValueError(f"t1_us ({t1_us}) must be after t0_us ({t0_us})")
    t = np.asarray(t_us, np.int64)
    keep = (t >= t0_us) & (t <= t1_us)
    xs, ys, t = np.asarray(x)[keep], np.asarray(y)[keep], t[keep]
    xi, yi = _event_pixels(xs, ys, height, width)
    alpha = (t - t0_us) / float(t1_us - t0_us)
    return WindowEvents(xs.astype(np.float64), ys.astype(np.float64), xi, yi, alpha)


VOTES = ("bilinear", "nearest")


def axis_votes(v: np.ndarray, size: int, vote: str) -> list[tuple[np.ndarray, np.ndarray | None, np.ndarray]]:
    """The pixels that points at float coordinates `v` vote for along one axis of `size` pixels:
    one (pixel, weight, inside) per corner, weight None meaning 1. nearest: the rounded pixel;
    bilinear: the two pixels around v. A vote counts where its pixel is inside the image, so a
    point just past the edge still counts in the edge pixel it rounds to or touches."""
    if vote not in VOTES:
        raise ValueError(f"vote must be one of {VOTES}, not {vote!r}")
    near = (v > -1) & (v < size)  # False for NaN; keeps the integer casts in range
    v = np.where(near, v, -1.0)
    if vote == "nearest":
        i = np.rint(v).astype(np.int64)
        return [(i, None, near & (i >= 0) & (i < size))]
    i0 = np.floor(v).astype(np.int64)
    f = v - i0
    return [(i0, 1 - f, near & (i0 >= 0)), (i0 + 1, f, near & (i0 + 1 < size))]


def combine_votes(x_votes, y_votes, width: int) -> tuple[np.ndarray, np.ndarray | None]:
    """(flat pixel index, weight or None for 1 each) of the votes inside the image, from
    axis_votes along x and along y."""
    index, weight = [], []
    for ix, wx, okx in x_votes:
        for iy, wy, oky in y_votes:
            ok = okx & oky
            index.append(iy[ok] * width + ix[ok])
            weight.append(None if wx is None else (wx * wy)[ok])
    if len(index) == 1:
        return index[0], weight[0]
    return np.concatenate(index), np.concatenate(weight)


def _splat(xw: np.ndarray, yw: np.ndarray, height: int, width: int, vote: str = "bilinear") -> np.ndarray:
    """Count image of points (float64), bilinear or nearest-pixel votes; votes outside the image
    are dropped (axis_votes)."""
    index, weight = combine_votes(axis_votes(xw, width, vote), axis_votes(yw, height, vote), width)
    return np.bincount(index, weight, height * width).astype(np.float64).reshape(height, width)


def iwe(x, y, t_us, p, flow, *, t0_us: int, t1_us: int, height: int, width: int,
        vote: str = "bilinear") -> np.ndarray:
    """Image of warped events at t0, float64 [H, W] (flow: displacement t0 -> t1, [2, H, W]).

    p is accepted for a uniform signature; polarity is ignored. vote="nearest": each warped event
    counts 1 at its nearest pixel (a sub-pixel warp is not blurred; see docs/rfwl.md)."""
    events = window_events(x, y, t_us, t0_us=t0_us, t1_us=t1_us, height=height, width=width)
    xw, yw = events.warped(flow)
    return _splat(xw, yw, height, width, vote)


def _variance_ratio(x, y, t_us, p, flow, rectified: bool, **kw) -> float:
    warped = iwe(x, y, t_us, p, flow, **kw)
    plain = iwe(x, y, t_us, p, np.zeros_like(np.asarray(flow, np.float64)), **kw)
    if rectified:
        if warped.sum() == 0 or plain.sum() == 0:
            return float("nan")
        warped, plain = warped / warped.sum(), plain / plain.sum()
    base = plain.var()
    return float(warped.var() / base) if base > 0 else float("nan")


def fwl(x, y, t_us, p, flow, *, t0_us: int, t1_us: int, height: int, width: int) -> float:
    """Flow Warp Loss (Stoffregen et al.): var(IWE(flow)) / var(IWE(0))."""
    return _variance_ratio(x, y, t_us, p, flow, False, t0_us=t0_us, t1_us=t1_us, height=height,
                           width=width)


def rfwl(x, y, t_us, p, flow, *, t0_us: int, t1_us: int, height: int, width: int,
         vote: str = "bilinear") -> float:
    """Rectified FWL (EVA-Flow): var(I/ΣI) with flow over the same without; 1 for zero flow.
    vote: "bilinear" (the paper's splat) or "nearest" (does not punish sub-pixel warps)."""
    return _variance_ratio(x, y, t_us, p, flow, True, t0_us=t0_us, t1_us=t1_us, height=height,
                           width=width, vote=vote)


# -- files ---------------------------------------------------------------------------------------

def evaluate_files(flows_path, gt_path) -> dict:
    """Score a flows file against a ground-truth file, frames matched by (t_us, window_start_us).

    Returns {"overall": metrics, "per_bin": {bin index: metrics}, "frames", "unmatched_flows",
    "unmatched_gt", "tau_us", paths}. Metrics pool all valid pixels of the matched frames. Frames
    at t_us == window_start_us (zero flow by definition) are left out of both sides."""
    from evaedge.io.flowio import read_flow_file

    pred, gt = read_flow_file(flows_path), read_flow_file(gt_path)
    if pred.flow.shape[-2:] != gt.flow.shape[-2:]:
        raise EvaedgeError(f"{flows_path}: flow is {pred.flow.shape[-1]}x{pred.flow.shape[-2]} but "
                           f"{gt_path} is {gt.flow.shape[-1]}x{gt.flow.shape[-2]}")
    pairs = _match_frames(pred, gt)
    windows = {"flows": _window_layout(pred), "gt": _window_layout(gt)}
    if not pairs:
        raise EvaedgeError(f"{flows_path}: no frame matches {gt_path} by (t_us, window_start_us)"
                           + _layout_difference(windows))
    tau_us = int(gt.attrs["tau_us"])
    bin_index = gt.bin_index
    pooled, per_bin = None, {}
    for i, k in pairs:
        if not np.isfinite(pred.flow[i]).all():
            raise EvaedgeError(f"{flows_path}: frame {i} (t_us {int(pred.t_us[i])}) has NaN or "
                               f"infinite flow")
        sums = error_sums(pred.flow[i], gt.flow[k], None if gt.valid is None else gt.valid[k])
        b = int(bin_index[k])
        per_bin[b] = sums if b not in per_bin else _add(per_bin[b], sums)
        pooled = sums if pooled is None else _add(pooled, sums)
    if pooled["pixels"] == 0:
        raise EvaedgeError(f"{gt_path}: no valid ground-truth pixel in the {len(pairs)} matched "
                           f"frames: nothing to score")
    counts = np.bincount([int(bin_index[k]) for _, k in pairs])
    return {
        "flows": str(flows_path), "gt": str(gt_path), "tau_us": tau_us, "frames": len(pairs),
        "unmatched_flows": _nonzero_frames(pred) - len(pairs),
        "unmatched_gt": _nonzero_frames(gt) - len(pairs), "windows": windows,
        "overall": metrics_from_sums(pooled),
        "per_bin": {b: {"frames": int(counts[b]), **metrics_from_sums(s)}
                    for b, s in sorted(per_bin.items())},
    }


def _match_frames(pred, gt) -> list[tuple[int, int]]:
    index = {(int(t), int(w)): k for k, (t, w) in enumerate(zip(gt.t_us, gt.window_start_us))
             if t != w}
    return [(i, index[(int(t), int(w))]) for i, (t, w) in enumerate(zip(pred.t_us, pred.window_start_us))
            if (int(t), int(w)) in index]


def _window_layout(f) -> dict:
    """τ and bins per window as the file's attributes state them (None where absent)."""
    return {key: (int(f.attrs[key]) if key in f.attrs else None) for key in ("tau_us", "bins_per_window")}


def _layout_difference(windows: dict) -> str:
    flows, gt = windows["flows"], windows["gt"]
    if flows == gt:
        return ""
    return (f" (flows: tau_us {flows['tau_us']}, {flows['bins_per_window']} bins per window; gt: tau_us "
            f"{gt['tau_us']}, {gt['bins_per_window']} bins per window)")


def _nonzero_frames(f) -> int:
    return int(np.count_nonzero(f.t_us != f.window_start_us))


def _add(a: dict, b: dict) -> dict:
    return {k: a[k] + b[k] for k in a}
