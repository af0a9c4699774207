"""read_events against the event-file decoders on PyPI, per format, in one process on one core.

    pip install '.[bench]'      # evt3 (Rust), expelliarmus, dv-processing, aedat, faery
    python benchmarks/bench_decoders_pypi.py [--events 15000000] [--large 40000000] [--rounds 5]
                                             [--dir DIR] [--json]

Inputs, made from the real samples in ../shared/data/real/ (their events repeated back to back,
each copy shifted in time, so the spatial and temporal structure is a sensor's): EVT 3.0, EVT 2.0
and DAT files from evt2.raw (640x480, written by evaedge's encoders: EVT 3 with its vectors), and
an AEDAT 4 file from sample.aedat4 (320x240, LZ4 packets of 1000 events as DV writes them,
behind the sample's own header). The DAT file is an EventCD one (faery reads no other type).
Times start near 0 and stay below 2^24 µs, so every decoder can agree on them.

Each decoder reads the whole file into arrays (what read_events returns). The process is pinned
to one CPU (so multi-threaded decoders get one core too); times are the process's CPU time, in
rounds that run every decoder once each (the order rotates), median of the rounds. The "same"
column compares each decoder's events with read_events': x, y, p and t equal, or how far t is off.
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import struct
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("RAYON_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "tests")]  # fuzz.seeds writes AEDAT 4

from benchmarks.machine import cpu_line  # noqa: E402
from evaedge.events import read_events  # noqa: E402
from evaedge.events.array import EventArray  # noqa: E402
from evaedge.events.dat import write_dat  # noqa: E402
from evaedge.events.raw import write_raw  # noqa: E402
from evaedge.native.library import native_origin  # noqa: E402

REAL = ROOT.parent / "shared" / "data" / "real"
if not REAL.exists():
    REAL = Path("/work/shared/data/real")


def repeated(ev: EventArray, n: int) -> EventArray:
    """The events repeated until n, each copy after the previous one in time, from t = 1000 µs."""
    span = int(ev.t_us[-1] - ev.t_us[0]) + 1
    copies = -(-n // len(ev))
    shift = np.repeat(np.arange(copies, dtype=np.int64) * span, len(ev))[:n]
    tile = lambda a: np.tile(a, copies)[:n]  # noqa: E731
    return EventArray(tile(ev.x), tile(ev.y), tile(ev.t_us - ev.t_us[0]) + shift + 1000, tile(ev.p),
                      ev.width, ev.height)


def make_files(folder: Path, n: int) -> dict[str, Path]:
    from fuzz.seeds import aedat4_bytes

    prophesee = repeated(read_events(REAL / "prophesee-gen3-evt2-faery" / "evt2.raw"), n)
    files = {"EVT 3.0": folder / f"evt3_{n}.raw", "EVT 2.0": folder / f"evt2_{n}.raw",
             "DAT": folder / f"dat_{n}.dat", "AEDAT 4": folder / f"aedat4_{n}.aedat4"}
    if not files["EVT 3.0"].exists():
        write_raw(files["EVT 3.0"], prophesee, "3.0")
    if not files["EVT 2.0"].exists():
        write_raw(files["EVT 2.0"], prophesee, "2.0")
    if not files["DAT"].exists():
        write_dat(files["DAT"], prophesee)
        as_event_cd(files["DAT"])
    del prophesee
    if not files["AEDAT 4"].exists():
        sample = REAL / "dvxplorer-aedat4-tonic" / "sample.aedat4"
        dv = repeated(read_events(sample), n)
        files["AEDAT 4"].write_bytes(with_dv_header(sample, aedat4_bytes(dv, 1, packet_events=1000)))
    return files


def as_event_cd(path: Path) -> None:
    """write_dat's Event2D file as EventCD (type 0x0C, the same records): faery reads only CD."""
    from evaedge.events.prophesee_header import read_header

    data = bytearray(path.read_bytes())
    start = read_header(str(path)).length  # the type byte follows the header
    assert data[start:start + 2] == b"\x00\x08"
    data[start] = 0x0C
    head = bytes(data[:start]).replace(b"containing Event2D", b"containing EventCD", 1)
    path.write_bytes(head + bytes(data[start:]))


def with_dv_header(sample: Path, written: bytes) -> bytes:
    """The packets of `written` behind the real sample's header (DV's own description, which
    dv-processing needs), its file data table position set to -1 (none)."""
    from evaedge.events.aedat4 import MAGIC, _root_table

    def header(data: bytes) -> tuple[bytearray, int]:
        (length,) = struct.unpack_from("<I", data, len(MAGIC))
        return bytearray(data[len(MAGIC) + 4:len(MAGIC) + 4 + length]), len(MAGIC) + 4 + length

    real, _ = header(sample.read_bytes())
    struct.pack_into("<q", real, _root_table(bytes(real), 0, str(sample)).field(1), -1)
    _, packets_at = header(written)
    return MAGIC + struct.pack("<I", len(real)) + bytes(real) + written[packets_at:]


# --- the decoders: path -> (t, x, y, p) arrays -------------------------------------------------

def ours(path):
    ev = read_events(path)
    return ev.t_us, ev.x, ev.y, ev.p


