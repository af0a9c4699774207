"""Embed evaedge in a Python program: a FlowStream fed by a live event source.

A camera driver typically hands over event packets from its own thread (a callback every ~1 ms).
Here `SimulatedCamera` plays that role: it replays a synthetic recording in real time from a
thread and puts packets on a queue. The main loop takes packets off the queue, pushes them into
the FlowStream and gets a flow frame every τ; when the queue stays empty (a quiet sensor) it tells
the stream that time has passed with `advance_to`, so the bins still come out on time.

    python examples/live_stream.py                       # the embedded default model
    python examples/live_stream.py --model tiny.onnx --seconds 1 --height 128 --width 160
"""

from __future__ import annotations

import argparse
import queue
import threading
import time

import numpy as np

from evaedge.events.synth import generate
from evaedge.runtime import FlowStream, Runtime, resolve_model_path


class SimulatedCamera:
    """Replays events in (scaled) real time from a thread, in packets of `packet_us`."""

    def __init__(self, events, packet_us: int = 1000, speed: float = 1.0):
        self.events, self.packet_us, self.speed = events, packet_us, speed
        self.packets: queue.Queue = queue.Queue(maxsize=1000)
        self.done = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def start(self) -> "SimulatedCamera":
        self._thread.start()
        return self

    def _run(self) -> None:
        ev, t = self.events, self.events.t_us
        start_wall, t0 = time.perf_counter(), int(t[0])
        edges = np.arange(t0, int(t[-1]) + self.packet_us + 1, self.packet_us)
        cuts = np.searchsorted(t, edges)
        for k in range(len(edges) - 1):
            due = start_wall + (edges[k + 1] - t0) / 1e6 / self.speed  # packet complete
            time.sleep(max(0.0, due - time.perf_counter()))
            lo, hi = cuts[k], cuts[k + 1]
            self.packets.put((int(edges[k + 1]), ev[lo:hi], time.perf_counter()))
        self.done.set()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--model", default=None, help="step model (.onnx); default: the embedded one")
    ap.add_argument("--seconds", type=float, default=0.5, help="length of the simulated stream")
    ap.add_argument("--speed", type=float, default=1.0, help="playback speed (1 = real time)")
    ap.add_argument("--height", type=int, default=240, help="sensor height (dynamic models)")
    ap.add_argument("--width", type=int, default=320, help="sensor width (dynamic models)")
    args = ap.parse_args()

    runtime = Runtime(resolve_model_path(args.model))
    c = runtime.contract
    height, width = (c.height, c.width) if not c.dynamic else (args.height, args.width)
    rec = generate(seconds=args.seconds, height=height, width=width, seed=5, motion="rotation",
                   tau_us=c.tau_us, bins=c.bins_per_window, gt="none")
    print(f"{runtime}: {len(rec.events)} events over {args.seconds} s at {width}x{height}")

    # 1. one FlowStream per camera: it owns the UVG builder and the recurrent state
    stream = FlowStream(runtime, t0_us=int(rec.events.t_us[0]), height=height, width=width)
    camera = SimulatedCamera(rec.events, speed=args.speed).start()
    frames, latencies = 0, []
    while not (camera.done.is_set() and camera.packets.empty()):
        try:
            packet_end_us, packet, arrived = camera.packets.get(timeout=0.002)
        except queue.Empty:
            continue
        # 2. push each packet as it arrives; 3. a quiet packet still moves time forward
        out = stream.push(packet.x, packet.y, packet.t_us, packet.p) if len(packet) else []
        out += stream.advance_to(packet_end_us)
        for frame in out:  # 4. a frame every τ: flow from frame.window_start_us to frame.t_us
            frames += 1
            # from the packet holding the bin's last event reaching us (queue wait included)
            latencies.append(time.perf_counter() - arrived)
            if frame.bin_index == stream.bins - 1:
                speed = np.hypot(frame.flow[0], frame.flow[1]).mean()
                print(f"  window {frame.window_start_us}..{frame.t_us} us: mean |flow| "
                      f"{speed:.2f} px, latency {latencies[-1] * 1e3:.1f} ms, queue "
                      f"{camera.packets.qsize()} packets")
    for frame in stream.flush():  # 5. end of stream (also resets the state)
        frames += 1
    lat = np.array(latencies) * 1e3
    print(f"{frames} frames; latency after a bin's last event p50 {np.median(lat):.1f} ms, "
          f"p99 {np.percentile(lat, 99):.1f} ms (the queue grows if a step is slower than τ: "
          f"use --speed < 1 or a smaller model)")


if __name__ == "__main__":
    main()
