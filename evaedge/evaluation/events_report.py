"""`evaedge eval FLOWS.h5 --events REC`: score a run on its own events, without ground truth (numpy).

Per window (as `evaedge run` wrote them: frames with t_us > window_start_us), the time-dense RFWL of
every bin j — events in [t0, t_j] warped by F(t0 → t_j) — and of the final flow, beside two
references on the same events: zero flow (1.0 by definition) and the best single global integer
shift per window found by brute force (a contrast-maximisation peer without any learning). The share
of windows where the model's final flow beats the peer says whether the dense flow is worth having.
The vote is "nearest" by default: see docs/rfwl.md for why a bilinear vote misreads sub-pixel warps.
"""

from __future__ import annotations

import numpy as np

from evaedge.errors import EvaedgeError
from evaedge.evaluation.metrics import rfwl


def best_global_shift(x, y, t_us, p, *, t0_us: int, t1_us: int, height: int, width: int,
                      radius: int = 10, vote: str = "nearest") -> tuple[float, tuple[int, int]]:
    """(RFWL, (dx, dy)) of the best uniform integer displacement over [t0, t1], |dx|, |dy| <= radius."""
    best, arg = 1.0, (0, 0)
    flow = np.zeros((2, height, width), np.float32)
    for dy in range(-radius, radius + 1):
        for dx in range(-radius, radius + 1):
            if dx == 0 and dy == 0:
                continue
            flow[0], flow[1] = dx, dy
            score = rfwl(x, y, t_us, p, flow, t0_us=t0_us, t1_us=t1_us, height=height, width=width,
                         vote=vote)
            if np.isfinite(score) and score > best:
                best, arg = score, (dx, dy)
    return best, arg


def events_report(flows_path, events_path, *, vote: str = "nearest", radius: int = 10,
                  min_events: int = 100, reader_kwargs: dict | None = None) -> dict:
    """Per-window and mean RFWL of each bin and the final flow, the zero-flow and peer references."""
    from evaedge.events import open_events
    from evaedge.io.flowio import read_flow_file

    flows = read_flow_file(flows_path)
    tau_us = int(flows.attrs["tau_us"])
    bins = flows.bin_index
    windows = []
    with (open_events(events_path, **reader_kwargs) if reader_kwargs else open_events(events_path)) as src:
        if flows.flow.shape[-2:] != (src.height, src.width):
            raise EvaedgeError(f"{flows_path}: flow is {flows.flow.shape[-1]}x{flows.flow.shape[-2]} but "
                               f"{events_path} is {src.width}x{src.height}")
        for start in np.unique(flows.window_start_us):
            frames = np.flatnonzero((flows.window_start_us == start) & (bins > 0))
            if not len(frames):
                continue
            frames = frames[np.argsort(bins[frames])]
            t_end = int(flows.t_us[frames[-1]])
            ev = src.read(int(start), t_end + 1)
            if len(ev) < min_events:
                continue
            kw = dict(height=src.height, width=src.width)
            per_bin = {int(bins[k]): rfwl(ev.x, ev.y, ev.t_us, ev.p, flows.flow[k], t0_us=int(start),
                                          t1_us=int(flows.t_us[k]), vote=vote, **kw) for k in frames}
            peer, shift = best_global_shift(ev.x, ev.y, ev.t_us, ev.p, t0_us=int(start), t1_us=t_end,
                                            radius=radius, vote=vote, **kw)
            windows.append({"window_start_us": int(start), "events": len(ev), "per_bin": per_bin,
                            "final": per_bin[max(per_bin)], "zero": 1.0, "peer": peer,
                            "peer_shift": list(shift)})
    if not windows:
        raise EvaedgeError(f"{flows_path}: no window of it has {min_events} or more events in "
                           f"{events_path}")
    all_bins = sorted({b for w in windows for b in w["per_bin"]})
    return {"flows": str(flows_path), "events": str(events_path), "vote": vote, "tau_us": tau_us,
            "windows": windows,
            "mean": {"final": _mean([w["final"] for w in windows]), "zero": 1.0,
                     "peer": _mean([w["peer"] for w in windows]),
                     "per_bin": {b: _mean([w["per_bin"][b] for w in windows if b in w["per_bin"]])
                                 for b in all_bins}},
            "beats_peer": float(np.mean([w["final"] > w["peer"] for w in windows]))}


def _mean(values) -> float:
    finite = [v for v in values if np.isfinite(v)]
    return float(np.mean(finite)) if finite else float("nan")


def format_events_report(report: dict) -> str:
    m = report["mean"]
    lines = [f"{report['flows']} on the events of {report['events']}: {len(report['windows'])} windows, "
             f"RFWL with {report['vote']} votes (zero flow = 1.000)",
             f"final flow {m['final']:.3f}   best global integer shift {m['peer']:.3f}   "
             f"model beats the shift in {100 * report['beats_peer']:.0f}% of windows",
             "per bin (events in [t0, t_j] warped by F(t0 -> t_j)): "
             + "  ".join(f"{b}: {v:.3f}" for b, v in m["per_bin"].items())]
    return "\n".join(lines)
