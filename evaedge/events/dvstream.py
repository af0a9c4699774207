"""A live event stream from a DV server (iniVation's DV software or a dv-processing NetworkWriter):
the DV network protocol (AEDAT 4 event packets over TCP), read with dv-processing's NetworkReader.

`DvStream("dv://HOST:PORT")` connects (or keeps trying for `wait_s`), takes the sensor size from the
stream's description and receives from then on in a process of its own (events/dvreceiver.py: the
NetworkReader can block holding the GIL and aborts on a packet it cannot parse; either ends only
that process, and the stream ends with what came before). A thread here takes what the receiver
forwards as it comes (also while the caller loads its model). `poll()` hands out what has arrived
as one EventArray (everything that arrived while the caller was busy, as the live policy needs), `ended`
turns true once the server has closed the stream. It is EventSource-like: `path`, `width`,
`height`, `t_start_us` / `t_end_us` / `num_events` of what has arrived so far, and `read(t0, t1)`
over the last RETAIN_US of it (what `--viz` draws a window with). dv-processing is the `[live]`
extra, imported when a stream is opened.
"""

from __future__ import annotations

import json
import re
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
from collections import deque

import numpy as np

from evaedge.errors import EvaedgeError, install_hint
from evaedge.events.array import EventArray
from evaedge.events.dvreceiver import FAILED, RECORD_BYTES
from evaedge.events.limits import check_event_times, check_sensor_size
from evaedge.events.source import EventSource

SCHEME = "dv://"
RETAIN_US = 1_000_000  # events kept for read() (--viz draws a window's): more than any window
RETRY_S = 0.2  # between connection attempts with wait_s
CONNECT_TIMEOUT_S = 10.0  # for the server's stream header once it has accepted
MAX_HEADER_BYTES = 1 << 20  # a stream header (its XML description) is a few kB
POLL_PAUSE_S = 0.01  # wait(): the longest sleep between looks when nothing has come
DV_EVENT = np.dtype({"names": ["timestamp", "x", "y", "polarity"],
                     "formats": ["<i8", "<i2", "<i2", "i1"], "offsets": [0, 8, 10, 12],
                     "itemsize": RECORD_BYTES})  # EventStore.numpy()'s records
_URL = re.compile(r"^dv://(?P<host>[^:/\s]+|\[[0-9a-fA-F:.]+\]):(?P<port>[0-9]{1,5})/?$")


def is_stream_url(text) -> bool:
    """True for a `dv://...` argument (a live stream, not a file)."""
    return str(text).startswith(SCHEME)


def parse_url(url: str) -> tuple[str, int]:
    """"dv://127.0.0.1:7777" -> ("127.0.0.1", 7777); EvaedgeError for anything else."""
    m = _URL.match(url)
    if not m or not 1 <= int(m["port"]) <= 65535:
        raise EvaedgeError(f"{url}: expected dv://HOST:PORT (a DV server's event output, e.g. "
                           f"dv://127.0.0.1:7777)")
    return m["host"].strip("[]"), int(m["port"])


def _check_dv_processing(url: str) -> None:
    try:
        import dv_processing  # noqa: F401  (lazy: the [live] extra; the receiver process uses it)
    except ImportError:
        raise EvaedgeError(f"{url}: live streams need dv-processing: {install_hint('live')}") \
            from None


