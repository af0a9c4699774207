"""Run one mutated file per forked child (memory limit, timeout) and classify what happened.

Classes: ok (decoded, every invariant holds), error (a clean EvaedgeError naming the file),
unnamed (an EvaedgeError that does not name the file), traceback (any other exception),
hang (past the timeout), crash (MemoryError, a signal, or the child died), broken (decoded but
an invariant fails: dtypes, non-decreasing time, p in {0, 1}, inside the sensor, sensor within
the bound, count, time range, and chunks() equal to the whole read).
With `cli=True` the child also runs `evaedge convert FILE OUT` over a pre-existing OUT: the CLI
must exit 0, or 1 with one `error: <FILE or OUT>: ...` line and OUT unchanged (class `cli`).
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

import numpy as np

CLASSES = ("ok", "error", "unnamed", "traceback", "hang", "crash", "broken", "cli")
BAD = ("unnamed", "traceback", "hang", "crash", "broken", "cli")
_SENTINEL = b"previous output, must survive"


@dataclass
class Outcome:
    kind: str
    detail: str = ""


def check_decode(path: str) -> str | None:
    """Read `path` whole and in chunks; None if every invariant holds, else what broke."""
    from evaedge.events import open_events, read_events
    from evaedge.events.limits import MAX_SENSOR_SIDE

    whole = read_events(path)
    with open_events(path) as src:
        w, h = src.width, src.height
        checks = [
            (whole.x.dtype == np.uint16 and whole.y.dtype == np.uint16, "x/y dtype"),
            (whole.t_us.dtype == np.int64 and whole.p.dtype == np.uint8, "t/p dtype"),
            (1 <= w <= MAX_SENSOR_SIDE and 1 <= h <= MAX_SENSOR_SIDE, f"sensor {w}x{h}"),
            (len(whole) == src.num_events, f"{len(whole)} events read, {src.num_events} announced"),
            (bool(np.all(np.diff(whole.t_us) >= 0)), "time decreases"),
            (len(whole) == 0 or int(whole.p.max()) <= 1, "p not in {0, 1}"),
            (len(whole) == 0 or (int(whole.x.max()) < w and int(whole.y.max()) < h), "outside the sensor"),
            (len(whole) == 0 or (src.t_start_us <= int(whole.t_us[0])
                                 and int(whole.t_us[-1]) < src.t_end_us), "outside [t_start, t_end)"),
        ]
        for good, what in checks:
            if not good:
                return what
        span = max(src.t_end_us - src.t_start_us, 1)
        parts = list(src.chunks(span // 5 + 1))
    got = {f: np.concatenate([getattr(c, f) for c in parts]) if parts else np.zeros(0)
           for f in ("x", "y", "t_us", "p")}
    if any(not np.array_equal(got[f], getattr(whole, f)) for f in got):
        return "chunks() differ from the whole read"
    return None


def check_cli(path: str, work: Path) -> str | None:
    """`evaedge convert path OUT` over an existing OUT: exit 0, or exit 1 with one clean line
    naming the file and OUT unchanged; never a temporary file left behind."""
    from typer.testing import CliRunner

    from evaedge.cli import app

    out = work / "out.h5"
    out.write_bytes(_SENTINEL)
    result = CliRunner().invoke(app, ["convert", path, str(out)])
    lines = result.stderr.strip().splitlines()
    errors = [line for line in lines if not line.startswith("warning: ")]
    leftovers = [p.name for p in work.iterdir() if ".tmp-" in p.name]
    if leftovers:
        return f"temporary files left: {leftovers}"
    if result.exit_code == 0:
        return None
    if result.exit_code != 1:
        return f"exit {result.exit_code}: {(result.stderr or repr(result.exception))[-300:]}"
    named = errors and (errors[0].startswith(f"error: {path}: ") or errors[0].startswith(f"error: {out}: "))
    if len(errors) != 1 or not named:  # the input, or the output whose layout cannot hold it
        return f"stderr is not one 'error: {path}: ...' line: {result.stderr[-300:]!r}"
    if out.read_bytes() != _SENTINEL:
        return "the existing output was changed by a failed run"
    return None


def _child(path: str, cli: bool, mem_bytes: int) -> Outcome:
    import warnings

    from evaedge.errors import EvaedgeError

    resource.setrlimit(resource.RLIMIT_AS, (mem_bytes, mem_bytes))
    warnings.simplefilter("ignore")  # TruncatedFileWarning is an expected outcome
    try:
        broken = check_decode(path)
        outcome = Outcome("broken", broken) if broken else Outcome("ok")
    except EvaedgeError as exc:
        outcome = Outcome("error" if str(exc).startswith(path) else "unnamed", str(exc)[:300])
    except MemoryError:
        return Outcome("crash", "MemoryError")
    except Exception as exc:
        where = traceback.extract_tb(exc.__traceback__)[-1]
        return Outcome("traceback", f"{type(exc).__name__}: {str(exc)[:200]} "
                                    f"({Path(where.filename).name}:{where.lineno})")
    if cli and outcome.kind in ("ok", "error"):
        with tempfile.TemporaryDirectory() as work:
            bad = check_cli(path, Path(work))
        if bad:
            return Outcome("cli", bad)
    return outcome


def run_case(path: str | os.PathLike, timeout_s: float = 20.0, mem_bytes: int = 4 << 30,
             cli: bool = False, child=None) -> Outcome:
    """Classify one file in a forked child (memory limit, timeout); `child(path, cli, mem_bytes)`
    -> Outcome does the work there (default: read the file; live.py: serve a stream)."""
    path = os.fspath(path)
    read_fd, write_fd = os.pipe()
    pid = os.fork()
    if pid == 0:  # child: never returns
        code = 0
        try:
            os.close(read_fd)
            outcome = (child or _child)(path, cli, mem_bytes)
            os.write(write_fd, json.dumps([outcome.kind, outcome.detail]).encode()[:60000])
        except BaseException:
            code = 3
        finally:
            os._exit(code)
    os.close(write_fd)
    chunks, deadline = [], time.monotonic() + timeout_s
    try:
        while True:
            left = deadline - time.monotonic()
            if left <= 0 or not select.select([read_fd], [], [], left)[0]:
                os.kill(pid, signal.SIGKILL)
                os.waitpid(pid, 0)
                return Outcome("hang", f"no result after {timeout_s:g} s")
            data = os.read(read_fd, 1 << 16)
            if not data:
                break
            chunks.append(data)
    finally:
        os.close(read_fd)
    _, status = os.waitpid(pid, 0)
    if not chunks:
        how = f"signal {os.WTERMSIG(status)}" if os.WIFSIGNALED(status) else f"exit {os.waitstatus_to_exitcode(status)}"
        return Outcome("crash", f"child died ({how})")
    kind, detail = json.loads(b"".join(chunks))
    return Outcome(kind, detail)


@dataclass
class Report:
    counts: dict[str, Counter] = field(default_factory=dict)
    examples: dict[str, list] = field(default_factory=dict)  # format -> [(class, case, what, detail)]

    def add(self, fmt: str, case: int, what: str, outcome: Outcome, keep: int = 5) -> None:
        self.counts.setdefault(fmt, Counter())[outcome.kind] += 1
        if outcome.kind in BAD:
            found = self.examples.setdefault(fmt, [])
            if len(found) < keep:
                found.append((outcome.kind, case, what, outcome.detail))

    def bad(self) -> int:
        return sum(c[k] for c in self.counts.values() for k in BAD)

    def table(self) -> str:
        lines = ["| format | cases | " + " | ".join(CLASSES) + " |",
                 "|---|---:|" + "---:|" * len(CLASSES)]
        for fmt, c in self.counts.items():
            lines.append(f"| {fmt} | {sum(c.values())} | " + " | ".join(str(c[k]) for k in CLASSES) + " |")
        for fmt, found in self.examples.items():
            for kind, case, what, detail in found:
                lines.append(f"- {fmt} case {case} [{kind}] {what}: {detail}")
        return "\n".join(lines)


def _import_before_forking(cli: bool) -> None:
    """Readers (imported lazily by the registry) and the CLI are imported once here, not in every
    child: a child then only decodes, and a timeout measures the reader, not Python's imports."""
    import importlib

    from evaedge.events.registry import READERS

    for module, _ in READERS.values():
        importlib.import_module(f"evaedge.events.{module}")
    if cli:
        import typer.testing  # noqa: F401

        import evaedge.cli  # noqa: F401


