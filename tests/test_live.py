"""Live mode: a model slower than the camera stays live (bounded latency, dropped bins counted) and
every frame it emits is exactly the flow of its (window_start_us, t_us); `run --realtime --stats`.

The toy step graph (tests/fixtures/toy_onnx.py) makes frames checkable value by value: in a window
started at bin w, the frame of bin j has flow[0] = bin_w + ... + bin_j and flow[1] = j − w.
"""

import json
import time

import numpy as np
import pytest
from typer.testing import CliRunner

from evaedge.cli import app
from evaedge.events import open_events
from evaedge.synth.recording import random_recording
from evaedge.io.flowio import read_flow_file
from evaedge.runtime import FlowStream, Runtime
from evaedge.runtime.live import SlowRuntime, latency_goal_ms, live_stats, max_per_second_ms
from evaedge.runtime.outputs import flows_output
from evaedge.runtime.pipeline import run_recording
from evaedge.runtime.timing import StageTimer
from evaedge.uvg import unified_voxel_grid
from fixtures.events import make_random_events
from fixtures.toy_onnx import TOY_TAU_US, assert_toy_frames_match_their_windows

H, W = 32, 64
TAU = TOY_TAU_US



@pytest.fixture(scope="module")
def toy(toy_onnx):
    return Runtime(toy_onnx, threads=1)


def _assert_frames_exact(frames, bins) -> None:
    """FlowStream frames (t0 = 0): each the toy's flow over exactly its window's bins."""
    assert_toy_frames_match_their_windows([f.t_us for f in frames], [f.window_start_us for f in frames],
                                          [f.flow for f in frames], bins, 0)


def test_live_stream_on_time_is_the_ordinary_stream(toy):
    """Bins that come in on time are all stepped: the same frames as without live mode."""
    ev = make_random_events(4000, (W, H), seed=1, t0_us=0, duration_us=80_000)
    on_time = FlowStream(toy, 0, H, W, live=True, clock=lambda t_us: time.perf_counter())
    plain = FlowStream(toy, 0, H, W)
    cuts = list(range(0, len(ev), 150)) + [len(ev)]
    a, b = [], []
    for lo, hi in zip(cuts[:-1], cuts[1:]):
        a += on_time.push(ev.x[lo:hi], ev.y[lo:hi], ev.t_us[lo:hi], ev.p[lo:hi])
        b += plain.push(ev.x[lo:hi], ev.y[lo:hi], ev.t_us[lo:hi], ev.p[lo:hi])
    assert on_time.dropped_bins == 0 and len(a) == len(b) > 10
    for fa, fb in zip(a, b):
        assert (fa.t_us, fa.window_start_us) == (fb.t_us, fb.window_start_us)
        np.testing.assert_array_equal(fa.flow, fb.flow)


class TickingClock:
    """perf_counter for the stream under test: 10 µs per reading, so what the live policy decides
    does not hang on how fast this machine is today (a loaded one took > τ for a push)."""

    def __init__(self):
        self.now_s = 100.0

    def __call__(self) -> float:
        self.now_s += 1e-5
        return self.now_s


def test_late_push_drops_to_the_newest_bin_and_starts_a_window_there(toy, monkeypatch):
    ev = make_random_events(6000, (W, H), seed=2, t0_us=0, duration_us=120_000)
    now = TickingClock()
    monkeypatch.setattr("evaedge.runtime.stream.perf_counter", now)
    lag_s = [0.0]  # how long ago the sensor delivered what is being pushed
    stream = FlowStream(toy, 0, H, W, live=True, clock=lambda t_us: now.now_s - lag_s[0])

    def push(t0_us, t1_us, lag):
        lag_s[0] = lag
        part = ev.time_slice(t0_us, t1_us)
        return stream.push(part.x, part.y, part.t_us, part.p)

    frames = push(-TAU, 30_000, 0.0)  # on time: bins 0..4 complete (5 closes at 30 ms), all stepped
    assert stream.dropped_bins == 0 and [f.t_us for f in frames] == [5000 * k for k in range(1, 5)]
    late = push(30_000, 62_000, 1.0)  # a second late: bins 5..11 complete, only 11 is built
    assert late == [] and stream.dropped_bins == 6
    frames_after = push(62_000, 120_000, 0.0)  # on time again: bins 12..22, the window from bin 11
    assert frames_after[0].window_start_us == 55_000 and frames_after[0].t_us == 60_000
    assert stream.bins_stepped + stream.dropped_bins == 23  # bins 0..22 closed by the last event
    bins = unified_voxel_grid(ev.x, ev.y, ev.t_us, ev.p, t0_us=0, tau_us=TAU, bins=24, height=H, width=W)
    emitted = frames + frames_after
    _assert_frames_exact(emitted, bins)


