"""`evaedge run` / `profile` / `demo` end to end: synth recordings, frame alignment with flow_gt.h5,
eval, PNGs, and every error path (one line, exit 1, no flows.h5 left behind)."""

import json

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from evaedge.cli import app
from evaedge.errors import EvaedgeError
from evaedge.events import open_events
from evaedge.io.flowio import read_flow_file
from evaedge.evaluation.metrics import evaluate_files
from evaedge.runtime import Runtime
from evaedge.runtime.outputs import flows_output
from evaedge.runtime.pipeline import run_recording
from evaedge.uvg import unified_voxel_grid
from fixtures.toy_onnx import expected_toy_flows, save_toy_model
from test_viz import decode_png

runner = CliRunner()
SYN_H, SYN_W, SYN_BINS = 64, 96, 5  # the tiny preset's size and window


@pytest.fixture(scope="module")
def synth_rec(tmp_path_factory):
    from evaedge.synth.recording import synthesize

    out = tmp_path_factory.mktemp("synth")
    return synthesize(out, seconds=0.1, height=SYN_H, width=SYN_W, seed=3, motion="linear",
                      tau_us=5000, bins=SYN_BINS)


def _run(*args):
    return runner.invoke(app, ["run", *map(str, args)])


def _assert_clean_failure(result, out_path, pattern):
    assert result.exit_code == 1, result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), result.stderr
    assert "Traceback" not in result.output + result.stderr
    assert pattern in lines[0], lines[0]
    assert not out_path.exists()
    assert not list(out_path.parent.glob(f".{out_path.name}.tmp-*"))


# -- runs that work -------------------------------------------------------------------------------

@pytest.mark.torch
def test_run_tiny_model_lines_up_with_ground_truth_and_evaluates(tmp_path, synth_rec, tiny_onnx):
    out = tmp_path / "flows.h5"
    result = _run(synth_rec.events_path, "--model", tiny_onnx, "-o", out, "--viz", tmp_path / "viz")
    assert result.exit_code == 0, result.output
    pred, gt = read_flow_file(out), read_flow_file(synth_rec.flow_path)
    keep = gt.t_us != gt.window_start_us
    np.testing.assert_array_equal(pred.t_us, gt.t_us[keep])
    np.testing.assert_array_equal(pred.window_start_us, gt.window_start_us[keep])
    assert pred.flow.shape == gt.flow[keep].shape and np.isfinite(pred.flow).all()
    assert pred.attrs["tau_us"] == 5000 and pred.attrs["bins_per_window"] == SYN_BINS
    assert pred.attrs["model.preset"] == "tiny"
    report = evaluate_files(out, synth_rec.flow_path)
    assert report["frames"] == keep.sum() and report["unmatched_flows"] == 0
    assert sorted(report["per_bin"]) == list(range(1, SYN_BINS))
    evaluated = runner.invoke(app, ["eval", str(out), synth_rec.flow_path])
    assert evaluated.exit_code == 0, evaluated.output
    pngs = sorted((tmp_path / "viz").glob("*.png"))
    assert len(pngs) == (pred.bin_index == SYN_BINS - 1).sum()
    assert decode_png(pngs[0].read_bytes()).shape == (SYN_H, SYN_W, 3)


def test_run_toy_model_gives_the_exact_window_chained_flows(tmp_path, synth_rec, toy_onnx_dynamic):
    out = tmp_path / "flows.h5"
    result = _run(synth_rec.events_path, "-m", toy_onnx_dynamic, "-o", out, "--threads", 1)
    assert result.exit_code == 0, result.output
    assert "20 frames, 5 full windows" in result.stdout
    pred = read_flow_file(out)
    ev = open_events(synth_rec.events_path).read_all()
    bins = unified_voxel_grid(ev.x, ev.y, ev.t_us, ev.p, t0_us=0, tau_us=5000,
                              bins=len(pred.t_us) + 1, height=SYN_H, width=SYN_W)
    for k, (j, w, flow) in enumerate(expected_toy_flows(bins, SYN_BINS)):
        assert (pred.t_us[k], pred.window_start_us[k]) == (j * 5000, w * 5000)
        np.testing.assert_allclose(pred.flow[k], flow, rtol=1e-5, atol=1e-5)
    assert evaluate_files(out, synth_rec.flow_path)["frames"] == len(pred.t_us)


