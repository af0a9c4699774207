"""Live mode's session policy: which onnxruntime session (intra-op threads, spin mode) steps the
bins of a live stream when the user has not chosen (`evaedge run --realtime` without --threads or
--spin).

No one setting was fastest on the two-core machines measured (docs/benchmarks.md, "Live session
policy"): with the cores to itself, two threads that spin (spin="step" while a step runs, or
"always") step fastest: no wake-up per parallel node; with other processes on the cores a single
thread or sleeping threads do, and spinning ones are about 2x slower. So `LiveSessions` holds one
Runtime per candidate, times each on a few bins when the stream sizes it (`session_for`), steps
with the fastest and probes another now and then (one step in `PROBE_EVERY`), switching when that
one's recent median is faster by `SWITCH_MARGIN`. States pass from session to session unchanged:
the same graph, the same state layout (the edge model's flows were bit-identical with one and two
threads).
"""

from __future__ import annotations

from collections import deque
from time import perf_counter

import numpy as np

from evaedge.runtime.session import Runtime, physical_cores

# (intra-op threads, spin mode) tried, in order of preference on a tie; None: the physical cores.
# "step" before "always": its threads stop spinning when a step returns, freeing the cores between
# bins; "always" stays a candidate because live on idle cores it dropped the fewest bins.
CANDIDATES = ((None, "step"), (None, "always"), (None, "off"), (1, "off"))
CALIBRATION_STEPS = 6  # timed steps per candidate when the stream sizes its sessions
PROBE_EVERY = 200  # steps between two probes of another candidate (1 s at τ = 5 ms)
PROBE_HISTORY = 5  # a candidate's recent steps that its median is taken over
SWITCH_MARGIN = 0.10  # another candidate must be this much faster (median) to take over


def candidate_name(threads: int, spin: str) -> str:
    return f"{threads} thread{'s' if threads > 1 else ''}" + ("" if spin == "off" else f", spin {spin}")


def live_candidates(cores: int | None = None) -> list[tuple[int, str]]:
    """CANDIDATES that this machine's physical cores allow (one core: one thread only)."""
    cores = cores or physical_cores()
    out = []
    for threads, spin in CANDIDATES:
        threads = min(threads or cores, cores)
        spin = spin if threads > 1 else "off"  # one thread has no worker to spin
        if (threads, spin) not in out:
            out.append((threads, spin))
    return out


class LiveSessions:
    """A StepModel (window.StepModel) over one model file that steps with the fastest of several
    session settings, measured as it runs (module notes). Anything else (contract, path, feeds, ...)
    is the current Runtime's."""

    def __init__(self, model_path, candidates: list[tuple[int, str]] | None = None):
        self.candidates = list(candidates or live_candidates())
        self.runtimes = [Runtime(model_path, threads=t, spin=s) for t, s in self.candidates]
        self._recent = [deque(maxlen=PROBE_HISTORY) for _ in self.candidates]
        self.steps_by = [0] * len(self.candidates)
        self.current, self.switches, self._steps, self._probe_next = 0, 0, 0, 0
        self.calibration_ms: dict[str, float] = {}

    def __getattr__(self, name):  # only reached for what LiveSessions itself lacks
        if name in ("runtimes", "current"):
            raise AttributeError(name)
        return getattr(self.runtimes[self.current], name)

    @property
    def chosen(self) -> str:
        return candidate_name(*self.candidates[self.current])

    def session_for(self, size: tuple[int, int]):
        """Every candidate's session for `size`, each timed on CALIBRATION_STEPS bins (interleaved,
        after two untimed warm-up steps each); the fastest becomes the current one."""
        for rt in self.runtimes:
            rt.session_for(size)
        if len(self.runtimes) > 1 and not self.calibration_ms:
            self._calibrate(size)
        return self.runtimes[self.current].session_for(size)

    def _calibrate(self, size: tuple[int, int]) -> None:
        h, w = size
        empty = np.zeros((1, 1, h, w), np.float32)
        states = [rt.initial_state(h, w) for rt in self.runtimes]
        times = [[] for _ in self.runtimes]
        for k in range(2 + CALIBRATION_STEPS):
            for i, rt in enumerate(self.runtimes):
                t = perf_counter()
                _, states[i] = rt.step(empty, states[i], reset=True)
                if k >= 2:
                    times[i].append(perf_counter() - t)
        medians = [float(np.median(ts)) for ts in times]
        for i, ts in enumerate(times):
            self._recent[i].extend(ts[-PROBE_HISTORY:])
        self.current = int(np.argmin(medians))
        self.calibration_ms = {candidate_name(*c): m * 1e3 for c, m in zip(self.candidates, medians)}

    def step(self, bin, state, reset=False):
        i = self._next_session()
        t = perf_counter()
        out = self.runtimes[i].step(bin, state, reset)
        self._recent[i].append(perf_counter() - t)
        self.steps_by[i] += 1
        self._steps += 1
        if i != self.current:
            self._reconsider()
        return out

    def _next_session(self) -> int:
        """The current session, or every PROBE_EVERY steps the next other candidate in turn."""
        if len(self.runtimes) == 1 or self._steps % PROBE_EVERY != PROBE_EVERY - 1:
            return self.current
        others = [i for i in range(len(self.runtimes)) if i != self.current]
        self._probe_next = (self._probe_next + 1) % len(others)
        return others[self._probe_next]

    def _reconsider(self) -> None:
        medians = [float(np.median(r)) if r else float("inf") for r in self._recent]
        best = int(np.argmin(medians))
        if best != self.current and medians[best] < medians[self.current] * (1 - SWITCH_MARGIN):
            self.current, self.switches = best, self.switches + 1

    def report(self) -> dict:
        """What `--stats` records as "session": the policy, the session in use at the end, the
        calibration medians, how many steps each session took and how often the policy switched."""
        return {"policy": "auto (live)", "chosen": self.chosen, "calibration_ms": self.calibration_ms,
                "steps": {candidate_name(*c): n for c, n in zip(self.candidates, self.steps_by)},
                "switches": self.switches}

    def __repr__(self) -> str:
        names = ", ".join(candidate_name(*c) for c in self.candidates)
        return f"LiveSessions({self.runtimes[0].path!r}, [{names}], now {self.chosen})"


def open_step_model(model_path, threads: int | None = None, spin: bool | str | None = None,
                    live: bool = False):
    """The runtime `evaedge run` steps with: LiveSessions for a live run left to choose (threads and
    spin both None), else one Runtime (threads None: the physical cores; spin None: off)."""
    if live and threads is None and spin is None:
        return LiveSessions(model_path)
    return Runtime(model_path, threads=threads, spin=False if spin is None else spin)


def session_report(runtime) -> dict:
    """The "session" entry of `--stats`: LiveSessions.report(), or a fixed Runtime's setting."""
    if isinstance(runtime, LiveSessions):
        return runtime.report()
    return {"policy": "fixed", "chosen": candidate_name(runtime.threads, runtime.spin_mode)}
