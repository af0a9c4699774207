"""`evaedge eval FLOWS.h5 --events REC`: score a run on its own events, without ground truth (numpy).

The windows scored are the ones `evaedge run` counts as full: a window start with a frame at its
last bin N−1 (a window cut short by the recording's end or a time jump is left out, and counted
apart). Per window, the time-dense RFWL of every bin j — events in [t0, t_j] warped by
F(t0 → t_j) (docs/rfwl.md) — and of the final flow F(t0 → t_{N−1}), beside two references on the
same events: zero flow (1.0 by definition) and the best single global integer shift (|dx|, |dy| <=
10 px, a contrast-maximisation peer without any learning). The share of windows where the model's
final flow beats the peer says whether the dense flow is worth having. The vote is "nearest" by
default: see docs/rfwl.md for why a bilinear vote misreads sub-pixel warps.

Speed: an image's RFWL needs only Σ I and Σ I² of its votes (var(I/ΣI) = ΣI²/((ΣI)²·P) − 1/P² over
P pixels), and those need only the pixels the votes land on. WindowScorer adds the votes into a
zeroed buffer, reads them back at those pixels and zeroes them again: O(events) per flow instead
of O(pixels), so the peer's 440 shifts of a 640×480 window cost what a few whole-image warps did.
The votes are metrics.py's own (axis_votes), so every score equals metrics.rfwl's to rounding and
the peer finds the shift a brute force over metrics.rfwl finds (tests hold both).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from evaedge.errors import EvaedgeError
from evaedge.events import open_events
from evaedge.evaluation.metrics import axis_votes, combine_votes, window_events
from evaedge.io.flowio import open_flow_frames

OnWindow = Callable[[int, int], None]  # (windows done, windows in all)


class WindowScorer:
    """RFWL of the events of [t0, t1] under any number of flows or shifts (module notes).
    `buffer`: a zeroed float64 array of height·width to share between scorers (left zeroed)."""

    def __init__(self, x, y, t_us, *, t0_us: int, t1_us: int, height: int, width: int,
                 vote: str = "nearest", buffer: np.ndarray | None = None):
        self.events = window_events(x, y, t_us, t0_us=t0_us, t1_us=t1_us, height=height, width=width)
        self.height, self.width, self.vote = height, width, vote
        self._buffer = np.zeros(height * width) if buffer is None else buffer
        self._zero = self._moments(self._votes(self.events.x, self.events.y))

    def rfwl(self, flow) -> float:
        """metrics.rfwl of `flow` [2, H, W] (displacement t0 -> t1) on these events."""
        return self._score(self._moments(self._votes(*self.events.warped(flow))))

    def best_shift(self, radius: int = 10) -> tuple[float, tuple[int, int]]:
        """(RFWL, (dx, dy)) of the best uniform integer displacement, |dx|, |dy| <= radius; (1.0,
        (0, 0)) when none beats zero flow. Of equal scores the first in row order (dy, then dx)."""
        return best_of(self.shift_scores(radius))

    def shift_scores(self, radius: int = 10) -> np.ndarray:
        """RFWL of every uniform integer displacement: [2r+1, 2r+1], row dy + r, column dx + r
        (zero flow, at the centre, scores 1.0; a shift that leaves no event in the image, NaN)."""
        ev = self.events
        shifts = range(-radius, radius + 1)
        along_x = [axis_votes(ev.x - ev.alpha * d, self.width, self.vote) for d in shifts]
        along_y = [axis_votes(ev.y - ev.alpha * d, self.height, self.vote) for d in shifts]
        scores = np.array([[self._score(self._moments(combine_votes(vx, vy, self.width))) for vx in along_x]
                           for vy in along_y])
        scores[radius, radius] = 1.0
        return scores

    def _votes(self, xw: np.ndarray, yw: np.ndarray):
        return combine_votes(axis_votes(xw, self.width, self.vote), axis_votes(yw, self.height, self.vote),
                             self.width)

    def _moments(self, votes) -> tuple[float, float]:
        """(Σ I, Σ I²) of the image the votes (flat index, weight or None) make."""
        index, weight = votes
        buffer = self._buffer
        np.add.at(buffer, index, 1.0 if weight is None else weight)
        at_votes = buffer[index]
        buffer[index] = 0.0
        if weight is None:
            return float(len(index)), float(at_votes.sum())
        return float(weight.sum()), float(at_votes @ weight)

    def _score(self, moments: tuple[float, float]) -> float:
        """var(I/ΣI) over the zero-flow image's, from the moments: (P·ΣI²/(ΣI)² − 1) over the same."""
        pixels = self.height * self.width
        (total, square), (total0, square0) = moments, self._zero
        if total <= 0 or total0 <= 0:
            return float("nan")
        base = pixels * square0 / (total0 * total0) - 1.0
        return (pixels * square / (total * total) - 1.0) / base if base > 1e-12 else float("nan")


