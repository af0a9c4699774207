"""Fuzz the live source (`dv://`): a fake DV server replays the byte stream a real dv-processing
NetworkWriter sent (its IOHeader, then packets {int32 stream id, uint32 size, payload}) with seeded
mutations: flipped bytes, packets that lie about their size, garbage and reordered packets, a
mutated header, stalls and disconnects, mid-packet too. Registered as the kind "live"
(kinds.py); each case runs in the harness's forked child, which serves the case on 127.0.0.1 from a thread and reads it with
DvStream, or with `evaedge convert dv://... OUT` (every cli_every-th case), stopped by SIGTERM
after `budget_s` if the stream has not ended by then. Outcomes as the file kinds: ok (every event
inside the sensor, time non-decreasing, p in {0, 1}; the CLI: exit 0 and OUT complete and
readable), error (one clean line naming the stream), unnamed, traceback, hang, crash, broken
(events that break an invariant, or a CLI output that cannot be read), cli.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from .kinds import Kind, Outcome, register

LIVE_BUDGET_S = 2.0  # a case's stream is stopped (SIGTERM) after this long
_FIXTURES = Path(__file__).resolve().parents[1] / "fixtures"


def capture_stream(recording, extra_args=()) -> tuple[bytes, list[bytes]]:
    """(IOHeader bytes, packets) of what a real NetworkWriter sends for `recording` (each packet:
    its 8-byte header and payload)."""
    sys.path.insert(0, str(_FIXTURES.parent))
    from fixtures.dvserver import start_server

    server, url = start_server(recording, None, "--delay", "0", "--fast", *extra_args)
    port = int(url.rsplit(":", 1)[1])
    data = bytearray()
    with socket.create_connection(("127.0.0.1", port), timeout=30) as s:
        while chunk := s.recv(1 << 16):
            data += chunk
    server.wait(timeout=30)
    (n,) = struct.unpack_from("<I", data, 0)
    header, pos, packets = bytes(data[:4 + n]), 4 + n, []
    while pos + 8 <= len(data):
        (size,) = struct.unpack_from("<I", data, pos + 4)
        packets.append(bytes(data[pos:pos + 8 + size]))
        pos += 8 + size
    return header, packets


def mutate_stream(header: bytes, packets: list[bytes], rng: np.random.Generator) -> tuple[list, str]:
    """A script for the fake server: [("send", hex) | ("stall", s) | ("close",)], and what it did."""
    head, packets = bytearray(header), [bytearray(p) for p in packets]
    done = []
    for _ in range(int(rng.integers(1, 4))):
        kind = str(rng.choice(["flip", "size", "garbage", "reorder", "header", "stream-id",
                               "cut", "stall"], p=[.25, .15, .1, .1, .1, .05, .15, .1]))
        done.append(_EDITS[kind](head, packets, rng))
    script = [("send", bytes(head).hex())]
    stall_at = {int(i) for i in rng.integers(0, len(packets), 2)} if "stall" in " ".join(done) else set()
    for i, p in enumerate(packets):
        if i in stall_at:
            script.append(("stall", float(rng.uniform(0.2, 1.0))))
        script.append(("send", bytes(p).hex()))
    end = str(rng.choice(["close", "hold", "drop"], p=[.6, .2, .2]))  # drop: cut mid-packet
    if end == "drop" and packets:
        script[-1] = ("send", script[-1][1][:2 * int(rng.integers(1, max(2, len(packets[-1]))))])
    script.append(("close",) if end != "hold" else ("stall", 60.0))
    return script, "; ".join(done + [end])


def _flip(head, packets, rng) -> str:
    p = packets[int(rng.integers(0, len(packets)))]
    at = int(rng.integers(8, len(p))) if len(p) > 8 else 0
    p[at] ^= 1 << int(rng.integers(0, 8))
    return f"flip byte {at} of a packet"


def _size(head, packets, rng) -> str:
    i = int(rng.integers(0, len(packets)))
    (size,) = struct.unpack_from("<I", packets[i], 4)
    lie = int(rng.choice([0, size // 2, size + 8, size * 4, 0xFFFFFFFF, 0x7FFFFFFF]))
    struct.pack_into("<I", packets[i], 4, lie)
    return f"packet {i} says {lie} bytes (has {size})"


def _garbage(head, packets, rng) -> str:
    n = int(rng.integers(1, 64))
    body = rng.integers(0, 256, n, dtype=np.uint8).tobytes()
    i = int(rng.integers(0, len(packets) + 1))
    packets.insert(i, bytearray(struct.pack("<iI", 0, n) + body))
    return f"{n} random bytes as packet {i}"


def _reorder(head, packets, rng) -> str:
    i, j = sorted(int(v) for v in rng.integers(0, len(packets), 2))
    packets[i], packets[j] = packets[j], packets[i]
    return f"packets {i} and {j} swapped"


def _header(head, packets, rng) -> str:
    at = int(rng.integers(0, len(head)))
    head[at] = int(rng.integers(0, 256))
    return f"header byte {at} set"


def _stream_id(head, packets, rng) -> str:
    i = int(rng.integers(0, len(packets)))
    struct.pack_into("<i", packets[i], 0, int(rng.choice([1, -1, 7])))
    return f"packet {i} of another stream"


def _cut(head, packets, rng) -> str:
    keep = int(rng.integers(0, len(packets)))
    del packets[keep:]
    return f"disconnect after {keep} packets"


def _stall(head, packets, rng) -> str:
    return "stall"


_EDITS = {"flip": _flip, "size": _size, "garbage": _garbage, "reorder": _reorder, "header": _header,
          "stream-id": _stream_id, "cut": _cut, "stall": _stall}


def _serve_forever(script: list, listener: socket.socket) -> None:
    """The fake DV server (a process of its own: dv-processing's reader holds the GIL while it
    connects): every client gets the script's actions, on a thread each."""
    listener.settimeout(30)
    while True:
        try:
            conn, _ = listener.accept()
        except OSError:
            return
        threading.Thread(target=_play, args=(script, conn), daemon=True).start()


