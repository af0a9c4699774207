"""The synthetic recording generator: determinism, exact ground truth, the camera model, the CLI."""

from __future__ import annotations

import importlib
import json

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from evaedge.cli import app
from evaedge.errors import EvaedgeError
from evaedge.synth.recording import SynthConfig, generate, iter_chunks, scene_for
from evaedge.synth.camera import CameraConfig, EventCamera
from evaedge.synth.motion import MOTIONS
from fixtures.synth import SYNTH_T0_US, brightness_errors, small_config


def _arrays(rec):
    e, g = rec.events, rec.gt
    return [e.x, e.y, e.t_us, e.p, g.flow, g.valid, g.t_us, g.window_start_us]


# ---- determinism ----

@pytest.mark.parametrize("motion", MOTIONS)
def test_same_seed_gives_identical_arrays(motion):
    a, b = generate(small_config(motion=motion)), generate(small_config(motion=motion))
    for x, y in zip(_arrays(a), _arrays(b)):
        assert x.dtype == y.dtype and x.tobytes() == y.tobytes()


def test_different_seeds_differ():
    a, b = generate(small_config(seed=1)), generate(small_config(seed=2))
    assert len(a.events) != len(b.events) or not np.array_equal(a.events.x, b.events.x)
    assert not np.allclose(a.gt.flow, b.gt.flow)


def test_streamed_chunks_equal_whole_recording():
    cfg = small_config(motion="curved")
    whole = generate(cfg)
    chunks = list(iter_chunks(cfg))
    assert len(chunks) == cfg.num_windows + 1  # + the τ tail that completes the last bin
    t = np.concatenate([c.events.t_us for c in chunks])
    assert np.array_equal(t, whole.events.t_us)


# ---- events ----

@pytest.mark.parametrize("motion", MOTIONS)
def test_events_are_sorted_in_sensor_and_in_span(motion):
    cfg = small_config(motion=motion)
    ev = generate(cfg, gt="none").events
    assert len(ev) > 1000
    assert np.all(np.diff(ev.t_us) >= 0)
    assert ev.t_us[0] >= cfg.t0_us
    assert ev.t_us[-1] <= cfg.t0_us + cfg.num_windows * cfg.window_us + cfg.tau_us
    assert ev.x.max() < cfg.width and ev.y.max() < cfg.height
    assert set(np.unique(ev.p)) == {0, 1}
    assert ev.x.dtype == np.uint16 and ev.t_us.dtype == np.int64 and ev.p.dtype == np.uint8


@pytest.mark.parametrize("motion", [m for m in MOTIONS if m != "objects"])  # a still camera: sparse
def test_event_density_is_dsec_like(motion):
    """Between 0.2 and 5 events per pixel per 100 ms (DSEC bins are in that range)."""
    cfg = small_config(motion=motion, seconds=0.2, height=96, width=128, speed_px_s=None)
    ev = generate(cfg, gt="none").events
    per_px_100ms = len(ev) / (cfg.height * cfg.width) / (cfg.seconds / 0.1)
    assert 0.2 < per_px_100ms < 5.0, per_px_100ms


def test_events_fire_on_moving_edges():
    """Under a translation, events sit where the image gradient along the motion is strong."""
    cfg = small_config(motion="linear", seconds=0.1, noise_rate_hz=0.0)
    ev = generate(cfg, gt="none").events
    scene = scene_for(cfg)
    t_mid = 0.05
    frame = scene.render(t_mid)
    v = scene.layers[0].trajectory.shift.rate
    gy, gx = np.gradient(frame.astype(np.float64))
    along = np.abs(gx * v[0] + gy * v[1]) / np.hypot(*v)
    near = ev.time_slice(cfg.t0_us + 49_000, cfg.t0_us + 51_000)
    at_events = along[near.y.astype(int), near.x.astype(int)].mean()
    assert at_events > 3 * along.mean()