def best_of(scores: np.ndarray) -> tuple[float, tuple[int, int]]:
    """(RFWL, (dx, dy)) of the best shift of a `shift_scores` grid that beats zero flow, or (1.0,
    (0, 0)); of equal scores the first in row order."""
    radius = scores.shape[0] // 2
    flat = np.where(np.isfinite(scores), scores, -np.inf).ravel()
    k = int(np.argmax(flat))
    if not flat[k] > 1.0:
        return 1.0, (0, 0)
    return float(flat[k]), (k % scores.shape[1] - radius, k // scores.shape[1] - radius)


def best_global_shift(x, y, t_us, p, *, t0_us: int, t1_us: int, height: int, width: int,
                      radius: int = 10, vote: str = "nearest") -> tuple[float, tuple[int, int]]:
    """(RFWL, (dx, dy)) of the best uniform integer displacement over [t0, t1], |dx|, |dy| <= radius:
    the answer of scoring every shift with metrics.rfwl (p: for a uniform signature; ignored)."""
    scorer = WindowScorer(x, y, t_us, t0_us=t0_us, t1_us=t1_us, height=height, width=width, vote=vote)
    return scorer.best_shift(radius)


def full_windows(flows) -> tuple[list[tuple[int, np.ndarray]], int]:
    """The windows `run` counts as full, each (start, its frame indices in bin order; bin 0 left
    out), and how many partial windows there are (no frame at the last bin)."""
    bins, starts = flows.bin_index, flows.window_start_us
    last = int(flows.attrs.get("bins_per_window", int(bins.max(initial=0)) + 1)) - 1
    frames = np.flatnonzero(bins > 0)
    frames = frames[np.lexsort((bins[frames], starts[frames]))]  # by window, then bin
    cuts = np.flatnonzero(np.diff(starts[frames])) + 1
    full, partial = [], 0
    for window in np.split(frames, cuts) if len(frames) else []:
        if bins[window[-1]] == last:
            full.append((int(starts[window[0]]), window))
        else:
            partial += 1
    return full, partial


def score_window(flows, frames: np.ndarray, ev, start: int, *, height: int, width: int, vote: str,
                 radius: int, buffer: np.ndarray) -> dict:
    """One window's RFWL per bin, of its final flow and of the peer shift."""
    kw = dict(height=height, width=width, vote=vote, buffer=buffer)
    bins = flows.bin_index
    per_bin = {}
    for k in frames:
        scorer = WindowScorer(ev.x, ev.y, ev.t_us, t0_us=start, t1_us=int(flows.t_us[k]), **kw)
        per_bin[int(bins[k])] = scorer.rfwl(flows.frame(k))
    t_end = int(flows.t_us[frames[-1]])
    peer, shift = WindowScorer(ev.x, ev.y, ev.t_us, t0_us=start, t1_us=t_end, **kw).best_shift(radius)
    return {"window_start_us": start, "events": len(ev), "per_bin": per_bin, "final": per_bin[max(per_bin)],
            "zero": 1.0, "peer": peer, "peer_shift": list(shift)}


def events_report(flows_path, events_path, *, vote: str = "nearest", radius: int = 10,
                  min_events: int = 100, reader_kwargs: dict | None = None,
                  on_window: OnWindow | None = None) -> dict:
    """Per-window and mean RFWL of each bin and the final flow, the zero-flow and peer references,
    over the full windows of FLOWS; `on_window(done, total)` after each window."""
    windows = []
    with open_flow_frames(flows_path) as flows, open_events(events_path, **(reader_kwargs or {})) as src:
        if flows.size != (src.height, src.width):
            raise EvaedgeError(f"{flows_path}: flow is {flows.size[1]}x{flows.size[0]} but "
                               f"{events_path} is {src.width}x{src.height}")
        full, partial = full_windows(flows)
        buffer = np.zeros(src.height * src.width)
        for done, (start, frames) in enumerate(full, 1):
            ev = src.read(start, int(flows.t_us[frames[-1]]) + 1)
            if len(ev) >= min_events:
                windows.append(score_window(flows, frames, ev, start, height=src.height, width=src.width,
                                            vote=vote, radius=radius, buffer=buffer))
            if on_window is not None:
                on_window(done, len(full))
        tau_us = int(flows.attrs["tau_us"])
    if not windows:
        raise EvaedgeError(f"{flows_path}: no full window of it has {min_events} or more events in "
                           f"{events_path}" + (f" ({partial} partial windows left out)" if partial else ""))
    return {"flows": str(flows_path), "events": str(events_path), "vote": vote, "tau_us": tau_us,
            "full_windows": len(full), "partial_windows": partial, "min_events": min_events,
            "few_events": len(full) - len(windows), "windows": windows, "mean": _means(windows),
            "beats_peer": float(np.mean([w["final"] > w["peer"] for w in windows]))}


def _means(windows: list[dict]) -> dict:
    all_bins = sorted({b for w in windows for b in w["per_bin"]})
    return {"final": _mean([w["final"] for w in windows]), "zero": 1.0,
            "peer": _mean([w["peer"] for w in windows]),
            "per_bin": {b: _mean([w["per_bin"][b] for w in windows if b in w["per_bin"]]) for b in all_bins}}


def _mean(values) -> float:
    finite = [v for v in values if np.isfinite(v)]
    return float(np.mean(finite)) if finite else float("nan")


def format_events_report(report: dict) -> str:
    m = report["mean"]
    lines = [f"{report['flows']} on the events of {report['events']}: {len(report['windows'])} of "
             f"{report['full_windows']} full windows scored, RFWL with {report['vote']} votes "
             f"(zero flow = 1.000)"]
    left_out = []
    if report["partial_windows"]:
        left_out.append(f"{report['partial_windows']} partial window(s), cut short by the recording's end "
                        f"or a time jump")
    if report["few_events"]:
        left_out.append(f"{report['few_events']} with fewer than {report['min_events']} events")
    if left_out:
        lines.append("left out: " + "; ".join(left_out))
    lines += [f"final flow {m['final']:.3f}   best global integer shift {m['peer']:.3f}   "
              f"model beats the shift in {100 * report['beats_peer']:.0f}% of windows",
              "per bin (events in [t0, t_j] warped by F(t0 -> t_j)): "
              + "  ".join(f"{b}: {v:.3f}" for b, v in m["per_bin"].items())]
    return "\n".join(lines)