def _play(script: list, conn: socket.socket) -> None:
    try:
        for action in script:
            if action[0] == "send":
                conn.sendall(bytes.fromhex(action[1]))
            elif action[0] == "stall":
                time.sleep(action[1])
            else:
                break
    except OSError:  # the client went away
        pass
    finally:
        conn.close()


@contextlib.contextmanager
def fake_server(script: list):
    """The dv:// URL of a fake server playing `script`, in a forked process while in use."""
    listener = socket.socket()
    listener.bind(("127.0.0.1", 0))
    listener.listen(8)
    url = f"dv://127.0.0.1:{listener.getsockname()[1]}"
    pid = os.fork()
    if pid == 0:
        try:
            _serve_forever(script, listener)
        finally:
            os._exit(0)
    listener.close()
    try:
        yield url
    finally:
        os.kill(pid, signal.SIGKILL)
        os.waitpid(pid, 0)


def check_stream(url: str) -> str | None:
    """Read `url` until it ends (or SIGTERM stops it): None if every invariant holds."""
    from evaedge.events.dvstream import DvStream
    from evaedge.runtime.live_run import StopFlag, record_stream, stop_on_signals

    parts = []
    with stop_on_signals(StopFlag()) as stop, DvStream(url) as src:
        _, error = record_stream(src, parts.append, stop=stop)
        w, h = src.width, src.height
    if error is not None:
        from evaedge.errors import EvaedgeError
        raise EvaedgeError(error)
    for ev in parts:
        if ev.x.dtype != np.uint16 or ev.t_us.dtype != np.int64 or ev.p.dtype != np.uint8:
            return "dtypes"
        if int(ev.x.max()) >= w or int(ev.y.max()) >= h or int(ev.p.max()) > 1:
            return "outside the sensor or p not in {0, 1}"
    t = np.concatenate([ev.t_us for ev in parts]) if parts else np.zeros(0, np.int64)
    return "time decreases" if np.any(np.diff(t) < 0) else None


