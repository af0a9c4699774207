"""Where the time goes: per-stage latency percentiles, throughput and the achieved MAC rate.

Stages: read (one chunk from the file), uvg (one push into the UVG builder), inference (one step),
write (one frame into flows.h5). End-to-end latency is measured from the push() that delivered a
bin's last event (the event at t >= t_j + τ, the method's latency floor) to the flow coming out.
The MAC rate is compared with a float32 numpy matmul timed in the same process, the practical
limit of this CPU.
"""

from __future__ import annotations

import json
import platform
import tempfile
from dataclasses import asdict, dataclass, field
from pathlib import Path
from time import perf_counter

import numpy as np
import onnxruntime

from evaedge.events import open_events
from evaedge.native.uvg_native import describe_builder, resolve_builder
from evaedge.synth.recording import random_recording
from evaedge.runtime.outputs import flows_output
from evaedge.runtime.pipeline import run_recording
from evaedge.runtime.timing import StageTimer, percentiles_ms  # noqa: F401  (re-exported: older imports)

STAGES = ("read", "uvg", "rectify", "inference", "write")
BESIDE = ("write thread",)  # stages on threads of their own: shown, not in the per-bin total


def matmul_gmacs(seconds: float = 0.6, sizes=(512, 1024), clock=perf_counter) -> float:
    """Best float32 matmul rate of this process (GMAC/s) over a few sizes: n×n @ n×n is n³ MACs.

    Best-of timing, so a busy machine lowers it less than it lowers a mean. clock: perf_counter
    (wall) or time.thread_time (this thread's CPU time: with one BLAS thread, robust to a shared
    machine)."""
    if isinstance(sizes, int):
        sizes = (sizes,)
    return max(_matmul_rate(n, seconds / len(sizes), clock) for n in sizes)


def _matmul_rate(n: int, seconds: float, clock=perf_counter) -> float:
    rng = np.random.default_rng(0)
    a = rng.standard_normal((n, n), dtype=np.float32)
    b = rng.standard_normal((n, n), dtype=np.float32)
    out = np.empty((n, n), np.float32)
    np.matmul(a, b, out=out)  # warm-up (thread pool, caches)
    best, end = float("inf"), perf_counter() + seconds
    while perf_counter() < end:
        t = clock()
        np.matmul(a, b, out=out)
        best = min(best, clock() - t)
    return n ** 3 / best / 1e9


@dataclass
class ProfileReport:
    model: str
    input_size: str  # "HxW" of the model input
    threads: int
    tau_us: int
    bins: int  # bins stepped (after warm-up)
    wall_s: float
    stages: dict  # stage -> percentiles (ms)
    latency: dict | None  # end-to-end, ms
    macs_per_step: int
    matmul_gmacs: float
    bins_per_s: float = 0.0
    realtime_factor: float = 0.0
    achieved_gmacs: float = 0.0
    matmul_fraction: float = 0.0
    per_bin_ms: dict = field(default_factory=dict)  # stage -> CPU-path time per stepped bin (ms)
    spin: bool = False  # onnxruntime's worker threads busy-wait (Runtime(spin=...))
    spin_mode: str = "off"  # how: "step" (while a step runs) or "always" (session.SPIN_MODES)
    versions: dict = field(default_factory=dict)

    def __post_init__(self):
        self.bins_per_s = self.bins / self.wall_s if self.wall_s > 0 else 0.0
        # stream time processed per wall second: > 1 means faster than real time
        self.realtime_factor = self.bins_per_s * self.tau_us / 1e6
        # a stage's samples are per chunk (read), per push (uvg), per step or per frame (write):
        # their total over the bins stepped puts every stage on the same footing, beside τ
        self.per_bin_ms = {name: st["mean"] * st["n"] / self.bins for name, st in self.stages.items()
                           if self.bins}
        inf = self.stages.get("inference")
        if inf and self.macs_per_step:
            self.achieved_gmacs = self.macs_per_step / (inf["p50"] / 1e3) / 1e9
            self.matmul_fraction = self.achieved_gmacs / self.matmul_gmacs if self.matmul_gmacs else 0.0

    def to_json(self) -> str:
        return json.dumps(asdict(self), indent=2)

    def lines(self) -> list[str]:
        threads = f"{self.threads}{f' (spinning: {self.spin_mode})' if self.spin else ''}"
        out = [f"model {self.model}  input {self.input_size}  threads {threads}  "
               f"tau {self.tau_us} us  uvg builder {self.versions.get('uvg_builder', '?')}",
               f"uvg builder and event decoders: {self.versions.get('native', '?')}",
               f"{'stage':<12}{'p50':>9}{'p90':>9}{'p99':>9}{'max':>9}{'per bin':>9}{'of tau':>8}"
               f"   (ms, n)"]
        rows = [(s, self.stages.get(s)) for s in STAGES + BESIDE] + [("end-to-end", self.latency)]
        tau_ms = self.tau_us / 1e3
        for name, st in rows:
            if st:
                per_bin = self.per_bin_ms.get(name)
                share = "" if per_bin is None else f"{per_bin:9.2f}{100 * per_bin / tau_ms:7.0f}%"
                beside = ", beside the loop: not in all stages" if name in BESIDE else ""
                out.append(f"{name:<12}{st['p50']:9.2f}{st['p90']:9.2f}{st['p99']:9.2f}"
                           f"{st['max']:9.2f}{share:<17}   n={st['n']}{beside}")
        if self.per_bin_ms:
            total = sum(v for k, v in self.per_bin_ms.items() if k not in BESIDE)
            out.append(f"{'all stages':<12}{'':36}{total:9.2f}{100 * total / tau_ms:7.0f}%   "
                       f"per bin, beside tau = {tau_ms:g} ms")
        out.append(f"throughput {self.bins_per_s:.1f} bins/s, real-time factor "
                   f"{self.realtime_factor:.2f}x (bins of {self.tau_us} us)")
        if self.macs_per_step:
            out.append(f"MACs/step {self.macs_per_step / 1e9:.3f} G, achieved "
                       f"{self.achieved_gmacs:.1f} GMAC/s = {100 * self.matmul_fraction:.0f}% of "
                       f"float32 matmul ({self.matmul_gmacs:.1f} GMAC/s, same process)")
        else:
            out.append(f"MACs/step unknown (not in the model metadata); matmul "
                       f"{self.matmul_gmacs:.1f} GMAC/s")
        return out


