# Flow from a recording, in Python (run it after the Quick start's `evaedge synth rec/ ...`).
from evaedge.events import open_events
from evaedge.runtime import FlowStream, Runtime, default_model_path

rt = Runtime(default_model_path(), threads=2)        # the embedded default model (or any export)
with open_events("rec/events.h5") as src:            # any supported recording
    t0 = src.t_start_us                               # windows start at the recording's start
    stream = FlowStream(rt, t0_us=t0, height=src.height, width=src.width)
    frames = []
    for chunk in src.chunks(duration_us=10_000):      # any chunking, e.g. a camera's packets
        frames += stream.push(chunk.x, chunk.y, chunk.t_us, chunk.p)
    frames += stream.flush()                          # the bins completed by the last events
for f in frames[:3]:                                  # flow [2,H,W]: px moved since the window start
    print(f"t = {(f.t_us - t0) / 1000:.0f} ms, window from {(f.window_start_us - t0) / 1000:.0f} ms: "
          f"mean |flow| {abs(f.flow).mean():.2f} px")
print(f"{len(frames)} frames, one every {rt.contract.tau_us} µs")
