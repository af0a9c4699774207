"""Yardsticks without ground truth: RFWL votes, `eval --events` (held to docs/rfwl.md by an
independent implementation written here, and its peer to the brute force it replaced), and
`convert --start/--end`."""

from __future__ import annotations

import re

import numpy as np
import pytest
from typer.testing import CliRunner

from evaedge.cli import app
from evaedge.events import EventArray, open_events, read_events
from evaedge.events.dsec import DsecWriter
from evaedge.io.flowio import write_flow_file
from evaedge.evaluation.metrics import iwe, rfwl
from evaedge.evaluation.events_report import best_global_shift, events_report
from fixtures.real_data import REAL_DIR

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


# -- independent references ------------------------------------------------------------------------

def independent_rfwl(x, y, t, flow, t0, t1, height, width) -> float:
    """docs/rfwl.md written out afresh: the events with t0 <= t <= t1, each moved back to t0 by
    (t − t0)/(t1 − t0) of the flow at its own pixel and counted whole at its nearest pixel
    (floor(v + 0.5)) when that pixel is in the image; RFWL = var(I/ΣI) / var(I0/ΣI0), I0 the
    events where they are."""
    keep = (t >= t0) & (t <= t1)
    x, y, t = x[keep].astype(np.int64), y[keep].astype(np.int64), t[keep]
    share = (t - t0) / (t1 - t0)
    px = np.floor(x - share * flow[0][y, x] + 0.5).astype(np.int64)
    py = np.floor(y - share * flow[1][y, x] + 0.5).astype(np.int64)
    inside = (px >= 0) & (px < width) & (py >= 0) & (py < height)
    warped, plain = np.zeros((height, width)), np.zeros((height, width))
    np.add.at(warped, (py[inside], px[inside]), 1)
    np.add.at(plain, (y, x), 1)
    warped, plain = warped / warped.sum(), plain / plain.sum()
    return float(((warped - warped.mean()) ** 2).mean() / ((plain - plain.mean()) ** 2).mean())


def brute_force_shift(x, y, t, *, t0_us, t1_us, height, width, radius, vote="nearest"):
    """The peer as it was: every shift warped over the whole image by metrics.rfwl."""
    best, arg = 1.0, (0, 0)
    flow = np.zeros((2, height, width), np.float32)
    for dy in range(-radius, radius + 1):
        for dx in range(-radius, radius + 1):
            if dx == 0 and dy == 0:
                continue
            flow[0], flow[1] = dx, dy
            score = rfwl(x, y, t, None, flow, t0_us=t0_us, t1_us=t1_us, height=height, width=width,
                         vote=vote)
            if np.isfinite(score) and score > best:
                best, arg = score, (dx, dy)
    return best, arg


def _hot_pixel_scene(hot_xy, seed=0, noise=3000, hot=10_000, t0=1_000_000, span=50_000, h=H, w=W):
    """Still noise over the sensor and one hot pixel firing `hot` times in [t0, t0 + span]."""
    rng = np.random.default_rng(seed)
    x = np.concatenate([rng.integers(0, w, noise), np.full(hot, hot_xy[0])]).astype(np.uint16)
    y = np.concatenate([rng.integers(0, h, noise), np.full(hot, hot_xy[1])]).astype(np.uint16)
    t = np.concatenate([rng.integers(t0, t0 + span + 1, noise), rng.integers(t0, t0 + span + 1, hot)])
    order = np.argsort(t, kind="stable")
    return EventArray(x[order], y[order], t[order].astype(np.int64), np.zeros(len(t), np.uint8), w, h)


def _write_case(tmp_path, ev, flows, t0=1_000_000, tau=5000, bins=11):
    """events.h5 of `ev` and a flows.h5 of one window per entry of `flows` (each [N−1, 2, H, W],
    frame j the flow over j·τ), windows chained from t0."""
    events_path, flows_path = tmp_path / "events.h5", tmp_path / "flows.h5"
    with DsecWriter(events_path, ev.width, ev.height, t0) as writer:
        writer.append(ev)
    frames, t_us, starts = [], [], []
    for k, window in enumerate(flows):
        start = t0 + k * (bins - 1) * tau
        for j, frame in enumerate(window, 1):
            frames.append(frame)
            t_us.append(start + j * tau)
            starts.append(start)
    write_flow_file(flows_path, np.array(frames, np.float32), np.array(t_us), np.array(starts),
                    {"tau_us": tau, "bins_per_window": bins})
    return flows_path, events_path


