"""Fuzz every input path: seeded mutations of each kind (the eight event-file formats, ROS 2 bags,
ONNX models, and any kind registered in tests/fuzz/kinds.py), each case run in a forked child.

    python benchmarks/fuzz.py --cases 10000 --seed 7 [--kinds evt2,rosbag,onnx] [--cli-every 30]
                              [--timeout 20] [--mem-gib 4] [--keep bad-cases/] [--state run/]
                              [--shard K/N]
    python benchmarks/fuzz.py --summary run/
    python benchmarks/fuzz.py --replay run/

Prints the table of outcomes per kind (ok / error / unnamed / traceback / hang / crash / broken /
cli) and up to five reproducible examples of each failure (case index, mutation). With --state
the run keeps a ledger there: stopped (Ctrl-C, SIGKILL) and started again with the same command
it goes on where it was; N processes with --shard 0/N .. N-1/N share one ledger; --summary prints
the table of everything the ledger holds, with the command and seed; --replay builds the failing
cases of a ledger again and classifies them with the code as it is now (after a fix). Exit
status 1 if any case is not ok or a clean error. The harness is tests/fuzz/ (docs/reliability.md); the test suite runs a
short seeded run of it (tests/test_fuzz.py).
"""

from __future__ import annotations

import argparse
import shlex
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from fuzz.harness import BAD, fuzz, replay  # noqa: E402
from fuzz.kinds import all_kinds  # noqa: E402
from fuzz.ledger import Ledger, SettingsDiffer, read_results, report_of, settings_of  # noqa: E402


def _args():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cases", type=int, default=200, help="mutated inputs per kind")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--kinds", "--formats", default=",".join(all_kinds()),
                    help="comma-separated kinds (default: all)")
    ap.add_argument("--timeout", type=float, default=20.0,
                    help="CPU seconds per case (three times as many of wall time)")
    ap.add_argument("--mem-gib", type=float, default=4.0, help="address-space limit per case")
    ap.add_argument("--cli-every", type=int, default=0, help="also run the CLI on every k-th case")
    ap.add_argument("--no-real", action="store_true", help="only synthetic seeds")
    ap.add_argument("--keep", type=Path, help="copy failing cases here")
    ap.add_argument("--state", type=Path, help="the run's ledger folder (resumable, shared by shards)")
    ap.add_argument("--shard", default="0/1", metavar="K/N", help="this process takes cases i %% N == K")
    ap.add_argument("--progress-every", type=int, default=50, help="a progress line every k rounds")
    ap.add_argument("--summary", type=Path, metavar="STATE", help="print the table of a ledger and exit")
    ap.add_argument("--replay", type=Path, metavar="STATE",
                    help="classify the failing cases of a ledger again (same settings) and exit")
    return ap.parse_args()


def summary(state: Path) -> str:
    """The table of everything in a ledger, with the command that continues it and its seed."""
    settings = settings_of(state)
    results = read_results(state)
    report = report_of(results)
    seconds = sum(r["seconds"] for r in results)
    return "\n".join([f"command: {settings['command']}", f"seed: {settings['seed']}, "
                      f"{settings['timeout_s']:g} s of CPU per case, {len(results)} cases, "
                      f"{seconds / 3600:.2f} h of case time", "", report.table()])


def replay_failures(state: Path) -> int:
    settings = settings_of(state)
    failed = [(r["kind"], r["case"]) for r in read_results(state) if r["class"] in BAD]
    report = replay(failed, settings["seed"], settings["timeout_s"],
                    int(settings["mem_gib"] * (1 << 30)), settings["cli_every"], settings["real"])
    print(f"{len(failed)} failing cases of {state} (seed {settings['seed']}) classified again:")
    print(report.table())
    return 1 if report.bad() else 0


def main() -> int:
    args = _args()
    if args.summary:
        print(summary(args.summary))
        return 0
    if args.replay:
        return replay_failures(args.replay)
    k, n = (int(v) for v in args.shard.split("/"))
    kinds = args.kinds.split(",")
    unknown = sorted(set(kinds) - set(all_kinds()))
    if unknown:
        print(f"error: unknown kinds {unknown}; known: {', '.join(all_kinds())}", file=sys.stderr)
        return 2
    ledger = None
    if args.state:
        command = "python benchmarks/fuzz.py " + shlex.join(
            a for a in sys.argv[1:] if not a.startswith("--shard"))
        settings = dict(seed=args.seed, timeout_s=args.timeout, mem_gib=args.mem_gib,
                        cli_every=args.cli_every, real=not args.no_real, command=command)
        try:
            ledger = Ledger(args.state, settings, (k, n))
        except SettingsDiffer as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
    started, done_before = time.monotonic(), None

    def progress(i, report):
        nonlocal done_before
        done = sum(sum(c.values()) for c in report.counts.values())
        done_before = done if done_before is None else done_before
        if (i // n + 1) % args.progress_every == 0:
            rate = (done - done_before) / max(time.monotonic() - started, 1e-9)
            left = (args.cases // n + 1) * len(kinds) - done
            print(f"  round {i}: {done} cases, {report.bad()} bad, {rate:.2f} cases/s, "
                  f"~{left / max(rate, 1e-9) / 3600:.1f} h left", file=sys.stderr, flush=True)

    try:
        report = fuzz(kinds, args.cases, args.seed, timeout_s=args.timeout,
                      mem_bytes=int(args.mem_gib * (1 << 30)), cli_every=args.cli_every,
                      real=not args.no_real, keep_dir=args.keep, progress=progress, shard=(k, n),
                      ledger=ledger)
    finally:
        if ledger is not None:
            ledger.close()
    print(report.table())
    print(f"{time.monotonic() - started:.0f} s")
    return 1 if report.bad() else 0


if __name__ == "__main__":
    sys.exit(main())
