"""Fuzz the event readers: seeded mutations of every format, each read in a forked child.

    python benchmarks/fuzz.py --cases 10000 --seed 0 [--formats evt2,dsec] [--cli-every 30]
                              [--timeout 20] [--mem-gib 4] [--keep bad-cases/] [--json report.json]
                              [--shard K/N]

`live` fuzzes the dv:// source: a fake DV server sends a real NetworkWriter's stream mutated
(tests/fuzz/live.py). Prints the table of outcomes per format (ok / error / unnamed / traceback / hang / crash /
broken / cli) and up to five reproducible examples of each failure (case index, mutation). Exit
status 1 if any case is not ok or a clean error. The harness is tests/fuzz/ (docs/reliability.md);
the test suite runs a short seeded run of it (tests/test_fuzz.py).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from fuzz.harness import fuzz  # noqa: E402
from fuzz.live import KIND as LIVE, fuzz_live  # noqa: E402
from fuzz.seeds import FORMATS  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cases", type=int, default=200, help="mutated files per format")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--formats", default=",".join(FORMATS + (LIVE,)),
                    help=f"file formats, and {LIVE!r}: mutated dv:// streams from a fake DV server")
    ap.add_argument("--timeout", type=float, default=20.0, help="seconds per case")
    ap.add_argument("--mem-gib", type=float, default=4.0, help="address-space limit per case")
    ap.add_argument("--cli-every", type=int, default=0, help="also run `convert` on every k-th case")
    ap.add_argument("--no-real", action="store_true", help="only synthetic seeds")
    ap.add_argument("--keep", type=Path, help="copy failing cases here")
    ap.add_argument("--json", type=Path, help="write counts and examples as JSON (also while running)")
    ap.add_argument("--shard", default="0/1", metavar="K/N", help="this process takes cases i % N == K")
    args = ap.parse_args()
    started = time.monotonic()

    k, n = (int(v) for v in args.shard.split("/"))

    def save(report) -> None:
        if args.json:
            args.json.write_text(json.dumps({"counts": report.counts, "examples": report.examples,
                                             "seconds": round(time.monotonic() - started)}, indent=1))

    def progress(i, report):
        if (i // n + 1) % 50 == 0:
            done = sum(sum(c.values()) for c in report.counts.values())
            print(f"  {done} cases, {time.monotonic() - started:.0f} s", file=sys.stderr, flush=True)
            save(report)

    formats = args.formats.split(",")
    report = fuzz([f for f in formats if f != LIVE], args.cases, args.seed, timeout_s=args.timeout,
                  mem_bytes=int(args.mem_gib * (1 << 30)), cli_every=args.cli_every,
                  real=not args.no_real, keep_dir=args.keep, progress=progress, shard=(k, n))
    if LIVE in formats:
        fuzz_live(args.cases, args.seed, report, timeout_s=args.timeout,
                  mem_bytes=int(args.mem_gib * (1 << 30)), cli_every=args.cli_every,
                  progress=progress, shard=(k, n))
    print(report.table())
    print(f"{time.monotonic() - started:.0f} s")
    save(report)
    return 1 if report.bad() else 0


if __name__ == "__main__":
    sys.exit(main())
