"""The torch-free runtime: contract checks, the pure step, FlowStream window chaining and chunking.

Exact values come from the toy step graph (tests/fixtures/toy_onnx.py); the real tiny export is
checked against a reference step loop written here, independent of FlowStream.
"""

import subprocess
import sys

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from evaedge.errors import ContractError, EvaedgeError
from evaedge.runtime import FlowStream, Runtime
from evaedge.runtime.profile import ProfileReport, StageTimer, matmul_gmacs, percentiles_ms
from evaedge.uvg import unified_voxel_grid
from fixtures.events import make_random_events
from fixtures.toy_onnx import TOY_BINS, TOY_TAU_US, expected_toy_flows, save_toy_model, toy_contract

H, W = 32, 64


@pytest.fixture(scope="module")
def toy(toy_onnx):
    return Runtime(toy_onnx, threads=1)


@pytest.fixture(scope="module")
def toy_dyn(toy_onnx_dynamic):
    return Runtime(toy_onnx_dynamic, threads=1)


def _events(n=6000, width=W, height=H, duration_us=120_000, t0_us=0, seed=0):
    return make_random_events(n, (width, height), seed=seed, t0_us=t0_us, duration_us=duration_us)


def _stream_all(stream, ev, cuts):
    frames = []
    for lo, hi in zip([0] + cuts, cuts + [len(ev)]):
        frames += stream.push(ev.x[lo:hi], ev.y[lo:hi], ev.t_us[lo:hi], ev.p[lo:hi])
    return frames + stream.flush()


def _batch_bins(ev, t0_us, n_bins, tau_us=TOY_TAU_US, height=H, width=W):
    return unified_voxel_grid(ev.x, ev.y, ev.t_us, ev.p, t0_us=t0_us, tau_us=tau_us, bins=n_bins,
                              height=height, width=width)


# -- contract and graph checks --------------------------------------------------------------------