def fuzz(formats, cases: int, seed: int = 0, work: str | os.PathLike | None = None,
         timeout_s: float = 20.0, mem_bytes: int = 4 << 30, cli_every: int = 0,
         real: bool = True, keep_dir: str | os.PathLike | None = None, progress=None,
         shard: tuple[int, int] = (0, 1)) -> Report:
    """`cases` mutated files per format, case i of format f from rng([seed, f, i]) (so any case
    can be rebuilt alone); every cli_every-th case also goes through the CLI. Cases run in
    rounds over the formats (a run stopped early has tried each about equally); shard (k, n)
    takes the cases i with i % n == k, so n processes can share a run."""
    from .mutate import mutate
    from .seeds import FORMATS, make_seeds

    _import_before_forking(cli_every > 0)
    report = Report()
    with tempfile.TemporaryDirectory(prefix="evaedge-fuzz-") as tmp:
        work = Path(work or tmp)
        seeds = make_seeds(work / "seeds", real=real)
        for i in range(shard[0], cases, shard[1]):
            for fmt in formats:
                rng = np.random.default_rng([seed, FORMATS.index(fmt), i])
                seed_path = seeds[fmt][int(rng.integers(0, len(seeds[fmt])))]
                case_path = work / f"case{seed_path.suffix}"
                what = f"{seed_path.name}: " + mutate(fmt, seed_path, case_path, rng)
                cli = bool(cli_every) and i % cli_every == 0
                outcome = run_case(case_path, timeout_s, mem_bytes, cli)
                report.add(fmt, i, what, outcome)
                if keep_dir is not None and outcome.kind in BAD:
                    Path(keep_dir).mkdir(parents=True, exist_ok=True)
                    os.replace(case_path, Path(keep_dir) / f"{fmt}-{i}{seed_path.suffix}")
            if progress is not None:
                progress(i, report)
    return report