def check_cli(url: str, work: Path) -> str | None:
    """`evaedge convert URL OUT` (stopped by SIGTERM if still running): exit 0 with OUT readable,
    or exit 1 with one `error: URL: ...` line; never a traceback or a temporary file left."""
    out = work / "live.h5"
    env = dict(os.environ, PYTHONPATH=f"{_FIXTURES.parents[1]}{os.pathsep}{os.environ.get('PYTHONPATH', '')}")
    proc = subprocess.Popen([sys.executable, "-m", "evaedge.cli", "convert", url, str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        _, err = proc.communicate(timeout=LIVE_BUDGET_S + 8)
    except subprocess.TimeoutExpired:
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=20)
    errors = [line for line in err.strip().splitlines() if not line.startswith("warning: ")]
    leftovers = [p.name for p in work.iterdir() if ".tmp-" in p.name]
    if leftovers:
        return f"temporary files left: {leftovers}"
    if proc.returncode == -signal.SIGTERM and not out.exists():
        return None  # stopped while it started, before it wrote anything
    if "Traceback" in err or proc.returncode not in (0, 1):
        return f"exit {proc.returncode}: {err[-300:]!r}"
    if proc.returncode == 1 and (len(errors) != 1 or not errors[0].startswith(f"error: {url}: ")):
        return f"stderr is not one 'error: {url}: ...' line: {err[-300:]!r}"
    if out.exists():
        from evaedge.events import read_events
        read_events(out)  # complete and readable, else this raises
    elif proc.returncode == 0:
        return "exit 0 without an output"
    return None


def _make_seeds(folder: Path, real: bool) -> list[Path]:
    """One seed: what a real NetworkWriter sends for a random 0.05 s recording (its IOHeader and
    packets, as hex in JSON)."""
    from evaedge.synth.recording import random_recording

    folder.mkdir(parents=True, exist_ok=True)
    recording = folder / "live-seed.h5"
    random_recording(recording, height=48, width=64, duration_us=50_000, event_rate=2e5)
    header, packets = capture_stream(recording, ("--packet-ms", "2"))
    seed = folder / "live.json"
    seed.write_text(json.dumps({"header": header.hex(), "packets": [p.hex() for p in packets]}))
    return [seed]


def _mutate(seed: Path, out: Path, rng: np.random.Generator) -> str:
    stream = json.loads(seed.read_text())
    script, what = mutate_stream(bytes.fromhex(stream["header"]),
                                 [bytes.fromhex(p) for p in stream["packets"]], rng)
    out.write_text(json.dumps(script))
    return what


def _check(case: str, cli: bool) -> Outcome:
    """The harness child's check of one case: `case` is the fake server's script (JSON)."""
    script = json.loads(Path(case).read_text())
    with fake_server(script) as url:
        return _classify(url, cli)


def _classify(url: str, cli: bool) -> Outcome:
    from evaedge.errors import EvaedgeError

    if cli:
        with tempfile.TemporaryDirectory() as work:
            bad = check_cli(url, Path(work))
        return Outcome("cli", bad) if bad else Outcome("ok")
    stopper = threading.Timer(LIVE_BUDGET_S, os.kill, (os.getpid(), signal.SIGTERM))
    stopper.start()
    try:
        broken = check_stream(url)
    except EvaedgeError as exc:  # a clean refusal names the stream's URL, not the case file
        return Outcome("error" if str(exc).startswith(url) else "unnamed", str(exc)[:300])
    finally:
        stopper.cancel()
    return Outcome("broken", broken) if broken else Outcome("ok")


def _preload() -> None:
    import evaedge.events.dvstream  # noqa: F401  (imported before forking, as the readers)
    import evaedge.runtime.live_run  # noqa: F401


register(Kind("live", _make_seeds, _mutate, _check, _preload, suffix=lambda seed: ".json"))
