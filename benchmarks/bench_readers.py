"""Decode throughput of every reader, one core (numpy is single-threaded here).

    python benchmarks/bench_readers.py [--repeat 5] [--events 4000000] [--json]
                                       [--evt3-baseline OLD_evt3.py]

Rows: `decode` = the vectorised decoder on words already in memory (EVT 2.0 / 3.0), `read` =
`read_events(path)` from a file in the page cache (format detection, header, the one-pass index
scan, decode; for small files the scan's blocks are cached, so this is one decode). Best of
--repeat runs (and the median, steadier on a shared machine), in CPU seconds of this process
(numpy is single-threaded here). Inputs: the shared real samples where present
(../shared/data/real/) and synthetic files written by evaedge's own writers in a temporary folder:
- evt2.raw (real, 521 k events) and the same events re-encoded as EVT 3.0 (real spatial and
  temporal structure, so the encoder's vectors appear as a sensor would emit them);
- a dense synthetic stream (moving edges: rows of neighbouring pixels firing in the same µs);
- DAT, ECD text, MVSEC hdf5, DSEC h5 and bindump files of --events random events.
--evt3-baseline adds `decode` rows for another copy of evaedge/events/evt3.py (e.g. the previous
version, saved aside), timed in the same run, so a change can be compared on a loaded machine.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from evaedge.events import read_events  # noqa: E402
from evaedge.events.array import EventArray  # noqa: E402
from evaedge.events.evt2 import Evt2State, decode_evt2, encode_evt2  # noqa: E402
from evaedge.events.evt3 import Evt3State, decode_evt3  # noqa: E402
from evaedge.events.evt3_encoder import encode_evt3  # noqa: E402

REAL = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "real"


def cpu_times(fn, repeat: int) -> tuple[float, float]:
    """(best, median) CPU time of the process (numpy runs these on one thread): on a shared
    machine this is closer to the cost on one free core than wall time is."""
    times = []
    for _ in range(repeat):
        t0 = time.process_time()
        fn()
        times.append(time.process_time() - t0)
    return min(times), float(np.median(times))


def timed(n: int, fn, repeat: int) -> dict:
    best, median = cpu_times(fn, repeat)
    return dict(seconds=best, mev_s=n / best / 1e6, median_mev_s=n / median / 1e6)


def dense_edges(n: int, width: int = 1280, height: int = 720, seed: int = 0) -> EventArray:
    """Edges sweeping the sensor: each µs a few rows fire runs of neighbouring pixels."""
    rng = np.random.default_rng(seed)
    runs = n // 8
    t = np.sort(rng.integers(0, n // 20, runs))  # ~20 events per µs
    y = rng.integers(0, height, runs)
    x0 = rng.integers(0, width - 16, runs)
    length = rng.integers(4, 13, runs)
    idx = np.repeat(np.arange(runs), length)
    x = x0[idx] + (np.arange(idx.size) - np.repeat(np.cumsum(length) - length, length))
    p = rng.integers(0, 2, runs)[idx]
    ev = EventArray(x.astype(np.uint16), y[idx].astype(np.uint16), t[idx].astype(np.int64),
                    p.astype(np.uint8), width, height)
    return ev[np.lexsort((ev.x, ev.p, ev.y, ev.t_us))]


def random_events(n: int, width: int = 640, height: int = 480, seed: int = 1) -> EventArray:
    rng = np.random.default_rng(seed)
    return EventArray(rng.integers(0, width, n).astype(np.uint16),
                      rng.integers(0, height, n).astype(np.uint16),
                      np.sort(rng.integers(1_000_000, 1_000_000 + n // 2, n)).astype(np.int64),
                      rng.integers(0, 2, n).astype(np.uint8), width, height)


def load_evt3(path: str):
    """Another copy of the EVT 3.0 module, imported inside evaedge.events (relative imports)."""
    name = "evaedge.events._evt3_baseline"
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


def decode_rows(name: str, ev: EventArray, repeat: int, baseline=None) -> list[dict]:
    """EVT 3.0 carries 24-bit time (wrapping): times start at 0 so the check compares exactly."""
    ev = EventArray(ev.x, ev.y, ev.t_us - ev.t_us[0], ev.p, ev.width, ev.height)
    rows = []
    codecs = [("EVT 2.0", encode_evt2, decode_evt2, Evt2State),
              ("EVT 3.0", encode_evt3, decode_evt3, Evt3State)]
    if baseline is not None:
        codecs.append(("EVT 3.0 baseline", encode_evt3, baseline.decode_evt3, baseline.Evt3State))
    for fmt, enc, dec, state in codecs:
        words = enc(ev.t_us, ev.x, ev.y, ev.p)
        out, _ = dec(words, state())
        assert np.array_equal(out.t_us, ev.t_us) and np.array_equal(out.x, ev.x)
        rows.append(dict(format=fmt, input=name, op="decode", events=len(ev),
                         words_per_event=round(words.size / len(ev), 3),
                         **timed(len(ev), lambda: dec(words, state()), repeat)))
    return rows


def file_rows(tmp: Path, n: int, repeat: int) -> list[dict]:
    from evaedge.events.bindump import write_bindump
    from evaedge.events.dat import write_dat
    from evaedge.events.dsec import write_dsec
    from evaedge.events.ecd import write_ecd
    from evaedge.events.mvsec import write_mvsec
    from evaedge.events.raw import write_raw

    ev = random_events(n)
    dense = dense_edges(n)
    files = {"EVT 3.0 (dense edges)": (tmp / "d3.raw", lambda p: write_raw(p, dense, "3.0")),
             "EVT 2.0 (dense edges)": (tmp / "d2.raw", lambda p: write_raw(p, dense, "2.0")),
             "DAT": (tmp / "r.dat", lambda p: write_dat(p, ev)),
             "DSEC h5": (tmp / "r.h5", lambda p: write_dsec(p, ev)),
             "bindump": (tmp / "r.bin", lambda p: write_bindump(p, ev)),
             "MVSEC hdf5": (tmp / "m.hdf5", lambda p: write_mvsec(p, ev.x, ev.y, ev.t_us / 1e6,
                                                                 ev.p.astype(np.int8) * 2 - 1)),
             "ECD txt": (tmp / "e.txt", lambda p: write_ecd(p, ev[: n // 4]))}
    rows = []
    for fmt, (path, write) in files.items():
        write(path)
        count = len(read_events(path))
        rows.append(dict(format=fmt, input=f"synthetic {path.name}", op="read", events=count,
                         **timed(count, lambda: read_events(path), repeat)))
    return rows


def real_rows(repeat: int) -> list[dict]:
    rows = []
    for fmt, rel in (("EVT 2.0", "prophesee-gen3-evt2-faery/evt2.raw"),
                     ("AEDAT 4.0 (LZ4)", "dvxplorer-aedat4-tonic/sample.aedat4"),
                     ("DAT", "ncars-atis-dat-tonic/sample_ncars.dat")):
        path = REAL / rel
        if path.exists():
            count = len(read_events(path))
            rows.append(dict(format=fmt, input=f"real {path.name}", op="read", events=count,
                             **timed(count, lambda: read_events(path), repeat)))
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--events", type=int, default=4_000_000, help="size of the synthetic inputs")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--evt3-baseline", metavar="PATH", help="another evt3.py to time alongside")
    args = ap.parse_args(argv)
    baseline = load_evt3(args.evt3_baseline) if args.evt3_baseline else None
    rows = real_rows(args.repeat)
    evt2 = REAL / "prophesee-gen3-evt2-faery/evt2.raw"
    if evt2.exists():
        rows += decode_rows("real evt2.raw events", read_events(evt2), args.repeat, baseline)
    rows += decode_rows("dense edges (synthetic)", dense_edges(args.events), args.repeat, baseline)
    with tempfile.TemporaryDirectory() as tmp:
        rows += file_rows(Path(tmp), args.events, args.repeat)
    if args.json:
        json.dump(rows, sys.stdout, indent=1)
        print()
        return 0
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"# best (ms, Mev/s) and median (med) of {args.repeat}, CPU time, {os.cpu_count()} CPUs, "
          f"load average {load:.1f}")
    print(f"{'format':24} {'op':7} {'input':32} {'events':>10} {'w/ev':>5} {'ms':>8} {'Mev/s':>7} "
          f"{'med':>6}")
    for r in rows:
        wpe = f"{r['words_per_event']:.2f}" if "words_per_event" in r else ""
        print(f"{r['format']:24} {r['op']:7} {r['input']:32} {r['events']:>10} {wpe:>5} "
              f"{r['seconds'] * 1e3:8.1f} {r['mev_s']:7.1f} {r['median_mev_s']:6.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
