"""Checks beside RFWL that a sharper image of warped events comes from right motion (numpy).

- `collapse_share`: the share of warped events that land on the busiest 1 % of pixels. Dense flow
  can raise any contrast score by piling events onto a few pixels (event collapse); a flow whose
  share is far above a plain global shift's is collapsing, not finding edges.
- `refine_shift`: the best global shift to a quarter pixel around an integer one, so the size of
  the motion is not rounded to whole pixels.
- `flow_magnitude_at_events`: mean |flow| over the events, read at their pixels (where flow is
  measured; elsewhere the network extrapolates), each event counting once.
- `peak_shape` and `flow_along`: the aperture problem. Where a window's edges run mostly one way,
  the events fix the shift across them and hardly at all along them: the contrast of shifts is a
  ridge, and the best shift's length along the ridge is chance (on a real DAVIS346 recording of
  horizontal-edged targets, shifts from 6 to 14 px along x scored within 2 % of each other). The
  peak's shape says which direction the events determine; a magnitude is compared along it, or in
  full only where the peak is round.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from evaedge.evaluation.metrics import iwe, rfwl


def collapse_share(x, y, t_us, p, flow, *, t0_us: int, t1_us: int, height: int, width: int,
                   top: float = 0.01, vote: str = "nearest") -> float:
    """Share of the warped events (IWE at t0 of flow over [t0, t1]) on the top `top` of pixels."""
    image = iwe(x, y, t_us, p, flow, t0_us=t0_us, t1_us=t1_us, height=height, width=width, vote=vote)
    total = image.sum()
    if total <= 0:
        return float("nan")
    k = max(1, int(np.ceil(top * image.size)))
    return float(np.partition(image.ravel(), image.size - k)[-k:].sum() / total)


def refine_shift(x, y, t_us, p, shift, *, t0_us: int, t1_us: int, height: int, width: int,
                 step: float = 0.25, reach: float = 0.75, vote: str = "nearest") -> tuple[float, tuple]:
    """(RFWL, (dx, dy)) of the best uniform flow on a `step` grid within `reach` of `shift`."""
    flow = np.zeros((2, height, width), np.float32)
    best, arg = -np.inf, tuple(float(v) for v in shift)
    offsets = np.arange(-reach, reach + step / 2, step)
    for oy in offsets:
        for ox in offsets:
            flow[0], flow[1] = shift[0] + ox, shift[1] + oy
            score = rfwl(x, y, t_us, p, flow, t0_us=t0_us, t1_us=t1_us, height=height, width=width,
                         vote=vote)
            if np.isfinite(score) and score > best:
                best, arg = score, (float(flow[0, 0, 0]), float(flow[1, 0, 0]))
    return float(best), arg


def flow_magnitude_at_events(x, y, flow) -> float:
    """Mean |flow| (px) over the events, each read at its pixel."""
    pix = np.asarray(y, np.int64) * flow.shape[-1] + np.asarray(x, np.int64)
    u, v = flow[0].ravel()[pix], flow[1].ravel()[pix]
    return float(np.mean(np.hypot(u, v))) if pix.size else float("nan")


@dataclass(frozen=True)
class PeakShape:
    """The contrast peak of the global shifts around the best one."""
    strong: tuple[float, float]  # unit (dx, dy): the direction the events fix the shift in best
    conditioning: float  # weak / strong curvature, 0..1: 1 a round peak, near 0 a ridge (aperture)


def peak_shape(scores: np.ndarray, best: tuple[int, int], reach: int = 2) -> PeakShape:
    """Shape of a `WindowScorer.shift_scores` grid at `best` (dx, dy): a quadratic fitted to the
    (2·reach+1)² scores around it (moved inside the grid at its border), its curvatures compared."""
    radius = scores.shape[0] // 2
    cx, cy = (int(np.clip(b + radius, reach, 2 * radius - reach)) for b in best)
    patch = scores[cy - reach:cy + reach + 1, cx - reach:cx + reach + 1].ravel()
    dy, dx = (a.ravel().astype(float) for a in np.mgrid[-reach:reach + 1, -reach:reach + 1])
    keep = np.isfinite(patch)
    design = np.stack([dx * dx, dy * dy, dx * dy, dx, dy, np.ones_like(dx)], 1)[keep]
    a, b, c = np.linalg.lstsq(design, patch[keep], rcond=None)[0][:3]
    curvature, vectors = np.linalg.eigh(np.array([[2 * a, c], [c, 2 * b]]))
    steep, flat = -curvature[0], -curvature[1]  # eigh sorts ascending: the steepest fall first
    conditioning = float(np.clip(flat / steep, 0.0, 1.0)) if steep > 0 else 0.0
    return PeakShape((float(vectors[0, 0]), float(vectors[1, 0])), conditioning)


def flow_along(x, y, flow, direction) -> float:
    """Mean over the events of the flow's component along the unit vector `direction` (px)."""
    pix = np.asarray(y, np.int64) * flow.shape[-1] + np.asarray(x, np.int64)
    along = direction[0] * flow[0].ravel()[pix] + direction[1] * flow[1].ravel()[pix]
    return float(np.mean(along)) if pix.size else float("nan")
