"""Checks beside RFWL that a sharper image of warped events comes from right motion (numpy).

- `collapse_share`: the share of warped events that land on the busiest 1 % of pixels. Dense flow
  can raise any contrast score by piling events onto a few pixels (event collapse); a flow whose
  share is far above a plain global shift's is collapsing, not finding edges.
- `refine_shift`: the best global shift to a quarter pixel around an integer one, so the size of
  the motion is not rounded to whole pixels.
- `flow_magnitude_at_events`: mean |flow| over the events, read at their pixels (where flow is
  measured; elsewhere the network extrapolates), each event counting once.
"""

from __future__ import annotations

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