def test_finer_render_steps_give_the_same_events():
    """Timestamps are interpolated between render steps, so a 4x finer step changes little."""
    coarse = generate(small_config(motion="linear", seconds=0.05, noise_rate_hz=0.0), gt="none")
    fine = generate(small_config(motion="linear", seconds=0.05, noise_rate_hz=0.0,
                                 max_step_us=125.0), gt="none")
    a, b = coarse.events, fine.events
    assert abs(len(a) - len(b)) < 0.02 * len(a)
    span = (a.t_us[0], a.t_us[-1] + 1)
    ha, hb = np.histogram(a.t_us, 10, span)[0], np.histogram(b.t_us, 10, span)[0]
    assert np.all(np.abs(ha - hb) <= 0.05 * ha + 5)
    counts = [np.bincount(e.y.astype(int) * 96 + e.x, minlength=64 * 96) for e in (a, b)]
    assert np.mean(np.abs(counts[0] - counts[1]) > 1) < 0.02


def test_camera_multiple_crossings_and_interpolated_times():
    """A log-intensity ramp of 1.0 over one step with C = 0.2 (no mismatch) gives 5 ON events at
    the linearly interpolated crossing times (start offset inside the dead band: 4 or 5)."""
    rng = np.random.default_rng(0)
    cfg = CameraConfig(contrast=0.2, contrast_std=0.0, refractory_us=0.0, noise_rate_hz=0.0)
    cam = EventCamera(np.zeros((1, 1), np.float32), 0.0, cfg, rng)
    ref = float(cam.ref[0])
    pix, t, p = cam.step(np.full((1, 1), 1.0, np.float32), 1000.0)
    levels = ref + 0.2 * np.arange(1, 6)
    levels = levels[levels <= 1.0 + 1e-6]
    assert len(t) == len(levels) and np.all(p == 1) and np.all(pix == 0)
    assert np.allclose(t, levels * 1000.0, atol=1e-2)
    pix, t, p = cam.step(np.zeros((1, 1), np.float32), 2000.0)  # back down: OFF events
    assert len(t) >= 4 and np.all(p == 0) and np.all(np.diff(t) >= 0)


def test_camera_refractory_drops_fast_repeats():
    rng = np.random.default_rng(0)
    cfg = CameraConfig(contrast=0.2, contrast_std=0.0, refractory_us=300.0, noise_rate_hz=0.0)
    cam = EventCamera(np.zeros((1, 1), np.float32), 0.0, cfg, rng)
    _, t, _ = cam.step(np.full((1, 1), 1.0, np.float32), 1000.0)  # crossings 200 µs apart
    assert 2 <= len(t) <= 3 and np.all(np.diff(t) >= 300.0)


def test_camera_noise_rate_and_silence():
    rng = np.random.default_rng(0)
    frame = np.zeros((50, 50), np.float32)
    cam = EventCamera(frame, 0.0, CameraConfig(noise_rate_hz=0.0), rng)
    assert len(cam.step(frame.copy(), 1e5)[0]) == 0  # static scene, no noise: silence
    cam = EventCamera(frame, 0.0, CameraConfig(noise_rate_hz=20.0), rng)
    n = sum(len(cam.step(frame.copy(), (k + 1) * 1e4)[0]) for k in range(10))
    expected = 20.0 * 2500 * 0.1
    assert abs(n - expected) < 5 * np.sqrt(expected)


# ---- ground truth ----

def test_frame_timing_and_window_layout():
    cfg = small_config(seconds=0.1)
    gt = generate(cfg).gt
    n = cfg.bins - 1
    assert gt.flow.shape == (cfg.num_windows * n, 2, cfg.height, cfg.width)
    assert gt.valid.shape == (cfg.num_windows * n, cfg.height, cfg.width)
    j = np.tile(np.arange(1, n + 1), cfg.num_windows)
    w = np.repeat(np.arange(cfg.num_windows), n)
    assert np.array_equal(gt.window_start_us, SYNTH_T0_US + w * n * cfg.tau_us)
    assert np.array_equal(gt.t_us, gt.window_start_us + j * cfg.tau_us)
    final = generate(cfg, gt="final").gt
    assert np.array_equal(final.t_us, gt.t_us[j == n])
    assert np.array_equal(final.flow, gt.flow[j == n])


