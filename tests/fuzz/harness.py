"""Run one mutated case per forked child (memory limit, timeout) and classify what happened.

Classes: ok (handled, every invariant holds), error (a clean EvaedgeError or one `error:` line
naming the case), unnamed (an EvaedgeError that does not name it), traceback (any other
exception), hang (past the time limit: `timeout_s` of CPU time, or `wall_factor` times it of
wall time, so a case starved by a busy shared machine is not a hang but one that blocks is), crash
(MemoryError, a signal, or the child died), broken
(accepted, but the result is garbage: an invariant fails), cli (a command's exit or stderr is
not exit 0 / exit 1 with one clean line, or a failed command changed or left an output).
What each kind checks is its own (kinds.py); a run keeps a ledger (ledger.py) so it can stop,
resume and be split over processes.
"""

from __future__ import annotations

import json
import math
import os
import resource
import select
import signal
import tempfile
import time
import traceback
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

from .kinds import Outcome, all_kinds, case_rng, error_outcome

CLASSES = ("ok", "error", "unnamed", "traceback", "hang", "crash", "broken", "cli")
BAD = ("unnamed", "traceback", "hang", "crash", "broken", "cli")


def _child(path: str, check, cli: bool, mem_bytes: int, cpu_s: int) -> Outcome:
    import warnings

    from evaedge.errors import EvaedgeError

    resource.setrlimit(resource.RLIMIT_AS, (mem_bytes, mem_bytes))
    resource.setrlimit(resource.RLIMIT_CPU, (cpu_s, cpu_s + 2))  # SIGXCPU, then SIGKILL
    warnings.simplefilter("ignore")  # TruncatedFileWarning is an expected outcome
    try:
        return check(path, cli)
    except EvaedgeError as exc:
        return error_outcome(path, exc)
    except MemoryError:
        return Outcome("crash", "MemoryError")
    except Exception as exc:
        where = traceback.extract_tb(exc.__traceback__)[-1]
        return Outcome("traceback", f"{type(exc).__name__}: {str(exc)[:200]} "
                                    f"({Path(where.filename).name}:{where.lineno})")


def run_case(path: str | os.PathLike, timeout_s: float = 20.0, mem_bytes: int = 4 << 30,
             cli: bool = False, check=None, wall_factor: float = 3.0) -> Outcome:
    """Classify one case in a forked child (memory limit, CPU and wall time limits); `check`
    defaults to the event-file check (formats.check_events)."""
    if check is None:
        from .formats import check_events as check
    path = os.fspath(path)
    read_fd, write_fd = os.pipe()
    pid = os.fork()
    if pid == 0:  # child: never returns
        code = 0
        try:
            os.close(read_fd)
            outcome = _child(path, check, cli, mem_bytes, max(1, math.ceil(timeout_s)))
            os.write(write_fd, json.dumps([outcome.kind, outcome.detail]).encode()[:60000])
        except BaseException:
            code = 3
        finally:
            os._exit(code)
    os.close(write_fd)
    try:
        chunks = _collect(read_fd, pid, timeout_s * wall_factor)
    finally:
        os.close(read_fd)
    if chunks is None:
        return Outcome("hang", f"no result after {timeout_s * wall_factor:g} s of wall time")
    _, status = os.waitpid(pid, 0)
    if not chunks and os.WIFSIGNALED(status) and os.WTERMSIG(status) in (signal.SIGXCPU, signal.SIGKILL):
        return Outcome("hang", f"over {timeout_s:g} s of CPU time")
    if not chunks:
        how = f"signal {os.WTERMSIG(status)}" if os.WIFSIGNALED(status) else f"exit {os.waitstatus_to_exitcode(status)}"
        return Outcome("crash", f"child died ({how})")
    kind, detail = json.loads(b"".join(chunks))
    return Outcome(kind, detail)


def _collect(read_fd: int, pid: int, timeout_s: float) -> list[bytes] | None:
    """The child's answer, or None (the child killed) past the timeout."""
    chunks, deadline = [], time.monotonic() + timeout_s
    while True:
        left = deadline - time.monotonic()
        if left <= 0 or not select.select([read_fd], [], [], left)[0]:
            os.kill(pid, signal.SIGKILL)
            os.waitpid(pid, 0)
            return None
        data = os.read(read_fd, 1 << 16)
        if not data:
            return chunks
        chunks.append(data)