def versions() -> dict:
    return dict(python=platform.python_version(), numpy=np.__version__,
                onnxruntime=onnxruntime.__version__, machine=platform.machine(),
                uvg_builder=resolve_builder(), native=describe_builder(resolve_builder()))


def make_report(runtime, timer: StageTimer, *, height: int, width: int, tau_us: int,
                latencies_s, wall_s: float, bins: int, skip: int = 0,
                matmul_s: float = 0.6) -> ProfileReport:
    """Summarise a timed run (stage samples in `timer`, per-frame latencies)."""
    stages = {s: timer.summary(s, skip if s == "inference" else 0) for s in STAGES + BESIDE}
    stages = {k: v for k, v in stages.items() if v}
    lat = list(latencies_s)[skip:]
    return ProfileReport(
        model=runtime.path, input_size=f"{height}x{width}", threads=runtime.threads,
        spin=runtime.spin, spin_mode=runtime.spin_mode, tau_us=tau_us, bins=bins, wall_s=wall_s, stages=stages,
        latency=percentiles_ms(lat) if lat else None,
        macs_per_step=runtime.contract.macs_at(height, width),
        matmul_gmacs=matmul_gmacs(matmul_s), versions=versions())


def warm_up(runtime, height: int, width: int, steps: int) -> None:
    """Steps on random bins so that timed steps see warm caches and a sized memory arena."""
    rng = np.random.default_rng(1)
    state = runtime.initial_state(height, width)
    for k in range(steps):
        b = rng.standard_normal((height, width)).astype(np.float32)
        _, state = runtime.step(b, state, reset=k == 0)


def profile_model(runtime, *, steps: int = 100, height: int | None = None, width: int | None = None,
                  event_rate: float = 2e6, warmup: int = 10) -> ProfileReport:
    """The whole pipeline (read, UVG, inference, write) over a random recording of `steps` bins."""
    h, w = runtime.contract.resolve_size(height or 480, width or 640) if runtime.contract.dynamic \
        else (runtime.contract.height, runtime.contract.width)
    tau = runtime.contract.tau_us
    warm_up(runtime, h, w, warmup)
    timer = StageTimer()
    with tempfile.TemporaryDirectory(prefix="evaedge-profile-") as tmp:
        rec = Path(tmp) / "events.h5"
        random_recording(rec, height=h, width=w, duration_us=(steps + 2) * tau, event_rate=event_rate)
        with open_events(rec) as source:
            flows = flows_output(Path(tmp) / "flows.h5", runtime, source, timer=timer)
            result = run_recording(runtime, source, [flows], timer=timer)
    return make_report(runtime, timer, height=h, width=w, tau_us=tau,
                       latencies_s=result.latencies_s, wall_s=result.wall_s, bins=result.bins_stepped)