def test_run_at_another_tau_and_window(tmp_path, synth_rec, toy_onnx_dynamic):
    out = tmp_path / "flows.h5"
    result = _run(synth_rec.events_path, "-m", toy_onnx_dynamic, "-o", out, "--tau", "2ms",
                  "--window", "6ms", "--start-us", 1000)
    assert result.exit_code == 0, result.output
    assert "running at another τ" in result.stdout and "4 bins per window" in result.stdout
    pred = read_flow_file(out)
    assert pred.t_us[0] == 3000 and np.all(np.diff(pred.t_us) == 2000)
    assert set(np.unique(pred.window_start_us)) >= {1000, 7000, 13000}
    assert pred.attrs["tau_us"] == 2000 and pred.attrs["model_tau_us"] == 5000
    both = _run(synth_rec.events_path, "-m", toy_onnx_dynamic, "--bins", 3, "--window", "6ms")
    assert both.exit_code != 0 and "not both" in both.output + both.stderr
    odd = _run(synth_rec.events_path, "-m", toy_onnx_dynamic, "--window", "7ms", "--tau", "2ms")
    assert odd.exit_code != 0 and "multiple" in odd.output + odd.stderr


def test_run_profile_prints_every_stage(tmp_path, synth_rec, toy_onnx_dynamic):
    result = _run(synth_rec.events_path, "-m", toy_onnx_dynamic, "-o", tmp_path / "f.h5", "--profile")
    assert result.exit_code == 0, result.output
    for stage in ("read", "uvg", "inference", "write", "end-to-end", "real-time factor", "GMAC/s"):
        assert stage in result.stdout
    from evaedge.native.uvg_native import describe_builder, resolve_builder  # the builder, named
    assert f"uvg builder and event decoders: {describe_builder(resolve_builder())}" in result.stdout


def test_profile_command_json(toy_onnx):
    result = runner.invoke(app, ["profile", str(toy_onnx), "--steps", "8", "--json", "--warmup", "2",
                                 "--threads", "1"])
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout)
    assert report["input_size"] == "32x64" and report["threads"] == 1
    assert report["bins"] >= 8 and report["stages"]["inference"]["n"] == report["bins"]
    assert set(report["stages"]) == {"read", "uvg", "inference", "write", "write thread"}
    assert report["stages"]["write thread"]["n"] == report["stages"]["write"]["n"]  # every frame
    assert report["latency"]["p50"] >= report["stages"]["inference"]["p50"] * 0.5
    assert report["matmul_gmacs"] > 0 and report["macs_per_step"] == 2 * 32 * 64
    assert report["spin"] is False


def test_profile_of_a_dynamic_model_says_the_size_it_chose(toy_onnx_dynamic):
    result = runner.invoke(app, ["profile", str(toy_onnx_dynamic), "--steps", "3", "--warmup", "1",
                                 "--threads", "1"])
    assert result.exit_code == 0, result.output
    assert "takes any size: profiling at 640x480" in result.stderr and "--height H --width W" in result.stderr
    sized = runner.invoke(app, ["profile", str(toy_onnx_dynamic), "--steps", "3", "--warmup", "1",
                                "--height", "64", "--width", "96"])
    assert sized.exit_code == 0 and "profiling at" not in sized.stderr and "input 64x96" in sized.stdout


def test_profile_and_run_with_spinning_threads(tmp_path, synth_rec, toy_onnx, toy_onnx_dynamic):
    """--spin reaches the runtime (the report says so) and changes no flow."""
    result = runner.invoke(app, ["profile", str(toy_onnx), "--steps", "4", "--warmup", "1", "--spin"])
    assert result.exit_code == 0, result.output
    assert "threads" in result.stdout and "(spinning: always)" in result.stdout
    plain, spun = tmp_path / "plain.h5", tmp_path / "spun.h5"
    for out, extra in ((plain, []), (spun, ["--spin"])):
        done = _run(synth_rec.events_path, "-m", toy_onnx_dynamic, "-o", out, "--threads", 2, *extra)
        assert done.exit_code == 0, done.output
    a, b = read_flow_file(plain), read_flow_file(spun)
    assert a.t_us.tolist() == b.t_us.tolist() and np.array_equal(a.flow, b.flow)


