"""The DV stream receiver: a process of its own that reads a DV server with dv-processing's
NetworkReader and forwards the events to its parent (events/dvstream.py) on stdout.

Why a process: NetworkReader blocks in C++ holding the GIL while a packet is incomplete (a stalled
server would freeze the whole program, Ctrl-C included), and a packet it cannot parse ends in
std::terminate (an abort, not an exception). Here either only ends this process; the parent sees
its pipe close, keeps what came before and says why the stream ended.

    python -m evaedge.events.dvreceiver HOST PORT

Protocol on stdout: one JSON line {"width", "height", "camera"} or {"error"}; then messages of a
uint32 event count n and n DV event records (int64 timestamp, int16 x, int16 y, int8 polarity,
padded to 16 bytes, as EventStore.numpy() gives them); a final count 0xFFFFFFFF and a JSON line
{"error"} if the reader failed. The process ignores SIGINT (the parent decides when to stop) and
exits when its parent goes.
"""

from __future__ import annotations

import json
import os
import signal
import struct
import sys
import time

FAILED = 0xFFFFFFFF
IDLE_S = 0.0005  # pause when nothing has come
RECORD_BYTES = 16


def main(host: str, port: int) -> int:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    out, parent = sys.stdout.buffer, os.getppid()
    try:
        import dv_processing as dv

        reader = dv.io.NetworkReader(host, port)
        if not reader.isEventStreamAvailable():
            return _fail_at_start(out, "the DV server sends no event stream (frames or IMU only?)")
        width, height = reader.getEventResolution()
        _line(out, {"width": int(width), "height": int(height), "camera": reader.getCameraName()})
    except Exception as exc:  # noqa: BLE001  (whatever the reader says goes to the parent)
        return _fail_at_start(out, str(exc) or type(exc).__name__)
    try:
        while os.getppid() == parent:
            batch = reader.getNextEventBatch()
            if batch is None:
                if not reader.isRunning():
                    break
                time.sleep(IDLE_S)
            elif batch.size():
                records = batch.numpy()
                out.write(struct.pack("<I", len(records)) + records.tobytes())
                out.flush()
    except BrokenPipeError:  # the parent has gone
        return 0
    except Exception as exc:  # noqa: BLE001
        out.write(struct.pack("<I", FAILED))
        _line(out, {"error": str(exc)[:300] or type(exc).__name__})
    out.flush()
    os._exit(0)  # the reader's destructor can hang once the server has gone


def _line(out, doc: dict) -> None:
    out.write(json.dumps(doc).encode() + b"\n")
    out.flush()


def _fail_at_start(out, message: str) -> int:
    _line(out, {"error": message})
    return 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1], int(sys.argv[2])))
