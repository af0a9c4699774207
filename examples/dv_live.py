"""Flow from a live iniVation camera in Python: dv-processing's NetworkReader into a FlowStream.

DV (or any dv-processing program with a NetworkWriter) serves the camera's events over TCP. This
program connects with dv-processing itself, drains whatever has arrived each time the model is
free (the live policy can only drop to the newest bin it has been given), pushes it into a
FlowStream in live mode and prints, once a second, the frames, the dropped bins and the worst
latency. It stops when the stream ends, on Ctrl-C, or after --seconds. `evaedge run dv://HOST:PORT`
does the same from the command line, with flows.h5 / --viz outputs (docs/live.md).

    pip install '.[live]'
    python examples/dv_live.py 127.0.0.1 7777 --model edge --seconds 30
"""

from __future__ import annotations

import argparse
import time

import dv_processing as dv
import numpy as np

from evaedge.runtime import FlowStream, Runtime, resolve_model_path


def drain(reader) -> np.ndarray | None:
    """Every event batch the reader holds, as one numpy record array (None: nothing came)."""
    parts = []
    while (batch := reader.getNextEventBatch()) is not None:
        if batch.size():
            parts.append(batch.numpy())
    return np.concatenate(parts) if parts else None


class ArrivalClock:
    """Sensor time -> perf_counter time it reached us (the earliest arrival fixes the offset)."""

    def __init__(self):
        self.offset_s = None

    def saw(self, t_us: int) -> None:
        offset = time.perf_counter() - t_us / 1e6
        self.offset_s = offset if self.offset_s is None else min(self.offset_s, offset)

    def delivered_s(self, t_us: int) -> float:
        return self.offset_s + t_us / 1e6


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("host")
    ap.add_argument("port", type=int)
    ap.add_argument("--model", default=None, help="step model: .onnx or an embedded name (edge)")
    ap.add_argument("--seconds", type=float, default=None, help="stop after this much stream time")
    args = ap.parse_args()

    runtime = Runtime(resolve_model_path(args.model))  # the model first: the stream starts now
    reader = dv.io.NetworkReader(args.host, args.port)
    width, height = reader.getEventResolution()
    clock = ArrivalClock()
    stream = FlowStream(runtime, height=height, width=width, live=True, clock=clock.delivered_s)
    print(f"{reader.getCameraName()} {width}x{height} at {args.host}:{args.port}, "
          f"{runtime.contract.tau_us} us bins, live mode")
    frames = worst_s = 0.0
    t_first = next_report = None
    try:
        while reader.isRunning():
            ev = drain(reader)
            if ev is None:
                time.sleep(0.0005)
                continue
            clock.saw(int(ev["timestamp"][-1]))
            t_first = int(ev["timestamp"][0]) if t_first is None else t_first
            next_report = t_first + 1_000_000 if next_report is None else next_report
            for frame in stream.push(ev["x"], ev["y"], ev["timestamp"], ev["polarity"]):
                frames += 1
                worst_s = max(worst_s, frame.latency_s)
            t_last = int(ev["timestamp"][-1])
            if t_last >= next_report:
                print(f"{(t_last - t_first) / 1e6:5.1f} s: {frames:.0f} frames, "
                      f"{stream.dropped_bins} bins dropped, worst latency {worst_s * 1e3:.1f} ms")
                next_report, worst_s = next_report + 1_000_000, 0.0
            if args.seconds is not None and t_last - t_first >= args.seconds * 1e6:
                break
    except KeyboardInterrupt:
        pass
    frames += len(stream.flush())
    print(f"stream over: {frames:.0f} frames, {stream.bins_stepped} bins stepped, "
          f"{stream.dropped_bins} dropped to stay live")


if __name__ == "__main__":
    main()
