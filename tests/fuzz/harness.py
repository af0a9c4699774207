"""Run one mutated case per forked child (memory limit, timeout) and classify what happened.

Classes: ok (handled, every invariant holds), error (a clean EvaedgeError or one `error:` line
naming the case), unnamed (an EvaedgeError that does not name it), traceback (any other
exception), hang (past the timeout), crash (MemoryError, a signal, or the child died), broken
(accepted, but the result is garbage: an invariant fails), cli (a command's exit or stderr is
not exit 0 / exit 1 with one clean line, or a failed command changed or left an output).
What each kind checks is its own (kinds.py); a run keeps a ledger (ledger.py) so it can stop,
resume and be split over processes.
"""

from __future__ import annotations

import json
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


def _child(path: str, check, cli: bool, mem_bytes: int) -> Outcome:
    import warnings

    from evaedge.errors import EvaedgeError

    resource.setrlimit(resource.RLIMIT_AS, (mem_bytes, mem_bytes))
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
             cli: bool = False, check=None) -> Outcome:
    """Classify one case in a forked child (memory limit, timeout); `check` defaults to the
    event-file check (formats.check_events)."""
    if check is None:
        from .formats import check_events as check
    path = os.fspath(path)
    read_fd, write_fd = os.pipe()
    pid = os.fork()
    if pid == 0:  # child: never returns
        code = 0
        try:
            os.close(read_fd)
            outcome = _child(path, check, cli, mem_bytes)
            os.write(write_fd, json.dumps([outcome.kind, outcome.detail]).encode()[:60000])
        except BaseException:
            code = 3
        finally:
            os._exit(code)
    os.close(write_fd)
    try:
        chunks = _collect(read_fd, pid, timeout_s)
    finally:
        os.close(read_fd)
    if chunks is None:
        return Outcome("hang", f"no result after {timeout_s:g} s")
    _, status = os.waitpid(pid, 0)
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


def fuzz(kinds, cases: int, seed: int = 0, work: str | os.PathLike | None = None,
         timeout_s: float = 20.0, mem_bytes: int = 4 << 30, cli_every: int = 0,
         real: bool = True, keep_dir: str | os.PathLike | None = None, progress=None,
         shard: tuple[int, int] = (0, 1), ledger=None) -> Report:
    """`cases` mutated inputs per kind (names of kinds.py's registry), case i of kind k from
    case_rng(seed, k, i) (any case can be rebuilt alone); every cli_every-th case also goes
    through the CLI. Cases run in rounds over the kinds (a run stopped early has tried each
    about equally); shard (k, n) takes the cases i with i % n == k, so n processes can share a
    run; a ledger (ledger.Ledger) skips the cases it holds and records the new ones."""
    registry = all_kinds()
    chosen = [registry[name] for name in kinds]
    for kind in chosen:
        kind.preload()
    report = ledger.report() if ledger is not None else Report()
    with tempfile.TemporaryDirectory(prefix="evaedge-fuzz-") as tmp:
        work = Path(work or tmp)
        seeds = {k.name: k.make_seeds(work / "seeds", real) for k in chosen}
        for i in range(shard[0], cases, shard[1]):
            for kind in chosen:
                if ledger is not None and ledger.done(kind.name, i):
                    continue
                rng = case_rng(seed, kind.name, i)
                seed_path = seeds[kind.name][int(rng.integers(0, len(seeds[kind.name])))]
                case_path = work / f"case{kind.suffix(seed_path)}"
                what = f"{seed_path.name}: " + kind.mutate(seed_path, case_path, rng)
                cli = bool(cli_every) and i % cli_every == 0
                started = time.monotonic()
                outcome = run_case(case_path, timeout_s, mem_bytes, cli, kind.check)
                seconds = time.monotonic() - started
                report.add(kind.name, i, what, outcome, seconds)
                if ledger is not None:
                    ledger.record(kind.name, i, what, outcome, seconds)
                if keep_dir is not None and outcome.kind in BAD:
                    Path(keep_dir).mkdir(parents=True, exist_ok=True)
                    os.replace(case_path, Path(keep_dir) / f"{kind.name}-{i}{kind.suffix(seed_path)}")
            if progress is not None:
                progress(i, report)
    return report
