"""The accuracy benchmarks the model cards quote run end to end (on a tiny model and recording), so
a change of the data index or the scorers cannot break them unnoticed."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

pytestmark = [pytest.mark.torch, pytest.mark.usefixtures("one_torch_thread")]

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"
H, W = 64, 96


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    synth = pytest.importorskip("evaedge.synth.recording")
    out = tmp_path_factory.mktemp("bench") / "rec"
    synth.synthesize(out, seconds=0.08, height=H, width=W, seed=9, motion="linear", tau_us=5000,
                     bins=5, speed_px_s=150.0)
    return out


@pytest.fixture(scope="module")
def benchmarks():
    sys.path.insert(0, str(BENCHMARKS))
    try:
        import eval_default_model
        import real_time_dense
        yield eval_default_model, real_time_dense
    finally:
        sys.path.remove(str(BENCHMARKS))


def test_eval_default_model_scores_a_synth_recording(benchmarks, recording, tiny_flow_model):
    eval_default_model, _ = benchmarks
    report = eval_default_model.evaluate_recording(tiny_flow_model, str(recording),
                                                   {"bins": 5, "tau_us": 5000})
    assert report["windows"] == 4
    assert report["zero_epe"] > 0.5  # linear motion at 150 px/s: ~3 px per 20 ms window
    assert all(np.isfinite(report[k]) for k in ("final_epe", "rfwl_pred", "rfwl_gt"))
    assert len(report["per_bin_epe"]) == 4


def test_real_time_dense_summarises_windows(benchmarks, recording, tiny_flow_model):
    from evaedge.models.realdata import load_real_windows

    _, real_time_dense = benchmarks
    windows = load_real_windows([recording / "events.h5"], bins=5, tau_us=5000).windows
    refs = [real_time_dense.reference(w, 5000) for w in windows]
    rows = [real_time_dense.score_model(tiny_flow_model, w, r, 5000, per_bin=True)
            for w, r in zip(windows, refs)]
    summary = real_time_dense.summarise(rows, refs)
    assert summary["windows"] == len(windows) >= 3
    assert summary["shift"] > 1.0 and summary["explained"] + summary["still"] <= len(windows)
    assert all(abs(np.hypot(*r["strong"]) - 1) < 1e-6 for r in refs)
    assert len(summary["per_bin"]) == 4


def test_time_scaled_windows_at_scale_one_are_the_runtime_windows(benchmarks, recording):
    from evaedge.models.realdata import load_real_windows

    _, real_time_dense = benchmarks
    path = str(recording / "events.h5")
    plain = load_real_windows([path], bins=5, tau_us=5000).windows
    same = real_time_dense.time_scaled_windows(path, 1.0, None, None, 5, 5000)
    assert len(same) == len(plain)
    for a, b in zip(plain, same):
        assert np.array_equal(a.bins, b.bins) and np.array_equal(a.t_us, b.t_us)
        assert np.array_equal(a.x, b.x) and np.array_equal(a.p, b.p)
    slower = real_time_dense.time_scaled_windows(path, 2.0, None, None, 5, 5000)
    assert len(slower) >= 2 * len(plain) - 1  # twice as long: twice the windows
