"""`evaedge run dv://` against a real DV server (issue 30): a dv-processing NetworkWriter on
127.0.0.1 serves a recording looped and time-shifted (the DVXplorer AEDAT 4 sample, its times
compressed to `--rate` events/s and placed on a 346x260 sensor) for `--seconds`; the client is
`evaedge run dv://... --model edge --realtime --stats`. Reports the latency p50/p99 against the
live goal 2τ + 3 × step p50, the worst latency per second (first and last 10 s), the dropped bins,
the client's RSS (its receiver process included) at 10 s and its peak at the end, and the machine
load. Then `--stops` runs whose server is killed at a random moment: every output must be complete
and readable, exit 0, no traceback, no temporary file left.

    nice -n 10 python benchmarks/bench_live_stream.py --seconds 60 --rate 1e6 --stops 20
"""

from __future__ import annotations

import argparse
import json
import os
import random
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import lz4.frame
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from fixtures.dvserver import STREAMING, start_server  # noqa: E402

from evaedge.events import read_events  # noqa: E402
from evaedge.events.aedat4 import Aedat4Reader  # noqa: E402
from evaedge.io.flowio import read_flow_file  # noqa: E402

SAMPLE = ROOT.parent / "shared" / "data" / "real" / "dvxplorer-aedat4-tonic" / "sample.aedat4"
WIDTH, HEIGHT = 346, 260
PACKET_EVENTS = 2000


def looped_aedat4(out: Path, seconds: float, rate: float) -> int:
    """The sample's events, times scaled to `rate` events/s, shifted to (13, 10) of a 346x260
    sensor and looped for `seconds`, as an AEDAT 4 file dv-processing reads (the sample's own
    header with the new size and no file data table; LZ4 packets). Returns the event count."""
    head = Aedat4Reader(SAMPLE)
    header = bytearray(SAMPLE.read_bytes()[:head._data_start])
    table = struct.pack("<q", head.file_data_position)
    assert header.count(table) == 1, "cannot find the file data table's position in the header"
    header[header.index(table):header.index(table) + 8] = struct.pack("<q", -1)
    for old, new in ((b'"sizeX" type="int">320<', b'"sizeX" type="int">346<'),
                     (b'"sizeY" type="int">240<', b'"sizeY" type="int">260<')):
        assert header.count(old) == 1
        header[header.index(old):header.index(old) + len(old)] = new
    ev = read_events(SAMPLE)
    scale = len(ev) / rate / ((ev.t_us[-1] - ev.t_us[0]) / 1e6)
    t_loop = np.round((ev.t_us - ev.t_us[0]) * scale).astype(np.int64)
    loop_us = int(t_loop[-1]) + 1
    rec = np.zeros(len(ev), [("t", "<i8"), ("x", "<i2"), ("y", "<i2"), ("on", "u1"), ("_", "V3")])
    rec["x"], rec["y"], rec["on"] = ev.x + 13, ev.y + 10, ev.p
    t0, count = int(ev.t_us[0]), 0
    with open(out, "wb") as f:
        f.write(header)
        for k in range(int(seconds * 1e6 / loop_us) + 1):
            rec["t"] = t0 + k * loop_us + t_loop
            for i in range(0, len(rec), PACKET_EVENTS):
                f.write(_packet(rec[i:i + PACKET_EVENTS]))
            count += len(rec)
    return count


def _packet(part: np.ndarray) -> bytes:
    """One EVTS packet: {int32 stream 0, uint32 size, LZ4(size-prefixed EventPacket flatbuffer)}."""
    body = (struct.pack("<I4s", 16, b"EVTS") + struct.pack("<3H", 6, 8, 4) + b"\0" * 2
            + struct.pack("<iI", 8, 8) + b"\0" * 4 + struct.pack("<I", len(part)) + part.tobytes())
    payload = lz4.frame.compress(struct.pack("<I", len(body)) + body)
    return struct.pack("<iI", 0, len(payload)) + payload


def rss_kb(pid: int) -> int:
    """Resident memory of `pid` and its children (the receiver process), in kB."""
    total = 0
    for p in [pid, *_children(pid)]:
        try:
            text = Path(f"/proc/{p}/status").read_text()
        except OSError:
            continue
        total += int(text.split("VmRSS:")[1].split()[0]) if "VmRSS:" in text else 0
    return total


def _children(pid: int) -> list[int]:
    try:
        return [int(c) for c in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]
    except OSError:
        return []


