"""Embed evaedge in a Python program: a FlowStream fed by a live event source.

A camera driver typically hands over event packets from its own thread (a callback every ~1 ms).
Here `SimulatedCamera` plays that role: it replays a synthetic recording in real time from a
thread and puts packets on a queue. The main loop drains the queue (everything that arrived while
the model was busy), pushes it into the FlowStream in one go and gets a flow frame every τ; it
also tells the stream how far time has got with `advance_to`, so bins come out on a quiet sensor.

The stream runs in live mode: when the model is slower than τ it drops to the newest bin and
starts a new window there instead of queueing, so the latency stays flat (without `live=True` it
grows without bound on a slow model; try --queue to see it). `clock=camera.delivered_s` dates each
bin's completion from when the camera delivered it, so the latency includes the time in the queue.

    python examples/live_stream.py                       # the embedded default model
    python examples/live_stream.py --model tiny.onnx --seconds 1 --height 128 --width 160
    python examples/live_stream.py --queue                # the old policy: every bin, late
"""

from __future__ import annotations

import argparse
import queue
import threading
import time

import numpy as np

from evaedge.events.array import EventArray
from evaedge.synth.recording import generate
from evaedge.runtime import FlowStream, Runtime, resolve_model_path


class SimulatedCamera:
    """Replays events in (scaled) real time from a thread, in packets of `packet_us`."""

    def __init__(self, events, packet_us: int = 1000, speed: float = 1.0):
        self.events, self.packet_us, self.speed = events, packet_us, speed
        self.packets: queue.Queue = queue.Queue(maxsize=1000)
        self.done = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self.t0_us, self.start_wall = int(events.t_us[0]), 0.0

    def start(self) -> "SimulatedCamera":
        self.start_wall = time.perf_counter()
        self._thread.start()
        return self

    def delivered_s(self, t_us: int) -> float:
        """perf_counter time at which the packet holding stream time t_us was handed over."""
        packet_end = self.t0_us + -(-(t_us - self.t0_us) // self.packet_us) * self.packet_us
        return self.start_wall + (packet_end - self.t0_us) / 1e6 / self.speed

    def _run(self) -> None:
        ev, t = self.events, self.events.t_us
        start_wall, t0 = self.start_wall, self.t0_us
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
    ap.add_argument("--queue", action="store_true", help="step every bin, however late (no live mode)")
    ap.add_argument("--spin", action="store_true",
                    help="onnxruntime's threads busy-wait between steps (faster on a dedicated machine)")
    args = ap.parse_args()

    runtime = Runtime(resolve_model_path(args.model), spin=args.spin)
    c = runtime.contract
    height, width = (c.height, c.width) if not c.dynamic else (args.height, args.width)
    rec = generate(seconds=args.seconds, height=height, width=width, seed=5, motion="rotation",
                   tau_us=c.tau_us, bins=c.bins_per_window, gt="none")
    print(f"{runtime}: {len(rec.events)} events over {args.seconds} s at {width}x{height}")

    # 1. one FlowStream per camera: it owns the UVG builder and the recurrent state
    stream = FlowStream(runtime, t0_us=int(rec.events.t_us[0]), height=height, width=width,
                        live=not args.queue)
    camera = SimulatedCamera(rec.events, speed=args.speed).start()
    stream.clock = camera.delivered_s  # bin completion = when the camera handed its events over
    frames, latencies, per_second = 0, [], {}
    while not (camera.done.is_set() and camera.packets.empty()):
        packets = drain(camera.packets)
        if not packets:
            continue
        # 2. push everything that has arrived at once; 3. time moves on even without events
        events = EventArray.concatenate([p for _, p, _ in packets], width, height)
        pushed_s = time.perf_counter()
        out = stream.push(events.x, events.y, events.t_us, events.p) if len(events) else []
        if time.perf_counter() - pushed_s < stream.tau_us / 1e6:  # else packets came meanwhile:
            out += stream.advance_to(packets[-1][0])  # push them first (a fresher window start)
        for frame in out:  # 4. a frame every τ: flow from frame.window_start_us to frame.t_us
            frames += 1
            latencies.append(frame.latency_s)
            second = (frame.t_us - camera.t0_us) // 1_000_000
            per_second[second] = max(per_second.get(second, 0.0), frame.latency_s * 1e3)
            if frame.bin_index == stream.bins_per_window - 1:
                speed = np.hypot(frame.flow[0], frame.flow[1]).mean()
                print(f"  window {frame.window_start_us}..{frame.t_us} us: mean |flow| "
                      f"{speed:.2f} px, latency {frame.latency_s * 1e3:.1f} ms")
    for frame in stream.flush():  # 5. end of stream (also resets the state)
        frames += 1
    lat = np.array(latencies) * 1e3
    latency = (f"latency from a bin's completion p50 {np.median(lat):.1f} ms, p99 {np.percentile(lat, 99):.1f} ms"
               if len(lat) else "no bin was stepped live (the machine could not keep up at all)")
    print(f"{frames} frames, {stream.dropped_bins} of {stream.bins_stepped + stream.dropped_bins} bins "
          f"dropped to stay live; {latency}")
    print("worst latency per second (ms): " + " ".join(f"{per_second[k]:.0f}" for k in sorted(per_second)))


def drain(packets: queue.Queue) -> list:
    """Everything on the queue (waiting up to 2 ms for the first packet)."""
    try:
        out = [packets.get(timeout=0.002)]
    except queue.Empty:
        return []
    while True:
        try:
            out.append(packets.get_nowait())
        except queue.Empty:
            return out


if __name__ == "__main__":
    main()
