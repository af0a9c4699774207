"""Flow metrics on cases with known answers, RFWL on a synthetic moving edge, and `evaedge eval`."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from evaedge.cli import app
from evaedge.io.flowio import write_flow_file
from evaedge.evaluation.metrics import (angular_error, epe, evaluate_files, flow_metrics, fwl, iwe, npe,
                             rfwl)

H, W = 20, 30


def _flow(u, v, shape=(H, W)):
    f = np.zeros((2, *shape), np.float32)
    f[0], f[1] = u, v
    return f


def test_epe_ae_npe_known_values():
    gt = _flow(1.0, -2.0)
    assert epe(gt + _flow(3, 4), gt) == pytest.approx(5.0)
    # AE: (1, 0, 1) against (0, 0, 1) is 45 degrees; identical flows give 0
    assert angular_error(_flow(1, 0), _flow(0, 0)) == pytest.approx(45.0)
    assert angular_error(gt, gt) == pytest.approx(0.0, abs=1e-6)
    err = np.zeros((H, W), np.float32)
    err[:5], err[5:10], err[10:15], err[15:] = 0.5, 2.0, 4.0, 6.0
    pred = gt + _flow(err, 0)
    assert npe(pred, gt, n=1) == pytest.approx(75.0)
    assert npe(pred, gt, n=3) == pytest.approx(50.0)
    m = flow_metrics(pred, gt)
    assert m["5PE"] == pytest.approx(25.0) and m["pixels"] == H * W
    assert m["EPE"] == pytest.approx(err.mean())


def test_valid_mask_and_nonfinite_ground_truth_are_excluded():
    gt = _flow(0, 0)
    pred = gt.copy()
    pred[0, :, :10] = 100.0  # large error only where invalid
    valid = np.ones((H, W), bool)
    valid[:, :10] = False
    assert epe(pred, gt, valid) == 0.0
    gt[0, 0, 15] = np.nan
    pred[0, 0, 15] = 7.0
    assert flow_metrics(pred, gt, valid)["pixels"] == H * (W - 10) - 1
    assert np.isnan(epe(pred, gt, np.zeros((H, W), bool)))


def _moving_edge(vx_px: float, t0=1_000_000, t1=1_050_000, x_start=5.0, n_steps=200):
    """A vertical edge crossing x_start -> x_start + vx over [t0, t1]: one event per row each time
    it crosses a pixel column (integer coordinates, alternating polarity noise-free)."""
    xs, ys, ts = [], [], []
    for k in range(n_steps + 1):
        t = t0 + (t1 - t0) * k // n_steps
        x = x_start + vx_px * (t - t0) / (t1 - t0)
        for y in range(2, H - 2):
            xs.append(int(round(x)))
            ys.append(y)
            ts.append(t)
    x, y, t = np.array(xs, np.uint16), np.array(ys, np.uint16), np.array(ts, np.int64)
    return x, y, t, np.ones_like(x, np.uint8)


def test_rfwl_is_one_for_zero_flow_and_above_one_for_the_true_flow():
    x, y, t, p = _moving_edge(12.0)
    kw = dict(t0_us=1_000_000, t1_us=1_050_000, height=H, width=W)
    assert rfwl(x, y, t, p, _flow(0, 0), **kw) == pytest.approx(1.0, abs=1e-12)
    assert fwl(x, y, t, p, _flow(0, 0), **kw) == pytest.approx(1.0, abs=1e-12)
    true, half, wrong = (rfwl(x, y, t, p, _flow(u, 0), **kw) for u in (12.0, 6.0, -12.0))
    assert true > half > 1.0 > wrong
    assert true > 5.0  # the warped edge collapses onto about one column
    warped = iwe(x, y, t, p, _flow(12.0, 0), **kw)
    assert warped.sum() == pytest.approx(len(t))  # nothing left the image
    assert warped[:, 4:7].sum() == pytest.approx(len(t), rel=1e-9)  # all within a pixel of x=5


def test_rfwl_corrects_for_events_warped_out_of_the_image():
    """An edge entering at the left border: warping to t0 pushes events off the image, so the FWL
    drops (the paper's observation) while RFWL, normalised by the event count, does not."""
    x, y, t, p = _moving_edge(20.0, x_start=1.0)
    kw = dict(t0_us=1_000_000, t1_us=1_050_000, height=H, width=W)
    flow = _flow(24.0, 0)  # overestimated: most events land left of the border
    image = iwe(x, y, t, p, flow, **kw)
    assert image.sum() < 0.5 * len(t)
    assert rfwl(x, y, t, p, flow, **kw) > fwl(x, y, t, p, flow, **kw)


def test_iwe_ignores_polarity_and_events_outside_the_window():
    x, y, t, p = _moving_edge(12.0)
    kw = dict(t0_us=1_000_000, t1_us=1_050_000, height=H, width=W)
    a = iwe(x, y, t, p, _flow(12.0, 0), **kw)
    np.testing.assert_array_equal(a, iwe(x, y, t, 1 - p, _flow(12.0, 0), **kw))
    late = np.concatenate([t, t + 60_000])
    b = iwe(np.tile(x, 2), np.tile(y, 2), late, np.tile(p, 2), _flow(12.0, 0), **kw)
    np.testing.assert_array_equal(a, b)


def _flow_files(tmp_path, *, pred_offset=(0.5, 0.0), shape=(H, W)):
    """Ground truth with 2 windows of 4 bins (tau 5 ms) and a prediction off by pred_offset in bin
    2 only; the prediction lacks one frame and adds one gt does not have."""
    rng = np.random.default_rng(0)
    tau, ws = 5000, [0, 0, 0, 0, 15000, 15000, 15000, 15000]
    t = [0, 5000, 10000, 15000, 15000, 20000, 25000, 30000]
    gt = rng.normal(0, 3, (8, 2, *shape)).astype(np.float32)
    gt[0] = gt[4] = 0  # t == window start: zero flow, left out of the scores
    valid = rng.random((8, *shape)) > 0.2
    attrs = {"tau_us": tau, "bins_per_window": 4}
    write_flow_file(tmp_path / "gt.h5", gt, t, ws, attrs, valid=valid)
    pred = gt.copy()
    bin2 = [k for k in range(8) if t[k] - ws[k] == 2 * tau]
    pred[bin2] += np.array(pred_offset, np.float32)[:, None, None]
    keep = [k for k in range(8) if k != 7]  # drop a frame of gt
    pt, pw = [t[k] for k in keep] + [35000], [ws[k] for k in keep] + [15000]
    pflow = np.concatenate([pred[keep], np.zeros((1, 2, *shape), np.float32)])
    write_flow_file(tmp_path / "flows.h5", pflow, pt, pw, attrs)
    return tmp_path / "flows.h5", tmp_path / "gt.h5", valid, bin2


def test_evaluate_files_matches_frames_and_scores_per_bin(tmp_path):
    flows, gt, valid, bin2 = _flow_files(tmp_path)
    report = evaluate_files(flows, gt)
    assert report["frames"] == 5 and report["unmatched_flows"] == 1 and report["unmatched_gt"] == 1
    assert sorted(report["per_bin"]) == [1, 2, 3]
    assert report["per_bin"][1]["EPE"] == 0.0 and report["per_bin"][3]["frames"] == 1
    assert report["per_bin"][2]["EPE"] == pytest.approx(0.5, rel=1e-5)
    pixels = {b: int(valid[[k for k in range(7) if k not in (0, 4) and b == (k % 4)]].sum())
              for b in (1, 2, 3)}
    assert report["overall"]["pixels"] == sum(pixels.values())
    assert report["overall"]["EPE"] == pytest.approx(0.5 * pixels[2] / sum(pixels.values()),
                                                     rel=1e-5)


def test_eval_command_prints_table_and_writes_json(tmp_path):
    flows, gt, _, _ = _flow_files(tmp_path)
    result = CliRunner().invoke(app, ["eval", str(flows), str(gt), "--json", str(tmp_path / "r.json")])
    assert result.exit_code == 0, result.output
    lines = result.output.splitlines()
    assert any(line.split()[:1] == ["all"] for line in lines)
    assert [line.split()[0] for line in lines if line.split()[1:2] in (["5ms"], ["10ms"], ["15ms"])] \
        == ["1", "2", "3"]
    data = json.loads((tmp_path / "r.json").read_text())
    assert data["per_bin"]["2"]["EPE"] == pytest.approx(0.5, rel=1e-5)


def test_eval_command_bad_input_is_one_line_exit_1(tmp_path):
    flows, _, _, _ = _flow_files(tmp_path)
    other = tmp_path / "other"
    other.mkdir()
    _, gt_small, _, _ = _flow_files(other, shape=(H, W + 2))
    result = CliRunner().invoke(app, ["eval", str(flows), str(gt_small)])
    assert result.exit_code == 1 and "error:" in result.output and "Traceback" not in result.output
    junk = tmp_path / "junk.h5"
    junk.write_bytes(b"nope")
    result = CliRunner().invoke(app, ["eval", str(junk), str(gt_small)])
    assert result.exit_code == 1 and "junk.h5" in result.output