def _fields(a, t="t", p="p"):
    return a[t], a["x"], a["y"], a[p]


def evt3_rust(path):
    import evt3
    ev = evt3.decode_file(str(path))
    return ev.t, ev.x, ev.y, ev.p


def expelliarmus(encoding):
    def read(path):
        from expelliarmus import Wizard
        return _fields(Wizard(encoding=encoding).read(path))
    return read


def faery_(path):
    import faery
    return _fields(faery.events_stream_from_file(str(path)).to_array(), p="on")


def aedat_(path):
    import aedat
    parts = [p["events"] for p in aedat.Decoder(str(path)) if "events" in p]
    return _fields(np.concatenate(parts), p="on")


def dv_processing(path):
    import dv_processing as dv
    rec = dv.io.MonoCameraRecording(str(path))
    parts = []
    while (batch := rec.getNextEventBatch()) is not None:
        parts.append(batch.numpy())
    return _fields(np.concatenate(parts), t="timestamp", p="polarity")


DECODERS = {
    "EVT 3.0": {"evt3 (Rust)": evt3_rust, "expelliarmus": expelliarmus("evt3"), "faery": faery_},
    "EVT 2.0": {"expelliarmus": expelliarmus("evt2"), "faery": faery_},
    "DAT": {"expelliarmus": expelliarmus("dat"), "faery": faery_},
    "AEDAT 4": {"dv-processing": dv_processing, "aedat": aedat_, "faery": faery_},
}
OURS = "evaedge read_events"


def agreement(theirs, mine) -> str:
    if len(theirs[0]) != len(mine[0]):
        return f"{len(theirs[0])} events"
    for name, a, b in zip("txyp", theirs, mine):
        if name != "t" and not np.array_equal(np.asarray(a).astype(np.int64), np.asarray(b).astype(np.int64)):
            return f"{name} differs"
    dt = np.abs(np.asarray(theirs[0]).astype(np.int64) - mine[0])
    return "yes" if not dt.any() else f"t off by up to {int(dt.max())} us"


def cpu_seconds(fn, path) -> float:
    gc.collect()
    t0 = time.process_time()
    out = fn(path)
    seconds = time.process_time() - t0
    del out
    return seconds


def bench_format(fmt: str, path: Path, rounds: int) -> list[dict]:
    decoders = {OURS: ours, **DECODERS[fmt]}
    mine = ours(path)
    n = len(mine[0])
    usable = {}
    rows = {name: dict(format=fmt, decoder=name, file=path.name, events=n, seconds=[]) for name in decoders}
    for name, fn in decoders.items():
        try:
            rows[name]["same"] = "-" if name == OURS else agreement(fn(path), mine)
            usable[name] = fn
        except Exception as exc:  # a decoder that cannot read the file: say so, keep going
            rows[name]["same"] = f"failed: {type(exc).__name__}: {str(exc)[:60]}"
    del mine
    names = list(usable)
    for r in range(rounds):
        for name in names[r % len(names):] + names[:r % len(names)]:
            rows[name]["seconds"].append(cpu_seconds(usable[name], path))
    for row in rows.values():
        if row["seconds"]:
            row["median_s"] = float(np.median(row["seconds"]))
            row["mev_s"] = n / row["median_s"] / 1e6
    return list(rows.values())


def print_table(rows: list[dict]) -> None:
    print(f"| format | file | decoder | M events/s (median) | vs fastest PyPI | same events |")
    print("|---|---|---|---|---|---|")
    for fmt in dict.fromkeys(r["format"] for r in rows):
        for file in dict.fromkeys(r["file"] for r in rows if r["format"] == fmt):
            group = [r for r in rows if r["format"] == fmt and r["file"] == file]
            pypi = max((r.get("mev_s", 0) for r in group if r["decoder"] != OURS), default=0)
            for r in group:
                rate = f"{r['mev_s']:.1f}" if "mev_s" in r else "-"
                ratio = f"{r['mev_s'] / pypi:.2f}x" if "mev_s" in r and pypi else "-"
                print(f"| {fmt} | {r['events'] / 1e6:.1f} M | {r['decoder']} | {rate} | {ratio} | {r['same']} |")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--events", type=int, default=15_000_000)
    ap.add_argument("--large", type=int, default=40_000_000, help="a second, larger set of files (0: none)")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--formats", nargs="*", default=list(DECODERS))
    ap.add_argument("--dir", type=Path, help="keep the input files here (default: a temporary folder)")
    ap.add_argument("--cpu", type=int, default=None, help="the CPU to pin to (default: the last one)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    cpu = args.cpu if args.cpu is not None else max(os.sched_getaffinity(0))
    os.sched_setaffinity(0, {cpu})
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        folder = args.dir or Path(tmp)
        folder.mkdir(parents=True, exist_ok=True)
        for n in [args.events] + ([args.large] if args.large else []):
            files = make_files(folder, n)
            for fmt in args.formats:
                rows += bench_format(fmt, files[fmt], args.rounds)
    if args.json:
        json.dump(rows, sys.stdout, indent=1)
        print()
        return 0
    print(f"# {cpu_line()}; pinned to CPU {cpu}; {args.rounds} interleaved rounds, median CPU time; "
          f"native library: {native_origin()}")
    print_table(rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