@dataclass
class Report:
    counts: dict[str, Counter] = field(default_factory=dict)
    examples: dict[str, list] = field(default_factory=dict)  # kind -> [(class, case, what, detail)]
    slowest: dict[str, float] = field(default_factory=dict)  # kind -> seconds of its slowest case

    def add(self, kind: str, case: int, what: str, outcome: Outcome, seconds: float = 0.0,
            keep: int = 5) -> None:
        self.counts.setdefault(kind, Counter())[outcome.kind] += 1
        self.slowest[kind] = max(self.slowest.get(kind, 0.0), seconds)
        if outcome.kind in BAD:
            found = self.examples.setdefault(kind, [])
            if len(found) < keep:
                found.append((outcome.kind, case, what, outcome.detail))

    def bad(self) -> int:
        return sum(c[k] for c in self.counts.values() for k in BAD)

    def table(self) -> str:
        lines = ["| kind | cases | " + " | ".join(CLASSES) + " | slowest case (s) |",
                 "|---|---:|" + "---:|" * len(CLASSES) + "---:|"]
        for kind, c in self.counts.items():
            lines.append(f"| {kind} | {sum(c.values())} | " + " | ".join(str(c[k]) for k in CLASSES)
                         + f" | {self.slowest.get(kind, 0.0):.1f} |")
        for kind, found in self.examples.items():
            for cls, case, what, detail in found:
                lines.append(f"- {kind} case {case} [{cls}] {what}: {detail}")
        return "\n".join(lines)


@dataclass
class Run:
    """What every case of a run shares: its seed, limits, CLI cadence and where it works."""
    seed: int
    work: Path
    seeds: dict[str, list[Path]]
    timeout_s: float = 20.0
    mem_bytes: int = 4 << 30
    cli_every: int = 0
    keep_dir: str | os.PathLike | None = None

    def case(self, kind, i: int) -> tuple[str, Outcome, float]:
        """Build case i of `kind` from case_rng(seed, kind, i) and classify it: (what, outcome,
        seconds); a failing input is kept in keep_dir."""
        rng = case_rng(self.seed, kind.name, i)
        seed_path = self.seeds[kind.name][int(rng.integers(0, len(self.seeds[kind.name])))]
        case_path = self.work / f"case{kind.suffix(seed_path)}"
        what = f"{seed_path.name}: " + kind.mutate(seed_path, case_path, rng)
        cli = bool(self.cli_every) and i % self.cli_every == 0
        started = time.monotonic()
        outcome = run_case(case_path, self.timeout_s, self.mem_bytes, cli, kind.check)
        seconds = time.monotonic() - started
        if self.keep_dir is not None and outcome.kind in BAD:
            Path(self.keep_dir).mkdir(parents=True, exist_ok=True)
            os.replace(case_path, Path(self.keep_dir) / f"{kind.name}-{i}{kind.suffix(seed_path)}")
        return what, outcome, seconds


def _prepared(kinds, work: Path, real: bool) -> tuple[list, dict[str, list[Path]]]:
    registry = all_kinds()
    chosen = [registry[name] for name in kinds]
    for kind in chosen:
        kind.preload()
    return chosen, {k.name: k.make_seeds(work / "seeds", real) for k in chosen}


def fuzz(kinds, cases: int, seed: int = 0, work: str | os.PathLike | None = None,
         timeout_s: float = 20.0, mem_bytes: int = 4 << 30, cli_every: int = 0,
         real: bool = True, keep_dir: str | os.PathLike | None = None, progress=None,
         shard: tuple[int, int] = (0, 1), ledger=None) -> Report:
    """`cases` mutated inputs per kind (names of kinds.py's registry), case i of kind k from
    case_rng(seed, k, i) (any case can be rebuilt alone); every cli_every-th case also goes
    through the CLI. Cases run in rounds over the kinds (a run stopped early has tried each
    about equally); shard (k, n) takes the cases i with i % n == k, so n processes can share a
    run; a ledger (ledger.Ledger) skips the cases it holds and records the new ones."""
    report = ledger.report() if ledger is not None else Report()
    with tempfile.TemporaryDirectory(prefix="evaedge-fuzz-") as tmp:
        work = Path(work or tmp)
        chosen, seeds = _prepared(kinds, work, real)
        run = Run(seed, work, seeds, timeout_s, mem_bytes, cli_every, keep_dir)
        for i in range(shard[0], cases, shard[1]):
            for kind in chosen:
                if ledger is not None and ledger.done(kind.name, i):
                    continue
                what, outcome, seconds = run.case(kind, i)
                report.add(kind.name, i, what, outcome, seconds)
                if ledger is not None:
                    ledger.record(kind.name, i, what, outcome, seconds)
            if progress is not None:
                progress(i, report)
    return report


def replay(cases: list[tuple[str, int]], seed: int, timeout_s: float = 20.0,
           mem_bytes: int = 4 << 30, cli_every: int = 0, real: bool = True) -> Report:
    """The given (kind, case) pairs of a run rebuilt and classified again (after a fix)."""
    with tempfile.TemporaryDirectory(prefix="evaedge-fuzz-") as tmp:
        chosen, seeds = _prepared(sorted({k for k, _ in cases}), Path(tmp), real)
        run = Run(seed, Path(tmp), seeds, timeout_s, mem_bytes, cli_every)
        kinds = {k.name: k for k in chosen}
        report = Report()
        for name, i in cases:
            what, outcome, seconds = run.case(kinds[name], i)
            report.add(name, i, what, outcome, seconds)
        return report