def _uniform(u, v, bins=11, h=H, w=W):
    """A window of a uniform flow (u, v) px over the window, growing linearly bin by bin."""
    frame = np.stack([np.full((h, w), u), np.full((h, w), v)]).astype(np.float32)
    return [frame * j / (bins - 1) for j in range(1, bins)]


def _assert_report_matches_independent(report, ev, flows, t0=1_000_000, tau=5000, bins=11):
    assert len(report["windows"]) == len(flows)
    for k, (w, window) in enumerate(zip(report["windows"], flows)):
        start = t0 + k * (bins - 1) * tau
        assert w["window_start_us"] == start
        for j, frame in enumerate(window, 1):
            ref = independent_rfwl(ev.x, ev.y, ev.t_us, frame, start, start + j * tau, ev.height, ev.width)
            assert w["per_bin"][j] == pytest.approx(ref, abs=1e-9), (k, j)
        assert w["final"] == w["per_bin"][bins - 1]


# -- eval --events against the references --------------------------------------------------------

@pytest.mark.parametrize("hot_xy, outward", [((W // 2, H // 2), (1, 0)), ((W - 1, 7), (-1, 0)),
                                             ((0, 0), (1, 1))])
def test_a_hot_pixel_under_tiny_and_sub_pixel_flow_scores_as_the_definition(tmp_path, hot_xy, outward):
    """10,000 events on one pixel (inside or on the border, the flow pointing out of the image):
    0.01 px moves no event to another pixel, so it scores 1.00; 0.7 px moves the last 29 % of
    them, off the image at the border. The report equals the independent RFWL bin by bin."""
    ev = _hot_pixel_scene(hot_xy)
    ev = EventArray(ev.x, ev.y, ev.t_us, ev.p, W, H)
    tiny = _uniform(0.01 * outward[0], 0.01 * outward[1])
    sub_pixel = _uniform(0.7 * outward[0], 0.7 * outward[1])
    for name, window in (("tiny", tiny), ("sub", sub_pixel)):
        (tmp_path / name).mkdir()
        flows_path, events_path = _write_case(tmp_path / name, ev, [window])
        report = events_report(flows_path, events_path, radius=3)
        _assert_report_matches_independent(report, ev, [window])
        if name == "tiny":
            assert report["windows"][0]["final"] == pytest.approx(1.0, abs=1e-12)
            assert all(v == pytest.approx(1.0, abs=1e-12) for v in report["mean"]["per_bin"].values())
        else:
            assert report["windows"][0]["final"] < 0.95  # the hot pixel is split or cut


def test_peer_equals_the_brute_force_it_replaced():
    """The fast peer against the brute force over metrics.rfwl: a translation, one with noise
    and a hot pixel on the border, a still scene; both votes."""
    moving = _translation(shift=(3, -2))
    hot = _hot_pixel_scene((W - 1, 5), noise=2000, hot=3000, span=20_000)
    mixed = EventArray(np.concatenate([moving.x, hot.x]), np.concatenate([moving.y, hot.y]),
                       np.concatenate([moving.t_us, hot.t_us]), np.concatenate([moving.p, hot.p]), W, H)
    still = _translation(shift=(0, 0), seed=4)
    kw = dict(t0_us=1_000_000, t1_us=1_020_000, height=H, width=W, radius=6)
    for ev in (moving, mixed, still):
        for vote in ("nearest", "bilinear"):
            fast = best_global_shift(ev.x, ev.y, ev.t_us, ev.p, vote=vote, **kw)
            slow = brute_force_shift(ev.x, ev.y, ev.t_us, vote=vote, **kw)
            assert fast[0] == pytest.approx(slow[0], abs=1e-9) and fast[1] == slow[1], (vote, fast, slow)
    assert best_global_shift(still.x, still.y, still.t_us, still.p, **kw) == (1.0, (0, 0))


def _real_case(path, windows=3, tau=5000, bins=11):
    """The first `windows` windows of a real recording, and flows that vary over the image (up to
    ~3 px, every bin its own) to score on them."""
    window_us = (bins - 1) * tau
    with open_events(path) as src:
        t0 = src.t_start_us
        ev = src.read(t0, t0 + windows * window_us + 1)
    h, w = ev.height, ev.width
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    flows = []
    for k in range(windows):
        base = np.stack([2.5 * np.sin(xx / 37 + k), 1.7 * np.cos(yy / 23 - k) + 0.3])
        flows.append([base * j / (bins - 1) + 0.05 * j for j in range(1, bins)])
    return EventArray(ev.x, ev.y, ev.t_us, ev.p, w, h), flows, t0


@pytest.mark.parametrize("rel", ["dvxplorer-aedat4-tonic/sample.aedat4", "ros2-evt3-db3"])
def test_eval_events_equals_the_independent_rfwl_on_real_recordings(tmp_path, rel):
    path = REAL_DIR / rel
    if not path.exists():
        pytest.skip(f"real sample {path} is absent (shared data not mounted; set EVAEDGE_REAL_DATA)")
    ev, flows, t0 = _real_case(path)
    flows_path, events_path = _write_case(tmp_path, ev, flows, t0=t0)
    report = events_report(flows_path, events_path)
    _assert_report_matches_independent(report, ev, flows, t0=t0)


def test_eval_scores_the_full_windows_run_counts(tmp_path, synth_recording):
    """A recording ending inside its second window: run counts one full window, and eval scores
    that one and says it left the partial one out."""
    events_path, flows_path = tmp_path / "cut.h5", tmp_path / "flows.h5"
    with open_events(synth_recording.events_path) as src:
        t0 = src.t_offset_us
        with DsecWriter(events_path, src.width, src.height, t0) as writer:
            writer.append(src.read(src.t_start_us, t0 + 80_000))  # 1.6 windows of 50 ms
    result = CliRunner().invoke(app, ["run", str(events_path), "-o", str(flows_path)])
    assert result.exit_code == 0, result.output
    full = int(re.search(r"(\d+) full windows", result.output).group(1))
    report = events_report(flows_path, events_path, min_events=1)
    assert report["full_windows"] == full == len(report["windows"]) == 1
    assert report["partial_windows"] == 1
    printed = CliRunner().invoke(app, ["eval", str(flows_path), "--events", str(events_path)])
    assert printed.exit_code == 0, printed.output
    assert f"of {full} full windows scored" in printed.output and "1 partial" in printed.output


def test_full_windows_groups_frames_by_window_in_bin_order():
    """Frames in any order; a window cut short by a time jump counts as partial, not full."""
    from types import SimpleNamespace

    from evaedge.evaluation.events_report import full_windows
    from evaedge.io.flowio import FlowFile

    starts = np.array([0, 0, 0, 100, 100, 500, 500, 500, 0, 500])  # N = 4 bins of 10 µs
    t = np.array([10, 30, 0, 110, 120, 510, 520, 530, 20, 500])
    fake = SimpleNamespace(t_us=t, window_start_us=starts, attrs={"tau_us": 10, "bins_per_window": 4})
    fake.bin_index = FlowFile.bin_index.fget(fake)
    full, partial = full_windows(fake)
    assert [(start, list(t[frames])) for start, frames in full] == [(0, [10, 20, 30]), (500, [510, 520, 530])]
    assert partial == 1


def test_eval_events_shows_progress_on_a_terminal(tmp_path, monkeypatch):
    flows_path, events_path = _files(tmp_path, 1.0)
    monkeypatch.setenv("FORCE_COLOR", "1")  # rich then treats stderr as a terminal
    result = CliRunner().invoke(app, ["eval", str(flows_path), "--events", str(events_path)])
    assert result.exit_code == 0, result.output
    assert "windows" in result.stderr and "1/1" in result.stderr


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