def test_linear_flow_is_proportional_and_out_of_frame_invalid():
    cfg = small_config(motion="linear", seconds=0.05, speed_px_s=300.0)
    gt = generate(cfg).gt
    n = cfg.bins - 1
    final = gt.flow[n - 1]
    for j in range(1, n + 1):
        assert np.allclose(gt.flow[j - 1], final * j / n, atol=1e-3)
    assert np.ptp(final[0]) < 1e-4 and np.hypot(*final[:, 0, 0]) > 3.0  # uniform, moving
    ys, xs = np.mgrid[0:cfg.height, 0:cfg.width]
    px, py = xs + final[0], ys + final[1]
    inside = (px >= 0) & (px <= cfg.width - 1) & (py >= 0) & (py <= cfg.height - 1)
    assert np.array_equal(gt.valid[n - 1], inside) and not inside.all()


def test_curved_intermediate_flow_is_not_linear_interpolation():
    """The case EVA-Flow is built for: F(0→t_j) departs from (j/(N−1))·F(0→t_N−1)."""
    deviations = []
    for seed in range(3):
        cfg = small_config(motion="curved", seconds=0.1, bins=21, seed=seed, speed_px_s=160.0)
        flow = generate(cfg).gt.flow[:20]
        lerp = flow[-1][None] * (np.arange(1, 21) / 20)[:, None, None, None]
        deviations.append(np.abs(flow - lerp).max())
    assert min(deviations) > 0.3, deviations


@pytest.mark.parametrize("motion", MOTIONS)
def test_flow_carries_brightness(motion):
    """The ground truth is exact: the scene point seen at x at the window start has the same log
    intensity at x + flow at every bin centre (valid pixels), unlike at x (no motion)."""
    cfg = small_config(motion=motion, seconds=0.1, bins=21, height=96, width=128)
    _, checks = brightness_errors(cfg)
    moved = []
    for k, (valid_share, median, p995, change) in zip((4, 9, 14, 19), checks):
        assert valid_share > 0.5
        assert median < 1e-4 and p995 < 0.01, (k, p995)
        moved.append(change)
    assert max(moved) > 0.02  # the scene did move: a zero flow would not pass


def test_mixed_marks_occlusions_invalid():
    cfg = small_config(motion="mixed", seconds=0.1, objects=4, height=96, width=128)
    gt = generate(cfg).gt
    scene = scene_for(cfg)
    assert len(scene.layers) == 5
    inside_invalid = []
    for k in range(len(gt.t_us)):
        ys, xs = np.mgrid[0:cfg.height, 0:cfg.width]
        px, py = xs + gt.flow[k, 0], ys + gt.flow[k, 1]
        inside = (px >= 0) & (px <= cfg.width - 1) & (py >= 0) & (py <= cfg.height - 1)
        inside_invalid.append((~gt.valid[k] & inside).mean())
    assert max(inside_invalid) > 0.001  # occluded (or sprite-edge) pixels that stay in frame
    assert gt.valid.mean() > 0.6


def _metrics():
    metrics = importlib.import_module("evaedge.evaluation.metrics")
    if not hasattr(metrics, "rfwl"):
        pytest.skip("evaedge.evaluation.metrics.rfwl is not there yet (issue 2 item 5)")
    return metrics


def _window(motion, seed):
    cfg = small_config(motion=motion, seconds=0.1, bins=21, height=96, width=128, seed=seed)
    rec = generate(cfg)
    t0, t1 = int(rec.gt.window_start_us[-1]), int(rec.gt.t_us[-1])
    kw = dict(t0_us=t0, t1_us=t1, height=cfg.height, width=cfg.width)
    return rec, rec.events.time_slice(t0, t1 + 1), kw