def test_runtime_reads_contract_and_builds_zero_state(toy, toy_dyn):
    assert toy.contract == toy_contract(H, W)
    state = toy.initial_state()
    assert {k: v.shape for k, v in state.items()} == {
        "acc": (1, 1, H, W), "cnt": (1, 1, 1, 1), "coarse": (1, 1, H // 8, W // 8)}
    assert all(v.dtype == np.float32 and not v.any() for v in state.values())
    assert toy_dyn.initial_state(64, 96)["coarse"].shape == (1, 1, 8, 12)
    with pytest.raises(ValueError, match="height and width"):
        toy_dyn.initial_state()
    with pytest.raises(ValueError, match="multiples of 32"):
        toy_dyn.initial_state(30, 64)


def test_refuses_files_that_are_not_step_graphs(tmp_path):
    junk = tmp_path / "junk.onnx"
    junk.write_bytes(b"this is not a protobuf" * 10)
    with pytest.raises(EvaedgeError, match="junk.onnx: not a loadable ONNX model"):
        Runtime(junk)
    with pytest.raises(EvaedgeError, match="no such model file"):
        Runtime(tmp_path / "missing.onnx")
    foreign = save_toy_model(tmp_path / "foreign.onnx", H, W,
                             meta_overrides={"evaedge.contract": None})
    with pytest.raises(ContractError, match="not an evaedge step graph"):
        Runtime(foreign)


def test_refuses_graph_that_contradicts_its_metadata(tmp_path):
    renamed = save_toy_model(tmp_path / "renamed.onnx", H, W, rename={"cnt_in": "count_in"})
    with pytest.raises(ContractError, match="cnt_in.*unexpected inputs count_in"):
        Runtime(renamed)
    wrong_size = save_toy_model(tmp_path / "size.onnx", H, W, contract=toy_contract(48, W))
    with pytest.raises(ContractError, match=r"'bin' has shape \[1, 1, 32, 64\].*\[1, 1, 48, 64\]"):
        Runtime(wrong_size)
    bad_state = save_toy_model(tmp_path / "state.onnx", H, W, contract=toy_contract(
        H, W, state_shapes=("1,1,H,W", "1,1,1,1", "1,1,H/4,W/4")))
    with pytest.raises(ContractError, match="coarse_in"):
        Runtime(bad_state)


# -- the pure step --------------------------------------------------------------------------------

def test_step_checks_dtype_and_shape_naming_the_expected_shape(toy, toy_dyn):
    state = toy.initial_state()
    with pytest.raises(ValueError, match="float32"):
        toy.step(np.zeros((1, 1, H, W), np.float64), state)
    with pytest.raises(ValueError, match=r"\[1,1,32,64\]"):
        toy.step(np.zeros((1, 1, H, W + 1), np.float32), state)
    with pytest.raises(ValueError, match=r"\[1,1,H,W\]"):
        toy.step(np.zeros((2, 1, H, W), np.float32), state)
    with pytest.raises(ValueError, match=r"state 'coarse' must be float32 \[1, 1, 4, 8\]"):
        toy.step(np.zeros((H, W), np.float32), {**state, "coarse": np.zeros((1, 1, 4, 9), np.float32)})
    with pytest.raises(ValueError, match="missing 'cnt'"):
        toy.step(np.zeros((H, W), np.float32), {"acc": state["acc"], "coarse": state["coarse"]})
    with pytest.raises(ValueError, match=r"state 'acc' must be float32 \[1, 1, 64, 96\]"):
        toy_dyn.step(np.zeros((64, 96), np.float32), toy_dyn.initial_state(32, 64))


def test_step_is_pure_and_matches_the_contract_semantics(toy):
    rng = np.random.default_rng(3)
    b = rng.standard_normal((H, W)).astype(np.float32)
    state = {k: rng.standard_normal(v.shape).astype(np.float32) for k, v in toy.initial_state().items()}
    before = (b.copy(), {k: v.copy() for k, v in state.items()})
    flow, out = toy.step(b, state, reset=False)
    flow_r, out_r = toy.step(b, state, reset=True)
    assert np.array_equal(b, before[0]) and all(np.array_equal(state[k], before[1][k]) for k in state)
    # the flow comes from the incoming state, whatever reset says
    np.testing.assert_allclose(flow[0], state["acc"][0, 0] + b, rtol=1e-6)
    np.testing.assert_array_equal(flow, flow_r)
    np.testing.assert_allclose(out["acc"], state["acc"] + b, rtol=1e-6)
    np.testing.assert_array_equal(out_r["acc"][0, 0], b)  # reset: the new window starts at this bin
    assert out_r["cnt"].item() == 0 and out["cnt"].item() == pytest.approx(state["cnt"].item() + 1)
    again, _ = toy.step(b, state, reset=False)
    np.testing.assert_array_equal(again, flow)
    for spin in (True, "step", "always"):  # the other session options give the same
        spinning = Runtime(toy.path, threads=1, spin=spin)
        np.testing.assert_array_equal(spinning.step(b, state, reset=False)[0], flow)


def test_spin_modes_set_onnxruntime_options():
    """spin=True spins, also between steps; "step" only while a step runs (force_spinning_stop)."""
    from evaedge.runtime.session import session_options

    def entries(spin):
        opts = session_options(2, spin)
        return (opts.get_session_config_entry("session.intra_op.allow_spinning"),
                opts.get_session_config_entry("session.force_spinning_stop"))

    assert entries(False) == entries("off") == ("0", "0")
    assert entries(True) == entries("always") == ("1", "0")
    assert entries("step") == ("1", "1")
    with pytest.raises(ValueError, match="spin must be"):
        session_options(2, "sometimes")


def test_states_are_fed_back_without_copies(toy, monkeypatch):
    fed = {}
    real_run = toy.session.run

    def spy(names, feeds):
        fed.update(feeds)
        return real_run(names, feeds)

    monkeypatch.setattr(toy.session, "run", spy)
    _, state = toy.step(np.ones((1, 1, H, W), np.float32), toy.initial_state(), reset=True)
    toy.step(np.ones((1, 1, H, W), np.float32), state)
    assert all(fed[f"{k}_in"] is v for k, v in state.items())


# -- FlowStream: window chaining, chunking, jumps -------------------------------------------------

def test_window_chaining_frame_by_frame(toy):
    ev = _events()
    frames = _stream_all(FlowStream(toy, 0, H, W), ev, [1000, 2500])
    bins = _batch_bins(ev, 0, len(frames) + 1)
    expected = expected_toy_flows(bins, TOY_BINS)
    assert len(frames) == len(expected) == 23  # bins 1..23: centres up to the last event (< 120 ms)
    for frame, (j, w, flow) in zip(frames, expected):
        assert (frame.t_us, frame.window_start_us) == (j * TOY_TAU_US, w * TOY_TAU_US)
        assert frame.bin_index == j - w and frame.flow.shape == (2, H, W)
        np.testing.assert_allclose(frame.flow, flow, rtol=1e-5, atol=1e-5)
    ends = [f for f in frames if f.bin_index == TOY_BINS - 1]
    assert [f.window_start_us for f in ends] == [k * (TOY_BINS - 1) * TOY_TAU_US for k in range(5)]
    # every window after the first starts at the final bin of the one before: no gap, no overlap
    assert all(f.t_us + TOY_TAU_US == g.t_us for f, g in zip(frames, frames[1:]))


def _reference_loop(rt, bins, n_per_window, size=None):
    """The contract by hand: step every bin, reset at 0 and every N−1, drop bin 0's flow."""
    state = rt.initial_state(*(size or (None, None)))
    out = []
    for j, b in enumerate(bins):
        reset = j % (n_per_window - 1) == 0
        flow, state = rt.step(b, state, reset)
        if j:
            out.append(flow)
    return out


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(cuts=st.lists(st.integers(0, 6000), max_size=12), bins=st.sampled_from([2, 3, 5]),
       t0_us=st.integers(-3000, 7000))
def test_stream_equals_step_loop_over_batch_bins_for_any_chunking(toy, cuts, bins, t0_us):
    ev = _events(duration_us=60_000)
    frames = _stream_all(FlowStream(toy, t0_us, H, W, bins=bins), ev, sorted(set(cuts)))
    batch = _batch_bins(ev, t0_us, len(frames) + 1)
    ref = _reference_loop(toy, batch, bins)
    assert len(frames) == len(ref) and frames[-1].t_us <= ev.t_us[-1]
    for frame, flow in zip(frames, ref):
        np.testing.assert_array_equal(frame.flow, flow)


def test_gap_longer_than_a_window_and_backwards_time_restart_the_stream(toy):
    window_us = (TOY_BINS - 1) * TOY_TAU_US
    a = _events(n=2000, duration_us=30_000, seed=1)
    b = _events(n=2000, duration_us=30_000, seed=2, t0_us=int(a.t_us[-1]) + window_us + 1)
    stream = FlowStream(toy, 0, H, W)
    first = stream.push(a.x, a.y, a.t_us, a.p)
    second = stream.push(b.x, b.y, b.t_us, b.p) + stream.flush()
    restart = int(b.t_us[0])
    pending = [f for f in second if f.window_start_us < restart]
    fresh = [f for f in second if f.window_start_us >= restart]
    assert {f.window_start_us for f in fresh} >= {restart} and fresh[0].t_us == restart + TOY_TAU_US
    ref_b = _reference_loop(toy, _batch_bins(b, restart, len(fresh) + 1), TOY_BINS)
    for frame, flow in zip(fresh, ref_b):
        np.testing.assert_array_equal(frame.flow, flow)
    assert all(f.t_us <= a.t_us[-1] for f in first + pending) and stream.resets == 2
    # the same events again: time goes backwards -> a fresh stream, identical frames
    again = FlowStream(toy, restart, H, W)
    early = again.push(b.x[:500], b.y[:500], b.t_us[:500], b.p[:500])
    back = again.push(b.x, b.y, b.t_us, b.p) + again.flush()
    flushed = [f for f in back if f.t_us <= b.t_us[499]][: len(back) - len(fresh)]
    assert len(early + flushed) == int((b.t_us[499] - restart) // TOY_TAU_US)
    assert [f.t_us for f in back[len(flushed):]] == [f.t_us for f in fresh]
    for f, g in zip(back[len(flushed):], fresh):
        np.testing.assert_array_equal(f.flow, g.flow)
    strict = FlowStream(toy, 0, H, W, backwards="error")
    with pytest.raises(EvaedgeError, match="backwards"):
        strict.push(a.x[::-1], a.y[::-1], a.t_us[::-1], a.p[::-1])


def test_explicit_reset_starts_a_new_window(toy):
    ev = _events(duration_us=60_000)
    stream = FlowStream(toy, 0, H, W)
    half = len(ev) // 2
    stream.push(ev.x[:half], ev.y[:half], ev.t_us[:half], ev.p[:half])
    t_restart = 40_000
    stream.reset(t_restart)
    rest = ev.time_slice(t_restart - TOY_TAU_US, 10 ** 9)
    frames = stream.push(rest.x, rest.y, rest.t_us, rest.p) + stream.flush()
    assert frames[0].window_start_us == t_restart and frames[0].bin_index == 1
    ref = _reference_loop(toy, _batch_bins(rest, t_restart, len(frames) + 1), TOY_BINS)
    for frame, flow in zip(frames, ref):
        np.testing.assert_array_equal(frame.flow, flow)


def test_dynamic_model_pads_to_32_and_crops_back(toy_dyn):
    sensor_h, sensor_w = 30, 50
    ev = _events(width=sensor_w, height=sensor_h, duration_us=40_000)
    stream = FlowStream(toy_dyn, 0, sensor_h, sensor_w)
    assert stream.inputs.model_size == (32, 64) and stream.inputs.padded
    frames = _stream_all(stream, ev, [777])
    bins = _batch_bins(ev, 0, len(frames) + 1, height=sensor_h, width=sensor_w)
    padded = np.zeros((len(bins), 32, 64), np.float32)
    padded[:, :sensor_h, :sensor_w] = bins
    for frame, (_, _, flow) in zip(frames, expected_toy_flows(padded, TOY_BINS)):
        assert frame.flow.shape == (2, sensor_h, sensor_w)
        np.testing.assert_allclose(frame.flow, flow[:, :sensor_h, :sensor_w], rtol=1e-5, atol=1e-5)


def test_fixed_model_too_small_for_the_sensor_says_what_to_do(toy):
    with pytest.raises(EvaedgeError, match=r"32x64.*48x64.*--crop.*--downscale.*--dynamic"):
        FlowStream(toy, 0, 48, 64)


def test_other_tau_and_quiet_sensor(toy):
    ev = _events(duration_us=30_000)
    stream = FlowStream(toy, 0, H, W, tau_us=2000, bins=3)
    frames = stream.push(ev.x, ev.y, ev.t_us, ev.p)
    assert [f.t_us for f in frames][:3] == [2000, 4000, 6000]
    assert frames[1].window_start_us == 0 and frames[2].window_start_us == 4000
    quiet = stream.advance_to(int(ev.t_us[-1]) + 10_000)
    assert quiet and all(f.t_us + 2000 <= ev.t_us[-1] + 10_000 for f in quiet)


# -- the real tiny export -----------------------------------------------------------------------

@pytest.mark.torch
@pytest.mark.parametrize("cuts", [[], [1], [333, 334, 2000, 5999], list(range(100, 6000, 450))])
def test_tiny_export_stream_equals_step_loop(tiny_onnx_dynamic, cuts):
    rt = Runtime(tiny_onnx_dynamic, threads=1)
    n = rt.contract.bins_per_window
    ev = _events(width=96, height=60, duration_us=70_000, seed=4)  # 60 rows: padded to 64
    frames = _stream_all(rt.stream(0, 60, 96), ev, cuts)
    bins = _batch_bins(ev, 0, len(frames) + 1, tau_us=rt.contract.tau_us, height=60, width=96)
    padded = np.zeros((len(bins), 64, 96), np.float32)
    padded[:, :60] = bins
    ref = _reference_loop(rt, padded, n, size=(64, 96))
    assert len(frames) == 13 and [f.bin_index for f in frames[:n]] == [*range(1, n), 1]
    for frame, flow in zip(frames, ref):
        assert frame.flow.shape == (2, 60, 96)
        np.testing.assert_array_equal(frame.flow, flow[:, :60])
    assert np.abs(frames[-1].flow).max() > 0


@pytest.mark.torch
def test_tiny_export_step_is_pure(tiny_onnx):
    rt = Runtime(tiny_onnx, threads=1)
    rng = np.random.default_rng(0)
    b = rng.standard_normal((1, 1, 64, 96)).astype(np.float32)
    state = {k: rng.standard_normal(v.shape).astype(np.float32) for k, v in rt.initial_state().items()}
    copies = (b.copy(), {k: v.copy() for k, v in state.items()})
    flow, new = rt.step(b, state, reset=True)
    flow2, _ = rt.step(b, state, reset=False)
    assert np.array_equal(b, copies[0]) and all(np.array_equal(state[k], copies[1][k]) for k in state)
    np.testing.assert_allclose(flow, flow2, atol=1e-6)  # flow from the incoming state either way
    assert flow.shape == (2, 64, 96) and set(new) == set(rt.contract.state_names)


# -- profiling helpers ----------------------------------------------------------------------------

def test_profile_percentiles_and_report():
    stats = percentiles_ms([0.001 * k for k in range(1, 101)])
    assert stats["p50"] == pytest.approx(50.5) and stats["max"] == pytest.approx(100)
    assert stats["p99"] == pytest.approx(99.01) and stats["n"] == 100
    timer = StageTimer()
    for k in range(20):
        timer.add("inference", 0.01)
    rep = ProfileReport("m.onnx", "32x64", 1, 5000, bins=40, wall_s=0.5,
                        stages={"inference": timer.summary("inference")}, latency=None,
                        macs_per_step=10 ** 9, matmul_gmacs=200.0)
    assert rep.bins_per_s == 80 and rep.realtime_factor == pytest.approx(0.4)
    assert rep.achieved_gmacs == pytest.approx(100) and rep.matmul_fraction == pytest.approx(0.5)
    assert 0 < matmul_gmacs(0.05, 256) < 1e5  # a rate; its size depends on the machine


def test_runtime_path_leaves_torch_out():
    code = ("import sys, evaedge.runtime, evaedge.runtime.pipeline, evaedge.runtime.profile, "
            "evaedge.io.viz, evaedge.commands.run, evaedge.commands.profile, evaedge.commands.demo\n"
            "print('torch' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "False"