def test_a_new_window_starts_at_a_fresh_bin(toy):
    """A window's first bin gives no frame, so it must be fresh: once the model has stepped for τ
    since a push came, that push's late bins all go (newest too), and the next push, τ stale,
    starts the window at its newest bin rather than its oldest."""
    ev = make_random_events(6000, (W, H), seed=3, t0_us=0, duration_us=120_000)
    lag_s = [0.0]  # how long ago the sensor delivered what is being pushed
    stream = FlowStream(SlowRuntime(toy, 0.010), 0, H, W, live=True, latency_budget_s=0.025,
                        clock=lambda t_us: time.perf_counter() - lag_s[0])

    def push(t0_us, t1_us, lag):
        lag_s[0] = lag
        part = ev.time_slice(t0_us, t1_us)
        return stream.push(part.x, part.y, part.t_us, part.p)

    # 10 ms steps; late: lag + step > 25 ms (one step more for a window's first frame)
    first = push(-TAU, 30_000, 0.0)  # bins 0..4 on time: all stepped, a window from bin 4 chained
    assert [f.t_us for f in first] == [5000, 10_000, 15_000, 20_000] and stream.dropped_bins == 0
    second = push(30_000, 62_000, 0.016)  # bins 5..11: 5 stepped, then 6..11 late after 10 ms: all go
    assert [(f.t_us, f.window_start_us) for f in second] == [(25_000, 20_000)]
    assert stream.dropped_bins == 6
    third = push(62_000, 90_000, 0.006)  # bins 12..16, no window open, bin 12 τ stale: 16 starts one
    assert third == [] and stream.dropped_bins == 10
    fourth = push(90_000, 120_000, 0.006)  # bins 17..22 in that window, on time for it
    assert [f.t_us for f in fourth] == [5000 * k for k in range(17, 23)]
    assert fourth[0].window_start_us == 80_000
    assert stream.bins_stepped + stream.dropped_bins == 23
    bins = unified_voxel_grid(ev.x, ev.y, ev.t_us, ev.p, t0_us=0, tau_us=TAU, bins=24, height=H, width=W)
    emitted = first + second + fourth
    _assert_frames_exact(emitted, bins)


@pytest.fixture(scope="module")
def random_rec(tmp_path_factory):
    path = tmp_path_factory.mktemp("live") / "events.h5"
    random_recording(path, height=H, width=W, duration_us=1_200_000, event_rate=50_000, seed=4)
    return path


def test_realtime_run_with_a_slow_model_stays_live(toy, random_rec, tmp_path):
    """30 ms steps against τ = 5 ms: bins are dropped, latency stays bounded and flat."""
    timer = StageTimer()
    with open_events(random_rec) as source:
        slow = SlowRuntime(toy, 0.03)
        flows = flows_output(tmp_path / "flows.h5", slow, source, timer=timer)
        result = run_recording(slow, source, [flows], timer=timer, realtime=True)
        offline = run_recording(toy, source)
    stats = live_stats(result, timer.samples["inference"], result.dropped_bins)
    assert stats["dropped_bins"] > 0 and stats["bins_total"] == offline.bins_stepped
    goal = latency_goal_ms(stats)
    assert stats["step_ms"]["p50"] >= 30.0
    assert stats["latency_ms"]["p99"] <= goal, stats
    per_second = stats["latency_ms"]["max_per_second"]
    assert len(per_second) == 2 and all(v is not None and v <= goal + stats["step_ms"]["p99"]
                                        for v in per_second), stats
    flows = read_flow_file(tmp_path / "flows.h5")
    with open_events(random_rec) as source:
        ev = source.read_all()
    n_bins = offline.bins_stepped + 2
    bins = unified_voxel_grid(ev.x, ev.y, ev.t_us, ev.p, t0_us=result.t0_us, tau_us=TAU, bins=n_bins,
                              height=H, width=W)
    assert_toy_frames_match_their_windows(flows.t_us, flows.window_start_us, flows.flow, bins,
                                          result.t0_us)