def test_rfwl_of_ground_truth_exceeds_one():
    """Events lie on moving edges: warping them by the true flow sharpens them (RFWL > 1), the
    reversed flow blurs them."""
    metrics = _metrics()
    rec, ev, kw = _window("linear", 7)
    good = metrics.rfwl(ev.x, ev.y, ev.t_us, ev.p, rec.gt.flow[-1], **kw)
    bad = metrics.rfwl(ev.x, ev.y, ev.t_us, ev.p, -rec.gt.flow[-1], **kw)
    assert good > 1.5 and bad < 1.0


def test_time_dense_ground_truth_beats_linear_on_curved():
    """On curved motion, warping each 5 ms segment of events by its own bin's flow (the
    time-dense ground truth) sharpens more than the final flow scaled linearly in time."""
    metrics = _metrics()
    rec, ev, kw = _window("curved", 3)
    gt, (h, w) = rec.gt, rec.gt.flow.shape[2:]
    t0 = kw["t0_us"]
    dense, lo = np.zeros((h, w)), t0
    for k in range(len(gt.t_us)):
        seg = ev.time_slice(lo, int(gt.t_us[k]) + 1)
        dense += metrics.iwe(seg.x, seg.y, seg.t_us, seg.p, gt.flow[k], t0_us=t0,
                             t1_us=int(gt.t_us[k]), height=h, width=w)
        lo = int(gt.t_us[k]) + 1
    plain = metrics.iwe(ev.x, ev.y, ev.t_us, ev.p, np.zeros((2, h, w)), **kw)
    dense_rfwl = (dense / dense.sum()).var() / (plain / plain.sum()).var()
    final_rfwl = metrics.rfwl(ev.x, ev.y, ev.t_us, ev.p, gt.flow[-1], **kw)
    assert dense_rfwl > final_rfwl > 1.2


# ---- configuration errors ----

@pytest.mark.parametrize("overrides, words", [
    (dict(motion="spiral"), "unknown motion"),
    (dict(seconds=0.01), "shorter than one window"),
    (dict(bins=1), "bins"),
    (dict(height=2), "size"),
    (dict(contrast=0.0), "contrast"),
])
def test_bad_config_is_a_clear_error(overrides, words):
    with pytest.raises(EvaedgeError, match=words):
        small_config(**overrides)


def test_odd_sizes_are_fine():
    rec = generate(small_config(height=37, width=53, seconds=0.05, motion="rotation"))
    assert rec.gt.flow.shape[2:] == (37, 53) and rec.events.x.max() < 53


# ---- the command ----

def test_cli_writes_both_files(tmp_path):
    out = tmp_path / "rec"
    result = CliRunner().invoke(app, ["synth", str(out), "--seconds", "0.1", "--height", "48",
                                      "--width", "64", "--bins", "11", "--motion", "curved",
                                      "--seed", "4", "--t0-us", "2000000", "--noise-rate", "0.5"])
    assert result.exit_code == 0, result.output
    assert "events.h5" in result.output and "flow_gt.h5" in result.output
    with h5py.File(out / "events.h5") as f:
        assert {"events", "ms_to_idx", "t_offset"} <= set(f)
        assert int(f["t_offset"][()]) == 2_000_000
        assert f["events/x"].dtype == np.uint16 and f["events/t"].dtype == np.uint32
        n = f["events/t"].shape[0]
    with h5py.File(out / "flow_gt.h5") as f:
        assert f["flow"].shape == (20, 2, 48, 64) and f["valid"].shape == (20, 48, 64)
        assert f["flow"].dtype == np.float32 and f["valid"].dtype == bool
        assert int(f.attrs["tau_us"]) == 5000 and int(f.attrs["bins_per_window"]) == 11
        assert f.attrs["motion"] == "curved" and int(f.attrs["seed"]) == 4
        assert int(f["window_start_us"][0]) == 2_000_000
    rec = generate(SynthConfig(seconds=0.1, height=48, width=64, bins=11, motion="curved",
                               seed=4, t0_us=2_000_000, noise_rate_hz=0.5))
    assert n == len(rec.events)