class DvStream(EventSource):
    """An open DV network event stream (module notes)."""

    def __init__(self, url: str, wait_s: float = 0.0):
        self.path = url
        host, port = parse_url(url)
        _check_dv_processing(url)
        self._receiver, info = _connect(url, host, port, wait_s)
        self.width, self.height = check_sensor_size(url, info["width"], info["height"],
                                                    "stream's description")
        self.camera = info.get("camera", "")
        self.t_start_us = self.t_end_us = 0
        self.num_events = 0
        self._recent: deque[EventArray] = deque()
        self._last_t_us: int | None = None

    @property
    def ended(self) -> bool:
        """The server has closed the stream and everything it sent has been polled."""
        return self._receiver.done.is_set() and not self._receiver.arrived

    def poll(self) -> EventArray:
        """Everything that has arrived since the last poll (maybe nothing), in time order; an
        EvaedgeError for a packet the reader could not parse or events off the sensor."""
        records = self._receiver.take()
        if not records and self._receiver.error is not None and self._receiver.done.is_set():
            raise EvaedgeError(f"{self.path}: the DV reader stopped ({self._receiver.error})")
        events = EventArray.concatenate([self._checked(r) for r in records], self.width,
                                        self.height)
        if len(events):
            self._remember(events)
        return events

    def keep_recent(self, span_us: int | None) -> None:
        """Live: keep at most `span_us` of events waiting (the oldest packets go, counted in
        `dropped_events`), so a consumer slower than the camera neither grows without bound nor
        works on stale events; take_gap() then says the events before it were cut."""
        self._receiver.span_us = span_us

    def take_gap(self) -> bool:
        """Whether packets were dropped (keep_recent) since the last call."""
        return self._receiver.take_gap()

    @property
    def dropped_events(self) -> int:
        return self._receiver.dropped_events

    def wait(self, timeout_s: float) -> EventArray:
        """poll() until events arrive, the stream ends or `timeout_s` has passed."""
        deadline = time.monotonic() + timeout_s
        while True:
            events = self.poll()
            if len(events) or self.ended or time.monotonic() >= deadline:
                return events
            self._receiver.wake.wait(max(0.0, min(POLL_PAUSE_S, deadline - time.monotonic())))
            self._receiver.wake.clear()

    def read(self, t0_us: int, t1_us: int) -> EventArray:
        """Events with t0 <= t < t1 among the last RETAIN_US received."""
        parts = [a.time_slice(t0_us, t1_us) for a in self._recent
                 if len(a) and a.t_us[-1] >= t0_us and a.t_us[0] < t1_us]
        return EventArray.concatenate(parts, self.width, self.height)

    def close(self) -> None:
        self._receiver.stop()

    # -- internals -------------------------------------------------------------------------
    def _checked(self, rec: np.ndarray) -> EventArray:
        """A packet as an EventArray: coordinates inside the declared sensor, times in range."""
        x, y = rec["x"], rec["y"]
        if x.min() < 0 or y.min() < 0 or x.max() >= self.width or y.max() >= self.height:
            raise EvaedgeError(f"{self.path}: events outside the {self.width}x{self.height} sensor "
                               f"the stream declares (x {x.min()}..{x.max()}, "
                               f"y {y.min()}..{y.max()})")
        t = rec["timestamp"].astype(np.int64)
        check_event_times(self.path, np.sort(t[[0, -1]]), "a packet")
        back = np.flatnonzero(np.diff(t) < 0)
        before = self._last_t_us if self._last_t_us is not None else int(t[0])
        if back.size or t[0] < before:
            at, prev = (int(t[back[0] + 1]), int(t[back[0]])) if back.size else (int(t[0]), before)
            raise EvaedgeError(f"{self.path}: event time goes backwards ({at} us after {prev} us)")
        self._last_t_us = int(t[-1])
        return EventArray(x.astype(np.uint16), y.astype(np.uint16), t,
                          (rec["polarity"] != 0).astype(np.uint8), self.width, self.height)

    def _remember(self, events: EventArray) -> None:
        if not self.num_events:
            self.t_start_us = int(events.t_us[0])
        self.num_events += len(events)
        self.t_end_us = int(events.t_us[-1]) + 1
        self._recent.append(events)
        while self._recent and self._recent[0].t_us[-1] < self.t_end_us - RETAIN_US:
            self._recent.popleft()


class _Receiver:
    """The receiver process (events/dvreceiver.py) and the thread that takes its events."""

    def __init__(self, host: str, port: int):
        self.arrived: deque[np.ndarray] = deque()
        self.span_us: int | None = None  # DvStream.keep_recent
        self.dropped_events = 0
        self._gap = False
        self.error: str | None = None
        self.done, self.wake = threading.Event(), threading.Event()
        self._lock = threading.Lock()
        self._proc = subprocess.Popen([sys.executable, "-m", "evaedge.events.dvreceiver", host,
                                       str(port)], stdin=subprocess.DEVNULL,
                                      stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                      start_new_session=True)  # Ctrl-C is for us, not for it
        self._thread: threading.Thread | None = None

    def start(self, url: str) -> dict:
        """The receiver's first line (sensor size, camera) once it is connected; then the thread
        takes over its output."""
        first = _line_within(self._proc.stdout, CONNECT_TIMEOUT_S)
        if first is None:
            self.stop()
            raise EvaedgeError(f"{url}: the DV reader did not connect within "
                               f"{CONNECT_TIMEOUT_S:g} s")
        info = json.loads(first or b'{"error": "the DV reader ended at once"}')
        if "error" in info:
            self.stop()
            return info
        self._thread = threading.Thread(target=self._run, name="dv-receiver", daemon=True)
        self._thread.start()
        return info

    def take(self) -> list[np.ndarray]:
        with self._lock:
            records, self.arrived = list(self.arrived), deque()
        return records

    def take_gap(self) -> bool:
        with self._lock:
            gap, self._gap = self._gap, False
        return gap

    def _add(self, records: np.ndarray) -> None:
        with self._lock:
            self.arrived.append(records)
            if self.span_us is None:
                return
            newest = int(records["timestamp"][-1])
            while len(self.arrived) > 1 and int(self.arrived[0]["timestamp"][-1]) < newest - self.span_us:
                self.dropped_events += len(self.arrived.popleft())
                self._gap = True

    def stop(self) -> None:
        if self._proc.poll() is None:
            self._proc.kill()
        self._proc.wait()
        if self._thread is not None:
            self._thread.join(timeout=5)
        for pipe in (self._proc.stdout, self._proc.stderr):
            pipe.close()

    def _run(self) -> None:
        pipe = self._proc.stdout
        try:
            while (head := pipe.read(4)) and len(head) == 4:
                (n,) = struct.unpack("<I", head)
                if n == FAILED:
                    self.error = json.loads(pipe.readline() or b"{}").get("error", "failed")
                    break
                data = pipe.read(n * RECORD_BYTES)
                if len(data) < n * RECORD_BYTES:
                    break
                self._add(np.frombuffer(data, DV_EVENT))
                self.wake.set()
        except (OSError, ValueError):  # the pipe closed under us: stop() ran
            pass
        finally:
            if self.error is None and self._proc.wait() not in (0, -signal.SIGKILL):
                tail = self._proc.stderr.read()[-300:].decode("utf-8", "replace").strip()
                self.error = tail.splitlines()[-1] if tail else f"exit {self._proc.returncode}"
            self.done.set()
            self.wake.set()