def test_max_per_second_keeps_empty_seconds():
    assert max_per_second_ms([100, 2_500_000, 2_600_000], [0.001, 0.004, 0.002], 0) == [1.0, None, 4.0]
    assert max_per_second_ms([], [], 0) == []


def test_cli_realtime_stats_keys_and_profile(toy_onnx, random_rec, tmp_path):
    stats_path = tmp_path / "s.json"
    res = CliRunner().invoke(app, ["run", str(random_rec), "--model", str(toy_onnx), "-o",
                                   str(tmp_path / "flows.h5"), "--realtime", "--stats", str(stats_path),
                                   "--profile"])
    assert res.exit_code == 0, res.output
    stats = json.loads(stats_path.read_text())
    assert set(stats["latency_ms"]) == {"p50", "p99", "max", "max_per_second"}
    assert set(stats["step_ms"]) == {"p50", "p99"}
    assert len(stats["latency_ms"]["max_per_second"]) == 2
    assert stats["bins_total"] >= 239 and 0 <= stats["dropped_bins"] < stats["bins_total"]
    assert stats["latency_ms"]["p50"] <= stats["latency_ms"]["p99"] <= stats["latency_ms"]["max"]
    assert "dropped" in res.output and "latency max per second" in res.output


def test_the_run_summary_counts_the_dropped_bins_in_the_time_covered():
    """A live run steps some bins and drops the rest: its line covers the whole recording, and
    says how many bins were dropped (not the stepped bins alone as the time replayed)."""
    from dataclasses import replace
    from types import SimpleNamespace

    from evaedge.commands.run import summary_lines
    from evaedge.runtime.pipeline import RunResult
    from evaedge.runtime.window import WindowTiming

    runtime = SimpleNamespace(contract=SimpleNamespace(tau_us=5000), spin=False)
    result = RunResult(t0_us=0, timing=WindowTiming(5000, 11), sensor=(260, 346),
                       model_input=(288, 352), frame_t_us=[0] * 29, latencies_s=[0.0] * 29,
                       windows=2, bins_stepped=55, dropped_bins=145, resets=1, wall_s=1.05,
                       realtime=True)
    flows = SimpleNamespace(path="f.h5", stored=29)
    line = summary_lines(runtime, result, "rec", flows)[2]
    assert "1.00 s of events in 1.05 s (real-time factor 0.95x)" in line
    assert "145 of 200 bins dropped" in line
    assert any("--spin" in text for text in summary_lines(runtime, result, "rec", flows))  # what to try
    runtime.spin = True  # already spinning: no hint
    assert not any("--spin" in text for text in summary_lines(runtime, result, "rec", flows))
    result = replace(result, dropped_bins=0, bins_stepped=200)
    assert "dropped" not in summary_lines(runtime, result, "rec", flows)[2]
    runtime.spin = False
    assert not any("--spin" in text for text in summary_lines(runtime, result, "rec", flows))


def test_the_live_stream_example_runs_and_reports_its_latency():
    """examples/live_stream.py as a user runs it (the embedded edge model, spinning threads)."""
    import subprocess
    import sys
    from pathlib import Path

    example = Path(__file__).resolve().parents[1] / "examples" / "live_stream.py"
    done = subprocess.run([sys.executable, str(example), "--model", "edge", "--seconds", "0.2", "--spin"],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert "bins dropped to stay live" in done.stdout and "worst latency per second" in done.stdout