def test_files_match_memory_and_read_back(synth_recording):
    from evaedge.events import read_events
    from evaedge.io.flowio import read_flow_file

    rec = generate(synth_recording.config)
    ev = read_events(synth_recording.events_path)
    assert (ev.width, ev.height) == (synth_recording.config.width, synth_recording.config.height)
    for name in ("x", "y", "t_us", "p"):
        assert np.array_equal(getattr(ev, name), getattr(rec.events, name))
    flows = read_flow_file(synth_recording.flow_path)
    assert np.array_equal(flows.flow, rec.gt.flow) and np.array_equal(flows.valid, rec.gt.valid)
    assert np.array_equal(flows.t_us, rec.gt.t_us)
    assert synth_recording.num_frames == len(flows.t_us) == 20


@pytest.mark.parametrize("args, words", [
    (["--motion", "spiral"], "unknown motion"),
    (["--seconds", "0.01"], "shorter than one window"),
    (["--tau", "5parsec"], "cannot read duration"),
])
def test_cli_bad_arguments(tmp_path, args, words):
    result = CliRunner().invoke(app, ["synth", str(tmp_path / "x"), *args])
    assert result.exit_code != 0
    assert words in result.output
    assert not (tmp_path / "x" / "events.h5").exists()


def test_cli_out_dir_is_a_file(tmp_path):
    target = tmp_path / "file"
    target.write_text("not a folder")
    result = CliRunner().invoke(app, ["synth", str(target), "--seconds", "0.1", "--height", "16",
                                      "--width", "16", "--bins", "11"])
    assert result.exit_code == 1 and "expected a folder" in result.output


def test_randomized_config_draws_and_honours_overrides():
    from evaedge.synth.recording import randomized_config

    configs = [randomized_config(s, height=48, width=64, seconds=0.05, bins=11) for s in range(12)]
    assert configs[3] == randomized_config(3, height=48, width=64, seconds=0.05, bins=11)
    assert all(c.height == 48 and c.width == 64 and c.bins == 11 for c in configs)
    assert len({c.motion for c in configs}) >= 3 and len({c.contrast for c in configs}) == 12
    assert len(generate(configs[0], gt="final").gt.t_us) == 1


def test_objects_motion_still_background_gives_zero_flow_and_only_noise():
    """--motion objects: a still camera; events off the objects are noise, their flow is zero."""
    cfg = small_config(motion="objects", seconds=0.1, noise_rate_hz=0.5)
    rec = generate(cfg)
    scene = scene_for(cfg)
    assert 1 <= len(scene.layers) - 1 <= 3
    cover = np.zeros((cfg.height, cfg.width), bool)  # pixels any object touches in the recording
    for t_s in np.linspace(0, cfg.seconds, 41):
        for a in scene.alpha_maps(scene.poses(t_s)):
            cover |= a > 0.01
    background = ~cover
    assert background.mean() > 0.2
    zero = rec.gt.flow[:, :, background]
    assert np.abs(zero).max() == 0.0
    ev = rec.events
    off = background[ev.y.astype(int), ev.x.astype(int)]
    span_s = (ev.t_us[-1] - ev.t_us[0]) / 1e6
    rate = off.sum() / background.sum() / span_s  # events per background pixel per second
    assert 0.25 < rate < 1.0, rate  # the noise rate, nothing from the still texture
    on_rate = (~off).sum() / cover.sum() / span_s
    assert on_rate > 20 * rate, (on_rate, rate)  # per pixel, objects fire far more than noise


