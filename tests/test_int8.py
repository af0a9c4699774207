"""int8 accuracy on a small synth (issue 13, item 2): the shipped int8 recipe applied to the trained
default model (the embedded fp32 graph, dynamic H/W), checked against fp32 on recordings it never saw.

Bounds: final-bin EPE against ground truth within 5% of fp32's, and no flow on a still background
beyond fp32's + 0.01 px (the MinMax all-conv recipe before issue 13 fails the latter:
+0.019 px here, +0.069 px on the calibration-side still window; docs/int8.md).
"""

from __future__ import annotations

import numpy as np
import onnx
import pytest

pytest.importorskip("onnxruntime.quantization")

from evaedge.onnx.embedded import embedded_model_path  # noqa: E402
from evaedge.export.parity import rollout, window_resets  # noqa: E402
from evaedge.runtime import Runtime  # noqa: E402

H, W = 128, 160  # small: the CI runs on 2 cores
EPE_RATIO = 1.05
STILL_MARGIN_PX = 0.01


def _rec_bins(rec, tau_us):
    from evaedge.uvg import unified_voxel_grid

    ev, count = rec.events, len(rec.gt.t_us) + 1
    return unified_voxel_grid(ev.x, ev.y, ev.t_us, ev.p, t0_us=rec.config.t0_us, tau_us=tau_us,
                              bins=count, height=H, width=W)


def _final_flows(path, bins, n):
    flows = rollout(Runtime(path, threads=2), bins, window_resets(len(bins), n))[1:]
    return flows[n - 2::n - 1]  # the last bin of each window


def _final_epe(path, rec, bins, n) -> float:
    from evaedge.evaluation.metrics import epe

    last = range(n - 2, len(bins) - 1, n - 1)
    return float(np.mean([epe(f, rec.gt.flow[i], rec.gt.valid[i])
                          for f, i in zip(_final_flows(path, bins, n), last)]))


def _still_flow(path, rec, bins, n) -> float:
    """Mean |flow| at window ends on background pixels (true flow 0) with no event within 8 px."""
    from evaedge.export.quantize import still_pixels

    out = []
    for k, (f, i) in enumerate(zip(_final_flows(path, bins, n), range(n - 2, len(bins) - 1, n - 1))):
        mask = still_pixels(bins[k * (n - 1):k * (n - 1) + n]) & (np.abs(rec.gt.flow[i]).sum(0) == 0)
        out.append(np.sqrt((f ** 2).sum(0))[mask].mean())
    return float(np.mean(out))


@pytest.fixture(scope="module")
def int8_default(tmp_path_factory):
    from evaedge.export.quantize import quantize_step_graph

    fp32 = embedded_model_path("default")
    if not fp32.is_file():
        pytest.skip(f"{fp32}: the embedded default model is not in this build")
    rt = Runtime(fp32, threads=2)
    out = tmp_path_factory.mktemp("int8") / "default.int8.onnx"
    report = quantize_step_graph(fp32, out, rt.contract, H, W, work_dir=out.parent)
    return fp32, out, report


def test_int8_recipe_quantizes_the_gru_convs_only(int8_default):
    _, path, report = int8_default
    model = onnx.load(str(path))
    assert Runtime(path, threads=1).contract.precision == "int8"
    assert report.int8_convs and all("/gru/" in n for n in report.int8_convs)
    assert not any("/levels.0/" in n for n in report.int8_convs)  # the coarsest level stays fp32
    dequantized = {n.output[0] for n in model.graph.node if n.op_type == "DequantizeLinear"}
    int8 = {n.name for n in model.graph.node if n.op_type == "Conv" and dequantized & set(n.input)}
    assert int8 == set(report.int8_convs)  # QDQ around these convs, every other conv fp32
    assert report.convs > len(int8)
    meta = {p.key: p.value for p in model.metadata_props}
    assert meta["int8_convs"].split(",") == list(report.int8_convs)
    assert "percentile" in meta["int8_calibration"]


def test_int8_final_bin_epe_within_5_percent_of_fp32_on_unseen_synth(int8_default):
    from evaedge.synth.recording import generate

    fp32, int8, _ = int8_default
    c = Runtime(fp32, threads=1).contract
    n = c.bins_per_window
    rec = generate(seconds=0.5, height=H, width=W, seed=1000, motion="mixed", tau_us=c.tau_us,
                   bins=n)  # a seed no training or calibration used
    bins = _rec_bins(rec, c.tau_us)
    epe32, epe8 = (_final_epe(p, rec, bins, n) for p in (fp32, int8))
    assert 0 < epe8 <= EPE_RATIO * epe32, (epe8, epe32)


def test_int8_puts_no_flow_on_a_still_background_that_fp32_does_not(int8_default):
    from evaedge.synth.recording import generate

    fp32, int8, report = int8_default
    c = Runtime(fp32, threads=1).contract
    n = c.bins_per_window
    rec = generate(seconds=0.5, height=H, width=W, seed=1004, motion="objects", tau_us=c.tau_us,
                   bins=n)  # a still camera: objects move over a still background
    bins = _rec_bins(rec, c.tau_us)
    still32, still8 = (_still_flow(p, rec, bins, n) for p in (fp32, int8))
    assert still8 <= still32 + STILL_MARGIN_PX, (still8, still32)
    assert report.still_int8_px <= report.still_fp32_px + STILL_MARGIN_PX, report.line()