def _line_within(pipe, timeout_s: float) -> bytes | None:
    """One line from `pipe`, None if none came within timeout_s."""
    got: list[bytes] = []
    reader = threading.Thread(target=lambda: got.append(pipe.readline()), daemon=True)
    reader.start()
    reader.join(timeout_s)
    return got[0] if got else None


def _connect(url: str, host: str, port: int, wait_s: float) -> tuple[_Receiver, dict]:
    """A receiver connected to the server, retrying for wait_s; one clear line when no server
    answers."""
    deadline = time.monotonic() + max(0.0, wait_s)
    while True:
        try:
            _probe_header(url, host, port)
            receiver = _Receiver(host, port)
            info = receiver.start(url)
            if "error" not in info:
                return receiver, info
            if "refused" not in info["error"].lower():
                raise EvaedgeError(f"{url}: not a DV event stream ({_reason_text(info['error'])})")
            reason = "Connection refused"
        except ConnectionRefusedError as exc:
            reason = _reason(exc)
        if time.monotonic() >= deadline:
            waited = f" after waiting {wait_s:g} s" if wait_s > 0 else ""
            raise EvaedgeError(f"{url}: no DV server answers{waited} ({reason}); "
                               f"start one, or pass --wait 10s to keep trying")
        time.sleep(RETRY_S)


def _probe_header(url: str, host: str, port: int) -> None:
    """Read the stream's header (uint32 length + an IOHeader flatbuffer) on a connection of our
    own first: NetworkReader reads it in C++ without a timeout and holding the GIL, so a server
    that accepts but sends no header would block the whole program, Ctrl-C included."""
    try:
        with socket.create_connection((host, port), timeout=CONNECT_TIMEOUT_S) as sock:
            head = _recv_exactly(sock, 4, url)
            (length,) = struct.unpack("<I", head)
            if not 8 <= length <= MAX_HEADER_BYTES:
                raise EvaedgeError(f"{url}: not a DV event stream (a header of {length} bytes)")
            header = _recv_exactly(sock, length, url)
    except socket.timeout:
        raise EvaedgeError(f"{url}: the server accepted the connection but sent no DV stream "
                           f"header within {CONNECT_TIMEOUT_S:g} s") from None
    except OSError as exc:
        if isinstance(exc, ConnectionRefusedError):
            raise
        raise EvaedgeError(f"{url}: cannot connect ({exc.strerror or exc})") from None
    if header[4:8] != b"IOHE":
        raise EvaedgeError(f"{url}: not a DV event stream (its header is no IOHeader)")


def _recv_exactly(sock, n: int, url: str) -> bytes:
    data = bytearray()
    while len(data) < n:
        chunk = sock.recv(n - len(data))
        if not chunk:
            raise EvaedgeError(f"{url}: the server closed the connection inside the stream header")
        data += chunk
    return bytes(data)


def _reason(exc: Exception) -> str:
    if isinstance(exc, OSError) and exc.strerror:
        return exc.strerror
    return _reason_text(str(exc) or type(exc).__name__)


def _reason_text(text: str) -> str:
    """'Connection refused' out of boost's long message."""
    m = re.search(r":\s*([^\[]+?)\s*\[", text)
    return (m.group(1) if m else text.splitlines()[0] if text else "").strip()