def test_hot_pixels_fire_at_their_rate_with_one_polarity():
    rng = np.random.default_rng(1)
    frame = np.zeros((40, 50), np.float32)
    cam = EventCamera(frame, 0.0, CameraConfig(noise_rate_hz=0.0, hot_pixel_fraction=0.01,
                                               hot_pixel_rate_hz=200.0), rng)
    assert cam.hot_pix.size == 20
    pix, t, p = [], [], []
    for k in range(1, 101):  # 1 s in 10 ms steps
        a, b, c = cam.step(frame.copy(), k * 1e4)
        pix.append(a), t.append(b), p.append(c)
    pix, t, p = np.concatenate(pix), np.concatenate(t), np.concatenate(p)
    assert set(np.unique(pix)) <= set(cam.hot_pix.tolist())
    counts = np.bincount(pix, minlength=frame.size)[cam.hot_pix]
    expected = cam.hot_rate_hz  # 1 s
    assert np.all(np.abs(counts - expected) < 5 * np.sqrt(expected) + 3)
    pol = dict(zip(cam.hot_pix.tolist(), cam.hot_pol.tolist()))
    assert all(pol[i] == q for i, q in zip(pix.tolist(), p.tolist()))
    off = EventCamera(frame, 0.0, CameraConfig(noise_rate_hz=0.0), np.random.default_rng(1))
    assert off.hot_pix.size == 0 and len(off.step(frame.copy(), 1e5)[0]) == 0


def test_cli_randomize_and_hot_pixels(tmp_path):
    from evaedge.synth.recording import randomized_config

    runner = CliRunner()
    args = ["--seconds", "0.05", "--height", "32", "--width", "48", "--bins", "11"]
    r = runner.invoke(app, ["synth", str(tmp_path / "r"), "--randomize", "--seed", "206", *args])
    assert r.exit_code == 0, r.output
    cfg = randomized_config(206, seconds=0.05, height=32, width=48, bins=11)
    with h5py.File(tmp_path / "r" / "flow_gt.h5") as f:
        assert f.attrs["motion"] == cfg.motion and f.attrs["seed"] == 206
    assert f"motion {cfg.motion}" in r.output
    o = runner.invoke(app, ["synth", str(tmp_path / "o"), "--randomize", "--seed", "206",
                            "--motion", "curved", "--speed", "20", "--spin", "0", *args])
    assert o.exit_code == 0, o.output
    with h5py.File(tmp_path / "o" / "flow_gt.h5") as f:
        drawn = json.loads(f.attrs["synth_config"])
    assert (drawn["motion"], drawn["speed_px_s"], drawn["spin"]) == ("curved", 20.0, 0.0)
    assert drawn["contrast"] == cfg.contrast  # the rest is still the seed's draw
    h = runner.invoke(app, ["synth", str(tmp_path / "h"), "--hot-pixels", "0.05", "--motion",
                            "objects", *args])
    assert h.exit_code == 0, h.output
    bad = runner.invoke(app, ["synth", str(tmp_path / "b"), "--hot-pixels", "0.5", *args])
    assert bad.exit_code == 1 and "hot_pixel_fraction" in bad.output


def test_spin_zero_objects_do_not_turn():
    scene = scene_for(small_config(motion="objects", spin=0.0))
    assert all(layer.trajectory.angle.is_constant for layer in scene.layers[1:])
    spun = scene_for(small_config(motion="objects"))
    assert not all(layer.trajectory.angle.is_constant for layer in spun.layers[1:])


# ---- camera shake (issue 12) ----

def _shake(seed=1):
    return generate(small_config(motion="shake", seconds=0.05, height=96, width=128, seed=seed))


def _segmented_iwe(metrics, ev, gt, flows, t0):
    """IWE of a window whose events in (t_{j-1}, t_j] are warped by flows[j] to t0."""
    h, w = gt.flow.shape[2:]
    image, lo = np.zeros((h, w)), t0
    for k, flow in enumerate(flows):
        seg = ev.time_slice(lo, int(gt.t_us[k]) + 1)
        image += metrics.iwe(seg.x, seg.y, seg.t_us, seg.p, flow, t0_us=t0, t1_us=int(gt.t_us[k]),
                             height=h, width=w)
        lo = int(gt.t_us[k]) + 1
    return image / image.sum()