def test_demo_with_a_model(tmp_path, toy_onnx_dynamic):
    result = runner.invoke(app, ["demo", "--out", str(tmp_path / "d"), "--model",
                                 str(toy_onnx_dynamic), "--seconds", "0.1", "--height", "60",
                                 "--width", "80"])
    assert result.exit_code == 0, result.output
    for text in ("EPE final bin", "EPE intermediate", "RFWL", "p50", "p99", "GMAC"):
        assert text in result.stdout
    side = decode_png((tmp_path / "d" / "side_by_side.png").read_bytes())
    assert side.shape[0] == 60 and side.shape[1] > 3 * 80
    assert len(list((tmp_path / "d").glob("flow_*.png"))) >= 1


# -- errors: one line, exit 1, nothing half-written ----------------------------------------------

def _dsec_by_hand(path, t, width=32, height=16):
    with h5py.File(path, "w") as f:
        n = len(t)
        f["events/x"] = np.zeros(n, np.uint16)
        f["events/y"] = np.zeros(n, np.uint16)
        f["events/p"] = np.ones(n, np.uint8)
        f["events/t"] = np.asarray(t, np.uint32)
        f["t_offset"] = np.int64(0)
        f.attrs["width"], f.attrs["height"] = width, height


def test_bad_recordings_fail_cleanly(tmp_path, synth_rec, toy_onnx_dynamic):
    out = tmp_path / "flows.h5"
    corrupt = tmp_path / "corrupt.h5"
    corrupt.write_bytes(b"\x89HDF\r\n\x1a\n" + b"\x00garbage" * 100)
    _assert_clean_failure(_run(corrupt, "-m", toy_onnx_dynamic, "-o", out), out, "corrupt.h5")
    truncated = tmp_path / "truncated.h5"
    data = open(synth_rec.events_path, "rb").read()
    truncated.write_bytes(data[: len(data) // 2])
    _assert_clean_failure(_run(truncated, "-m", toy_onnx_dynamic, "-o", out), out, "truncated.h5")
    empty = tmp_path / "empty.h5"
    _dsec_by_hand(empty, [])
    _assert_clean_failure(_run(empty, "-m", toy_onnx_dynamic, "-o", out), out, "no events")
    backwards = tmp_path / "backwards.h5"
    _dsec_by_hand(backwards, [0, 5000, 9000, 3000, 20000])
    _assert_clean_failure(_run(backwards, "-m", toy_onnx_dynamic, "-o", out), out, "backwards.h5")
    short = tmp_path / "short.h5"
    _dsec_by_hand(short, [0, 10, 3000])
    _assert_clean_failure(_run(short, "-m", toy_onnx_dynamic, "-o", out), out, "no flow frame")
    _assert_clean_failure(_run(tmp_path / "nope.h5", "-m", toy_onnx_dynamic, "-o", out), out, "nope.h5")


def test_bad_models_fail_cleanly_and_keep_an_old_output(tmp_path, synth_rec, toy_onnx):
    out = tmp_path / "flows.h5"
    text = tmp_path / "model.onnx"
    text.write_text("not a model")
    _assert_clean_failure(_run(synth_rec.events_path, "-m", text, "-o", out), out,
                          "not a loadable ONNX model")
    renamed = save_toy_model(tmp_path / "renamed.onnx", rename={"acc_in": "memory_in"})
    _assert_clean_failure(_run(synth_rec.events_path, "-m", renamed, "-o", out), out,
                          "does not match its contract")
    foreign = save_toy_model(tmp_path / "foreign.onnx", meta_overrides={"evaedge.contract": None})
    _assert_clean_failure(_run(synth_rec.events_path, "-m", foreign, "-o", out), out,
                          "not an evaedge step graph")
    small = _run(synth_rec.events_path, "-m", toy_onnx, "-o", out)  # fixed 32x64 < 64x96
    _assert_clean_failure(small, out, "--crop")
    assert "--dynamic" in small.stderr
    out.write_bytes(b"previous result")
    _run(synth_rec.events_path, "-m", text, "-o", out)
    assert out.read_bytes() == b"previous result"


def test_failure_mid_stream_leaves_no_output(tmp_path, synth_rec, toy_onnx_dynamic):
    class FailingSource:
        def __init__(self, inner):
            self.inner, self.calls = inner, 0

        def __getattr__(self, name):
            return getattr(self.inner, name)

        def read(self, t0, t1):
            self.calls += 1
            if self.calls > 1:
                raise OSError("Can't read data (inflate() failed)")
            return self.inner.read(t0, t1)

    out = tmp_path / "flows.h5"
    with open_events(synth_rec.events_path) as source:
        with pytest.raises(EvaedgeError, match="cannot read events.*truncated or corrupt"):
            runtime = Runtime(toy_onnx_dynamic)
            flows = flows_output(out, runtime, source)
            run_recording(runtime, FailingSource(source), [flows], chunk_us=20_000)
    assert not out.exists() and not list(tmp_path.iterdir())


def test_missing_default_model_is_one_clear_line(tmp_path, synth_rec, monkeypatch):
    import evaedge.runtime as rt

    monkeypatch.setattr(rt, "default_model_path", lambda: tmp_path / "assets" / "default.onnx")
    out = tmp_path / "flows.h5"
    _assert_clean_failure(_run(synth_rec.events_path, "-o", out), out, "default model")


def test_run_with_the_embedded_default_model(tmp_path, synth_rec):
    from evaedge.runtime import default_model_path

    if not default_model_path().is_file():
        pytest.skip(f"{default_model_path()} is not built in this checkout")
    out = tmp_path / "flows.h5"
    result = _run(synth_rec.events_path, "-o", out, "--bins", SYN_BINS)
    assert result.exit_code == 0, result.output
    pred = read_flow_file(out)
    assert pred.attrs["model"] == str(default_model_path()) and np.isfinite(pred.flow).all()
    assert evaluate_files(out, synth_rec.flow_path)["frames"] == len(pred.t_us)


def _radial_rectify_map(path, height=SYN_H, width=SYN_W, k1=-0.2):
    yy, xx = np.mgrid[0:height, 0:width].astype(np.float64)
    cx, cy, f = (width - 1) / 2, (height - 1) / 2, width / 2
    u, v = (xx - cx) / f, (yy - cy) / f
    s = 1 + k1 * (u * u + v * v)
    with h5py.File(path, "w") as h:
        h["rectify_map"] = np.stack([cx + f * u * s, cy + f * v * s], axis=-1).astype(np.float32)
    return path


def test_run_with_rectify_map_bins_distorted_then_resamples(tmp_path, synth_rec, toy_onnx_dynamic):
    """--rectify-map: raw bin at the distorted pixel -> rectify_bin -> normalise, then the step."""
    from evaedge.events.rectify import Rectifier
    from evaedge.uvg import normalize_bin

    rmap = _radial_rectify_map(tmp_path / "rectify_map.h5")
    out, plain = tmp_path / "rect.h5", tmp_path / "plain.h5"
    assert _run(synth_rec.events_path, "-m", toy_onnx_dynamic, "-o", out, "--rectify-map", rmap,
                "--threads", 1).exit_code == 0
    assert _run(synth_rec.events_path, "-m", toy_onnx_dynamic, "-o", plain).exit_code == 0
    pred = read_flow_file(out)
    assert pred.attrs["rectify_map"] == str(rmap)
    ev = open_events(synth_rec.events_path).read_all()
    raw = unified_voxel_grid(ev.x, ev.y, ev.t_us, ev.p, t0_us=0, tau_us=5000, bins=len(pred.t_us) + 1,
                             height=SYN_H, width=SYN_W, normalize="none")
    rect = Rectifier(rmap)
    bins = np.stack([normalize_bin(rect.rectify_bin(b)) for b in raw])
    for k, (_, _, flow) in enumerate(expected_toy_flows(bins, SYN_BINS)):
        np.testing.assert_allclose(pred.flow[k], flow, rtol=1e-5, atol=1e-5)
    assert np.abs(pred.flow - read_flow_file(plain).flow).max() > 1e-3  # the map mattered


def test_run_with_a_bad_rectify_map_fails_cleanly(tmp_path, synth_rec, toy_onnx_dynamic):
    out = tmp_path / "flows.h5"
    small = _radial_rectify_map(tmp_path / "small.h5", height=SYN_H // 2, width=SYN_W // 2)
    _assert_clean_failure(_run(synth_rec.events_path, "-m", toy_onnx_dynamic, "-o", out,
                               "--rectify-map", small), out, "rectify map is 48x32")
    empty = tmp_path / "empty.h5"
    h5py.File(empty, "w").close()
    _assert_clean_failure(_run(synth_rec.events_path, "-m", toy_onnx_dynamic, "-o", out,
                               "--rectify-map", empty), out, "no 'rectify_map' dataset")