def live_run(url: str, out: Path, stats: Path, seconds: float, model: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "evaedge.cli", "run", url, "--model", model,
                             "--realtime", "--stats", str(stats), "-o", str(out), "--duration",
                             f"{seconds}s", "--wait", "20s"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def long_run(rec: Path, work: Path, seconds: float, model: str) -> dict:
    server, url = start_server(rec, None, "--aedat4", "--delay", "2")
    client = live_run(url, work / "flows.h5", work / "stats.json", seconds, model)
    assert server.stdout.readline().strip() == STREAMING
    t0, samples = time.monotonic(), []
    while client.poll() is None:
        samples.append((time.monotonic() - t0, rss_kb(client.pid)))
        time.sleep(0.5)
    out, err = client.communicate()
    server.kill()
    if client.returncode != 0:
        raise SystemExit(f"live run failed ({client.returncode}): {err[-2000:]}")
    stats = json.loads((work / "stats.json").read_text())
    rss_10 = max(r for t, r in samples if t <= 10.0)
    return {"stats": stats, "summary": out, "rss_10s_mb": rss_10 / 1024,
            "rss_peak_mb": max(r for _, r in samples) / 1024}


def stop_runs(rec: Path, work: Path, runs: int, model: str, seed: int) -> list[str]:
    """Kill the server at a random moment of a 6 s stream; what went wrong, per run."""
    rng, problems = random.Random(seed), []
    for k in range(runs):
        folder = work / f"stop{k}"
        folder.mkdir()
        server, url = start_server(rec, None, "--aedat4", "--delay", "2")
        client = live_run(url, folder / "flows.h5", folder / "stats.json", 30, model)
        assert server.stdout.readline().strip() == STREAMING
        time.sleep(rng.uniform(0.3, 6.0))
        server.kill()
        out, err = client.communicate(timeout=120)
        left = [p.name for p in folder.iterdir() if ".tmp" in p.name or p.name.startswith(".")]
        problem = None
        if client.returncode != 0 or "Traceback" in err:
            problem = f"exit {client.returncode}: {err[-300:]!r}"
        elif left:
            problem = f"temporary files left: {left}"
        elif "the stream ended" not in out:
            problem = f"summary does not say the stream ended: {out[-300:]!r}"
        else:
            try:
                read_flow_file(folder / "flows.h5")
            except Exception as exc:  # noqa: BLE001
                problem = f"output unreadable: {exc}"
        problems.append(problem)
        print(f"  stop {k + 1}/{runs}: {problem or 'ok'}", flush=True)
    return problems


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--rate", type=float, default=1e6, help="events per second")
    ap.add_argument("--model", default="edge")
    ap.add_argument("--stops", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="evaedge-live-bench-") as tmp:
        work = Path(tmp)
        rec = work / "looped.aedat4"
        n = looped_aedat4(rec, args.seconds + 5, args.rate)
        print(f"{rec.name}: {n} events, {WIDTH}x{HEIGHT}, {args.rate:g} ev/s; load {os.getloadavg()}")
        run = long_run(rec, work, args.seconds, args.model)
        st, lat = run["stats"], run["stats"]["latency_ms"] or {}
        goal = 2 * st["tau_us"] / 1e3 + 3 * st["step_ms"]["p50"] if st["step_ms"] else None
        per_s = [v for v in lat.get("max_per_second", []) if v is not None]
        first = max(per_s[:10]) if per_s else None
        last = max(per_s[-10:]) if per_s else None
        print(run["summary"].strip())
        print(json.dumps({"latency_p50_ms": lat.get("p50"), "latency_p99_ms": lat.get("p99"),
                          "goal_ms": goal, "p99_within_goal": bool(lat) and lat["p99"] <= goal,
                          "step_p50_ms": (st["step_ms"] or {}).get("p50"),
                          "worst_first_10s_ms": first, "worst_last_10s_ms": last,
                          "flat": per_s != [] and last <= 1.2 * first,
                          "dropped_bins": st["dropped_bins"], "bins_total": st["bins_total"],
                          "frames": st["frames"], "rss_10s_mb": run["rss_10s_mb"],
                          "rss_peak_mb": run["rss_peak_mb"],
                          "rss_within_10pct": run["rss_peak_mb"] <= 1.1 * run["rss_10s_mb"],
                          "load_after": os.getloadavg()}, indent=1))
        if args.stops:
            problems = stop_runs(rec, work, args.stops, args.model, args.seed)
            bad = [p for p in problems if p]
            print(f"server stopped mid-stream {len(problems)} times: {len(problems) - len(bad)} clean"
                  + "".join(f"\n  {p}" for p in bad) + f"; load {os.getloadavg()}")


if __name__ == "__main__":
    main()