def test_shake_ground_truth_is_exact_and_interpolating_it_errs():
    """Events warped bin by bin with the shake ground truth sharpen (RFWL > 1 = zero flow), more than
    with the final flow interpolated in time, which misses the motion's turn by over a pixel."""
    metrics = _metrics()
    rec = _shake()
    gt, n = rec.gt, rec.config.bins - 1
    t0, t1 = int(gt.window_start_us[0]), int(gt.t_us[n - 1])
    ev = rec.events.time_slice(t0, t1 + 1)
    interp = [gt.flow[n - 1] * (j + 1) / n for j in range(n)]
    plain = _segmented_iwe(metrics, ev, gt, [np.zeros_like(f) for f in interp], t0).var()
    dense = _segmented_iwe(metrics, ev, gt, gt.flow[:n], t0).var() / plain
    linear = _segmented_iwe(metrics, ev, gt, interp, t0).var() / plain
    assert dense > 1.3 and dense > linear + 0.2, (dense, linear)
    valid = gt.valid[:n]
    err = np.linalg.norm(gt.flow[:n] - np.stack(interp), axis=1)[valid].mean()
    assert err > 1.0, err


def test_shake_turns_back_inside_a_window_and_is_deterministic():
    rec = _shake(seed=2)
    n = rec.config.bins - 1
    centre = rec.gt.flow[:n, :, 48, 64]  # [n, 2] displacement of the centre pixel over the window
    reach = np.linalg.norm(centre, axis=1)
    assert reach.max() > 2.0  # several px inside 50 ms
    assert reach.max() > np.linalg.norm(centre[-1]) + 0.5  # it went further, then came back
    again = _shake(seed=2)
    for x, y in zip(_arrays(rec), _arrays(again)):
        assert x.tobytes() == y.tobytes()


def test_randomize_draws_shake_without_changing_other_seeds():
    """Seeds that do not shake keep the configs they had before shake was added (values pinned
    from that version)."""
    from evaedge.synth.recording import randomized_config

    before = {0: ("mixed", 0.11293399804244042), 1: ("curved", 0.24188730388084076),
              2: ("rotation", 0.28416561884698127), 7: ("objects", 0.29880666237519593)}
    configs = {s: randomized_config(s, height=48, width=64, seconds=0.05, bins=11) for s in range(12)}
    assert {s: (configs[s].motion, configs[s].contrast) for s in before} == before
    assert configs[3].motion == "shake" and configs[3].contrast == 0.17535876050622112
    assert sum(c.motion == "shake" for c in configs.values()) >= 2


def _edge_orientation_order(tex: np.ndarray) -> float:
    """|mean of exp(4iθ)| over gradient directions θ, weighted by gradient size: 1 when every edge
    runs along one of two perpendicular directions, about 0 for edges of every direction."""
    gy, gx = np.gradient(tex.astype(np.float64))
    weight = np.hypot(gx, gy)
    return float(np.abs((weight * np.exp(4j * np.arctan2(gy, gx))).sum()) / weight.sum())


def test_blocks_texture_is_squared_to_one_orientation():
    from evaedge.synth.scene import dead_leaves

    for seed in (1, 2):
        blocks = dead_leaves(np.random.default_rng(seed), 256, structured=True)
        leaves = dead_leaves(np.random.default_rng(seed), 256)
        # (the smooth shading under the shapes and the pixel grain have no orientation)
        assert _edge_orientation_order(blocks) > 0.3 > 0.15 > _edge_orientation_order(leaves)


def test_blocks_recording_needs_no_photographs(monkeypatch):
    import evaedge.synth.recording as recording

    monkeypatch.setattr(recording, "require", lambda: pytest.fail("blocks asked for scikit-image"))
    rec = generate(motion="linear", seed=3, seconds=0.1, height=48, width=64, texture="blocks")
    assert rec.events.x.size > 0
