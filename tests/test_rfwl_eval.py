"""Yardsticks without ground truth: RFWL votes, `eval --events`, and `convert --start/--end`."""

from __future__ import annotations

import numpy as np
from typer.testing import CliRunner

from evaedge.cli import app
from evaedge.events import EventArray, read_events
from evaedge.events.dsec import DsecWriter
from evaedge.io.flowio import write_flow_file
from evaedge.evaluation.metrics import iwe, rfwl
from evaedge.evaluation.events_report import best_global_shift, events_report

H, W = 48, 64


def _translation(shift=(3, -2), t0=1_000_000, span=20_000, dots=150, seed=0):
    """Events of random dots (starting on pixel centres) moving by `shift` px over [t0, t0 + span]."""
    rng = np.random.default_rng(seed)
    x0, y0 = rng.integers(8, W - 8, dots), rng.integers(8, H - 8, dots)
    t = np.sort(rng.integers(t0, t0 + span + 1, 40 * dots))
    k = rng.integers(0, dots, len(t))
    a = (t - t0) / span
    x = np.rint(x0[k] + shift[0] * a).astype(np.uint16)
    y = np.rint(y0[k] + shift[1] * a).astype(np.uint16)
    return EventArray(x, y, t.astype(np.int64), rng.integers(0, 2, len(t)).astype(np.uint8), W, H)


def test_zero_flow_scores_one_with_either_vote():
    ev = _translation()
    zero = np.zeros((2, H, W), np.float32)
    for vote in ("bilinear", "nearest"):
        assert rfwl(ev.x, ev.y, ev.t_us, ev.p, zero, t0_us=1_000_000, t1_us=1_020_000, height=H, width=W,
                    vote=vote) == 1.0


def test_nearest_vote_does_not_blur_a_sub_pixel_warp():
    """A uniform 0.5 px shift of still events: the bilinear vote splits every event (RFWL < 1),
    the nearest vote keeps them whole."""
    ev = _translation(shift=(0, 0))
    half = np.full((2, H, W), 0.5, np.float32) * np.array([1, 0], np.float32)[:, None, None]
    kw = dict(t0_us=1_000_000, t1_us=1_000_000 + 1, height=H, width=W)  # every event warped ~fully
    late = EventArray(ev.x, ev.y, np.full(len(ev), 1_000_001), ev.p, W, H)
    bil = rfwl(late.x, late.y, late.t_us, late.p, half, vote="bilinear", **kw)
    near = iwe(late.x, late.y, late.t_us, late.p, half, vote="nearest", **kw)
    assert bil < 0.8 and near.sum() == len(late)
    assert rfwl(late.x, late.y, late.t_us, late.p, half, vote="nearest", **kw) > 0.99


def test_peer_finds_the_shift_of_a_translation():
    ev = _translation(shift=(3, -2))
    score, shift = best_global_shift(ev.x, ev.y, ev.t_us, ev.p, t0_us=1_000_000, t1_us=1_020_000,
                                     height=H, width=W, radius=5)
    assert shift == (3, -2) and score > 1.5


def _files(tmp_path, flow_scale=0.0):
    """events.h5 of one translating window, and a flows.h5 (4 bins of 5 ms) of true flow × scale."""
    ev = _translation(shift=(3, -2))
    events_path = tmp_path / "events.h5"
    with DsecWriter(events_path, W, H, 1_000_000) as writer:
        writer.append(ev)
    t = 1_000_000 + 5000 * np.arange(1, 5)
    true = np.array([3, -2], np.float32)[None, :, None, None] * (np.arange(1, 5) / 4)[:, None, None, None]
    flows = np.broadcast_to(true * flow_scale, (4, 2, H, W)).astype(np.float32)
    flows_path = tmp_path / "flows.h5"
    write_flow_file(flows_path, flows, t, np.full(4, 1_000_000), {"tau_us": 5000, "bins_per_window": 5})
    return flows_path, events_path


def test_eval_events_zero_flow_and_true_flow(tmp_path):
    flows_path, events_path = _files(tmp_path, 0.0)
    report = events_report(flows_path, events_path, radius=5)
    assert report["mean"]["final"] == 1.0 and all(v == 1.0 for v in report["mean"]["per_bin"].values())
    assert report["windows"][0]["peer_shift"] == [3, -2] and report["beats_peer"] == 0.0
    (tmp_path / "t").mkdir()
    flows_path, events_path = _files(tmp_path / "t", 1.0)
    report = events_report(flows_path, events_path, radius=5)
    assert report["mean"]["final"] > 1.5 and min(report["mean"]["per_bin"].values()) > 1.0


def test_cli_eval_events(tmp_path):
    flows_path, events_path = _files(tmp_path, 1.0)
    result = CliRunner().invoke(app, ["eval", str(flows_path), "--events", str(events_path)])
    assert result.exit_code == 0, result.output
    assert "best global integer shift" in result.output and "per bin" in result.output


def test_convert_start_end_cuts_exactly(tmp_path):
    t = 5_000_000 + 1000 * np.arange(3000)  # one event per ms over 3 s
    ev = EventArray((np.arange(3000) % W).astype(np.uint16), np.zeros(3000, np.uint16), t.astype(np.int64),
                    np.zeros(3000, np.uint8), W, H)
    src = tmp_path / "in.h5"
    with DsecWriter(src, W, H, 5_000_000) as writer:
        writer.append(ev)
    out = tmp_path / "cut.h5"
    result = CliRunner().invoke(app, ["convert", str(src), str(out), "--start", "1s", "--end", "2.5s",
                                      "--chunk", "300ms"])
    assert result.exit_code == 0, result.output
    cut = read_events(out)
    assert len(cut) == 1500 and cut.t_us[0] == 6_000_000 and cut.t_us[-1] == 7_499_000
    bad = CliRunner().invoke(app, ["convert", str(src), str(tmp_path / "none.h5"), "--start", "4s"])
    assert bad.exit_code == 1 and "select no time" in bad.output and not (tmp_path / "none.h5").exists()
