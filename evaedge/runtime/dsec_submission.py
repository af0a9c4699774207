"""The DSEC-Flow benchmark's test side: flows of an ONNX model at the listed timestamps, written as
the benchmark's submission, and a checker that reads a submission back.

Test layout (as published): `test_events/<seq>/events/left/events.h5` + `rectify_map.h5`, and
`test_forward_flow_timestamps/<seq>.csv` with rows "from_timestamp_us, to_timestamp_us,
file_index". Submission: `<out>/<seq>/<file_index:06d>.png`, one 16-bit PNG per row, DSEC's
encoding (io/dsecflow.py: R, G = flow·128 + 2^15, B = valid = 1), in the rectified frame.
Each row's flow is its own window: a fresh FlowStream starts at from_us, gets the events of the
window's bins' supports [from − τ, to + τ), and the frame of its last bin (t = to_us) is the flow.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Callable

import numpy as np

from evaedge.errors import EvaedgeError
from evaedge.events.dsec import DsecReader
from evaedge.events.rectify import Rectifier
from evaedge.io.dsecflow import png_size, read_dsec_flow_png, read_flow_timestamps, write_dsec_flow_png
from evaedge.runtime.stream import FlowStream


@dataclass(frozen=True)
class TestSequence:
    name: str
    events: str
    rectify_map: str
    rows: np.ndarray  # int64 [K, 3]: from_us, to_us, file_index


def test_sequences(root) -> list[TestSequence]:
    """The test sequences of a DSEC tree; a missing part is an error naming its path."""
    root = os.fspath(root)
    stamps_dir, events_dir = (os.path.join(root, d) for d in ("test_forward_flow_timestamps", "test_events"))
    for part in (stamps_dir, events_dir):
        if not os.path.isdir(part):
            raise EvaedgeError(f"{part}: missing; a DSEC root for the benchmark holds test_events/ and "
                               "test_forward_flow_timestamps/")
    names = sorted(f[:-4] for f in os.listdir(stamps_dir) if f.endswith(".csv"))
    if not names:
        raise EvaedgeError(f"{stamps_dir}: no <sequence>.csv timestamp files")
    out = []
    for name in names:
        left = os.path.join(events_dir, name, "events", "left")
        parts = [os.path.join(left, "events.h5"), os.path.join(left, "rectify_map.h5")]
        for part in parts:
            if not os.path.isfile(part):
                raise EvaedgeError(f"{part}: missing (test sequence {name} of the DSEC tree {root})")
        rows = read_flow_timestamps(os.path.join(stamps_dir, f"{name}.csv"), columns=3)
        out.append(TestSequence(name, *parts, rows))
    return out


def sequence_flows(runtime, seq: TestSequence, on_row: Callable[[int], None] | None = None):
    """(file_index, flow [2,H,W] float32) of each listed row, from the ONNX runtime."""
    rectifier = Rectifier(seq.rectify_map)
    with DsecReader(seq.events, validate=False) as src:
        stream = FlowStream(runtime, height=src.height, width=src.width, rectifier=rectifier)
        window = stream.window_us
        for k, (t_from, t_to, index) in enumerate(seq.rows.tolist()):
            if t_to - t_from != window:
                raise EvaedgeError(f"{seq.name}.csv: row {k + 1} spans {t_to - t_from} µs, the model's "
                                   f"window is {window} µs ({stream.bins_per_window} bins of {stream.tau_us} µs)")
            yield int(index), _window_flow(stream, src, t_from, t_to, seq.name)
            if on_row is not None:
                on_row(k + 1)


def _window_flow(stream: FlowStream, src, t_from: int, t_to: int, name: str) -> np.ndarray:
    stream.reset(t_from)
    ev = src.read(t_from - stream.tau_us, t_to + stream.tau_us)
    frames = stream.push(ev.x, ev.y, ev.t_us, ev.p) if len(ev) else []
    frames += stream.advance_to(t_to + stream.tau_us)
    frames += stream.flush()
    for frame in frames:
        if frame.t_us == t_to and frame.window_start_us == t_from:
            return frame.flow
    raise EvaedgeError(f"{name}: no flow for the window {t_from}-{t_to} µs (events start at "
                       f"{src.t_start_us} µs and end at {src.t_end_us} µs)")


def write_submission(runtime, root, out, progress=None) -> int:
    """Write every test sequence's PNGs under `out`/<seq>/ (each PNG under a temporary name,
    then renamed); progress(sequence, done, total). Returns the number of PNGs."""
    written = 0
    for seq in test_sequences(root):
        folder = os.path.join(os.fspath(out), seq.name)
        os.makedirs(folder, exist_ok=True)
        done = (lambda k, s=seq: progress(s.name, k, len(s.rows))) if progress else None
        for index, flow in sequence_flows(runtime, seq, done):
            write_dsec_flow_png(os.path.join(folder, f"{index:06d}.png"), flow)
            written += 1
    return written


def check_submission(root, out) -> dict[str, dict[int, np.ndarray]]:
    """Read a submission back against the tree's listed timestamps: one PNG per row of each
    sequence, of the sensor's size; returns {sequence: {file_index: flow}}."""
    out = os.fspath(out)
    flows = {}
    for seq in test_sequences(root):
        with DsecReader(seq.events, validate=False) as src:
            size = (src.height, src.width)
        folder = os.path.join(out, seq.name)
        if not os.path.isdir(folder):
            raise EvaedgeError(f"{folder}: missing (sequence {seq.name} of the submission)")
        flows[seq.name] = {}
        for index in seq.rows[:, 2].tolist():
            path = os.path.join(folder, f"{index:06d}.png")
            if not os.path.isfile(path):
                raise EvaedgeError(f"{path}: missing (row file_index {index} of {seq.name}.csv)")
            if png_size(path) != size:
                raise EvaedgeError(f"{path}: PNG is {png_size(path)[1]}x{png_size(path)[0]}, the "
                                   f"sensor {size[1]}x{size[0]}")
            flows[seq.name][index], _ = read_dsec_flow_png(path)
        extra = sorted(set(os.listdir(folder)) - {f"{i:06d}.png" for i in seq.rows[:, 2].tolist()})
        if extra:
            raise EvaedgeError(f"{folder}: files not listed in {seq.name}.csv: {', '.join(extra[:3])}")
    return flows
