"""Peak memory of read_events against the arrays it returns, each file in a fresh process.

    python benchmarks/bench_read_memory.py FILE [FILE ...]

Per file: the growth of the process's peak RSS over the read (ru_maxrss after the imports, then
after read_events) and tracemalloc's peak (numpy's allocations), each divided by the bytes of the
returned x, y, t_us, p. Goal: <= 1.2x (one decode straight into columns allocated once).
"""

from __future__ import annotations

import subprocess
import sys

_MEASURE = """
import resource, sys, tracemalloc
from evaedge.events import read_events
import evaedge.events.aedat4, evaedge.events.dat, evaedge.events.raw  # imported before the baseline
before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
tracemalloc.start()
ev = read_events(sys.argv[1])
traced = tracemalloc.get_traced_memory()[1]
tracemalloc.stop()
grown = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024 - before
out = ev.x.nbytes + ev.y.nbytes + ev.t_us.nbytes + ev.p.nbytes
print(f"{sys.argv[1]}: {len(ev)} events, {out / 2**20:.0f} MiB of arrays, peak RSS growth "
      f"{grown / out:.3f}x, traced peak {traced / out:.3f}x")
"""


def main(argv=None) -> int:
    paths = sys.argv[1:] if argv is None else argv
    if not paths or paths[0] in ("-h", "--help"):
        print(__doc__)
        return 0 if paths else 2
    for path in paths:
        subprocess.run([sys.executable, "-c", _MEASURE, path], check=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
