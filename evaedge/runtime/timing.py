"""Stage timers and latency percentiles: a leaf module (numpy only) that the pipeline, the stream
and the profiler share without importing each other."""

from __future__ import annotations

import numpy as np


class StageTimer:
    """Collects durations (seconds) per stage; `skip` drops the first samples (warm-up)."""

    enabled = True

    def __init__(self):
        self.samples: dict[str, list[float]] = {}

    def add(self, stage: str, seconds: float) -> None:
        self.samples.setdefault(stage, []).append(seconds)

    def summary(self, stage: str, skip: int = 0) -> dict | None:
        values = self.samples.get(stage, [])[skip:]
        return percentiles_ms(values) if values else None


class NullTimer(StageTimer):
    """A timer that records nothing: callers time unconditionally, at no cost when not profiling."""

    enabled = False

    def add(self, stage: str, seconds: float) -> None:
        pass


NULL_TIMER = NullTimer()


def timer_or_null(timer: StageTimer | None) -> StageTimer:
    """`timer`, or the shared no-op timer when there is none."""
    return NULL_TIMER if timer is None else timer


def percentiles_ms(seconds) -> dict:
    a = np.asarray(seconds, np.float64) * 1e3
    p50, p90, p99 = np.percentile(a, [50, 90, 99])
    return dict(p50=float(p50), p90=float(p90), p99=float(p99), max=float(a.max()),
                mean=float(a.mean()), min=float(a.min()), n=int(a.size))
