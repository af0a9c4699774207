"""Augmentations map events and flow consistently; the self-supervised loss and the collapse figure
tell true motion from wrong motion (on synth windows with exact ground truth)."""

from __future__ import annotations

import numpy as np
import pytest

from evaedge.evaluation.metrics import rfwl
from evaedge.evaluation.events_report import WindowScorer, best_of
from evaedge.evaluation.motion import collapse_share, flow_along, peak_shape, refine_shift
from evaedge.models import augment as aug
from evaedge.models.augment import Events
from evaedge.synth import generate

TAU, BINS = 5000, 11
WINDOW = (BINS - 1) * TAU


def _windows(motion: str, seed: int, height=96, width=128, count=2, **options):
    """[(Events from the window start, flows [N,2,H,W] with flows[0] = 0)] of a synth recording."""
    rec = generate(motion=motion, seed=seed, seconds=0.05 * count, height=height, width=width,
                   bins=BINS, tau_us=TAU, **options)
    out = []
    for start in np.unique(rec.gt.window_start_us)[:count]:
        frames = np.flatnonzero(rec.gt.window_start_us == start)
        frames = frames[np.argsort(rec.gt.t_us[frames])]
        flows = np.concatenate([np.zeros((1, 2, height, width), np.float32), rec.gt.flow[frames]])
        inside = (rec.events.t_us >= start) & (rec.events.t_us <= start + WINDOW)
        ev = rec.events[np.flatnonzero(inside)]
        out.append((Events.of(ev.x, ev.y, ev.t_us - start, ev.p, height, width), flows))
    return out


def _rfwl(ev: Events, flow, t1=WINDOW, vote="bilinear") -> float:
    return rfwl(ev.x, ev.y, ev.t_us, ev.p, flow, t0_us=0, t1_us=t1, height=ev.height, width=ev.width,
                vote=vote)


@pytest.fixture(scope="module")
def mixed():
    return _windows("mixed", 11)


@pytest.fixture(scope="module")
def linear():
    return _windows("linear", 12, count=1, speed_px_s=120.0)


@pytest.mark.parametrize("transform", [
    aug.flip_x, aug.flip_y,
    lambda ev, f: aug.rot90(ev, f, k=1), lambda ev, f: aug.rot90(ev, f, k=3),
    lambda ev, f: aug.rot90(*aug.flip_x(ev, f), k=2),
])
@pytest.mark.parametrize("vote", ["bilinear", "nearest"])
def test_geometry_keeps_the_warp_exact(mixed, transform, vote):
    """Warping the moved events by the moved true flow sharpens them exactly as before."""
    for ev, flows in mixed:
        new_ev, new_flows = transform(ev, flows)
        assert new_flows.shape[-2:] == (new_ev.height, new_ev.width)
        assert new_ev.x.max() < new_ev.width and new_ev.y.max() < new_ev.height
        before, after = _rfwl(ev, flows[-1], vote=vote), _rfwl(new_ev, new_flows[-1], vote=vote)
        assert after == pytest.approx(before, rel=1e-9)
        assert vote == "bilinear" or before > 1.05  # (bilinear votes blur a sub-pixel warp)
        # and a wrong transform of the flow (the original field on the new events) is worse
        if new_flows.shape == flows.shape and not np.allclose(new_flows, flows):
            assert _rfwl(new_ev, flows[-1], vote=vote) < after


def test_rotation_turns_the_flow_vector(linear):
    ev, flows = linear[0]
    _, turned = aug.rot90(ev, flows, k=1)
    u, v = flows[-1, 0].mean(), flows[-1, 1].mean()
    assert turned[-1, 0].mean() == pytest.approx(v, rel=1e-5)
    assert turned[-1, 1].mean() == pytest.approx(-u, rel=1e-5)


def test_time_scaling_keeps_the_warp_and_scales_the_flow_by_one_over_s(linear):
    ev, flows = linear[0]
    for s in (0.5, 2.0, 1.6):
        scaled = aug.time_scale(ev, s, 0)
        # the same window flow over the scaled span sharpens as before (times rounded to 1 µs)
        assert _rfwl(scaled, flows[-1], t1=int(round(s * WINDOW))) == pytest.approx(_rfwl(ev, flows[-1]),
                                                                                   rel=1e-5)
    # per fixed duration the motion is 1/s as large: read off the time-dense ground truth
    for s in (2.0, 1.25):
        target = aug.scaled_flow_targets(flows, s)
        assert target.shape == flows.shape and np.all(target[0] == 0)
        mean_final = np.hypot(*flows[-1].reshape(2, -1).mean(1))
        assert np.hypot(*target[-1].reshape(2, -1).mean(1)) == pytest.approx(mean_final / s, rel=0.03)
    with pytest.raises(ValueError):
        aug.scaled_flow_targets(flows, 0.5)


def _rfwl_at_window_end(ev: Events, flow) -> float:
    """Nearest-vote RFWL of the events warped forward to t1 (x + (1 − a)·F), computed by hand."""
    a = ev.t_us / WINDOW
    xw, yw = ev.x + (1 - a) * flow[0, ev.y, ev.x], ev.y + (1 - a) * flow[1, ev.y, ev.x]

    def image(x, y):  # each event at its nearest pixel, if that pixel is in the image
        x, y = np.rint(x).astype(int), np.rint(y).astype(int)
        inside = (x >= 0) & (x < ev.width) & (y >= 0) & (y < ev.height)
        pix = y[inside] * ev.width + x[inside]
        img = np.bincount(pix, minlength=ev.height * ev.width).astype(float)
        return img / img.sum()
    return image(xw, yw).var() / image(ev.x.astype(float), ev.y.astype(float)).var()


def test_time_reversal_negates_the_flow(linear):
    """Played backwards with the flow negated, the window is sharpened exactly as the original is
    when warped to its other end (the reference time moves from t0 to t1)."""
    ev, flows = linear[0]
    back, back_flow = aug.reverse(ev, 0, WINDOW, flows[-1])
    assert np.all(np.diff(back.t_us) >= 0) and np.array_equal(np.sort(back.p), np.sort(1 - ev.p))
    assert np.allclose(back_flow, -flows[-1])  # a translation: −F everywhere
    reversed_score = _rfwl(back, back_flow, vote="nearest")
    assert reversed_score == pytest.approx(_rfwl_at_window_end(ev, flows[-1]), rel=1e-9)
    assert reversed_score > 1.05
    assert _rfwl(back, flows[-1], vote="nearest") < 0.8 * reversed_score  # the unreversed flow is wrong


def test_downscaling_halves_coordinates_and_flow(linear):
    ev, flows = linear[0]
    small, small_flow = aug.downscale(ev, flows, 2)
    assert (small.height, small.width) == (ev.height // 2, ev.width // 2)
    assert np.abs(small_flow[-1]).mean() == pytest.approx(np.abs(flows[-1]).mean() / 2, rel=0.02)
    assert _rfwl(small, small_flow[-1], vote="nearest") > 1.05


def test_noise_dropout_and_hot_pixels_carry_no_motion(linear):
    ev, _ = linear[0]
    rng = np.random.default_rng(0)
    assert 0.5 * len(ev) < len(aug.dropout(ev, 0.7, rng)) < 0.9 * len(ev)
    noisy = aug.add_noise(ev, 5.0, 0, WINDOW, rng)
    expected = 5.0 * ev.height * ev.width * WINDOW / 1e6
    assert len(noisy) - len(ev) == pytest.approx(expected, rel=0.2) and np.all(np.diff(noisy.t_us) >= 0)
    hot = aug.add_hot_pixels(ev, 2, 1000.0, 0, WINDOW, rng)
    added = len(hot) - len(ev)
    assert 60 < added < 140  # 2 pixels x 1 kHz x 50 ms


torch = pytest.importorskip("torch")


def test_the_loss_ranks_true_flow_above_wrong_flows():
    """Real-like synth (noise, hot pixels, textured scene): true flow scores best against zero,
    reversed, half and double flow (mean over windows and dithering draws)."""
    from evaedge.models.selfsup import EventBatch, contrast_loss

    torch.manual_seed(0)
    windows = _windows("mixed", 21, height=128, width=160, count=3, noise_rate_hz=1.0,
                       hot_pixel_fraction=2e-4) + _windows("linear", 22, height=128, width=160, count=2)
    batch = EventBatch.from_lists([(e.x, e.y, e.t_us, e.p) for e, _ in windows], TAU)
    flows = torch.from_numpy(np.stack([f for _, f in windows]).astype(np.float32))

    def loss(scale):
        return np.mean([float(contrast_loss(flows * scale, batch)) for _ in range(4)])

    true = loss(1.0)
    for wrong in (0.0, -1.0, 0.5, 2.0):
        assert true < loss(wrong), f"{wrong}x flow scored {loss(wrong):.4f}, true {true:.4f}"


def test_collapse_figure_flags_a_collapsing_flow(mixed):
    ev, flows = mixed[0]
    h, w = ev.height, ev.width
    ys, xs = np.mgrid[0:h, 0:w]
    collapse = np.stack([xs - w / 2, ys - h / 2]).astype(np.float32)  # every event pulled to the centre
    kw = dict(t0_us=0, t1_us=WINDOW, height=h, width=w)
    true = collapse_share(ev.x, ev.y, ev.t_us, ev.p, flows[-1], **kw)
    zero = collapse_share(ev.x, ev.y, ev.t_us, ev.p, np.zeros_like(flows[-1]), **kw)
    bad = collapse_share(ev.x, ev.y, ev.t_us, ev.p, collapse, **kw)
    assert bad > 1.3 * true and true < 2 * zero
    assert _rfwl(ev, collapse, vote="nearest") > _rfwl(ev, flows[-1], vote="nearest")  # RFWL alone is fooled


def test_refined_shift_reads_a_sub_pixel_translation(linear):
    ev, flows = linear[0]
    true = flows[-1].reshape(2, -1).mean(1)
    _, fine = refine_shift(ev.x, ev.y, ev.t_us, ev.p, tuple(np.rint(true)), t0_us=0, t1_us=WINDOW,
                           height=ev.height, width=ev.width)
    assert np.hypot(fine[0] - true[0], fine[1] - true[1]) <= 0.5


def _moving_marks(kind: str, motion=(3.0, 2.0), height=96, width=128, seed=5) -> Events:
    """Events of marks moving by `motion` px over the window: "stripes" (horizontal lines, whose
    motion along x no event shows) or "dots"."""
    rng = np.random.default_rng(seed)
    t = np.sort(rng.integers(0, WINDOW + 1, 6000))
    if kind == "stripes":
        y0 = rng.choice(np.arange(8, height - 8, 6), t.size)
        x = rng.uniform(0, width, t.size)
    else:
        marks = rng.uniform([8, 8], [width - 8, height - 8], (60, 2))
        x, y0 = marks[rng.integers(0, 60, t.size)].T
    x = x + motion[0] * t / WINDOW
    y = y0 + motion[1] * t / WINDOW
    keep = (x >= 0) & (x < width) & (y >= 0) & (y < height)
    return Events.of(x[keep].astype(np.int64), np.rint(y[keep]).astype(np.int64), t[keep],
                     np.ones(keep.sum(), np.int64), height, width)


def test_peak_shape_sees_the_aperture_problem():
    shapes = {}
    for kind in ("stripes", "dots"):
        ev = _moving_marks(kind)
        scores = WindowScorer(ev.x, ev.y, ev.t_us, t0_us=0, t1_us=WINDOW, height=ev.height,
                              width=ev.width).shift_scores(radius=6)
        best = best_of(scores)[1]
        shapes[kind] = (best, peak_shape(scores, best))
    (_, stripes), (best, dots) = shapes["stripes"], shapes["dots"]
    assert stripes.conditioning < 0.2 and abs(stripes.strong[1]) > 0.95  # fixed across the lines only
    assert dots.conditioning >= 0.5 and best == (3, 2)


def test_flow_along_reads_the_determined_component():
    ev = _moving_marks("stripes")
    normal_only = np.zeros((2, ev.height, ev.width), np.float32)
    normal_only[1] = 2.0  # right across the stripes, nothing along them
    assert flow_along(ev.x, ev.y, normal_only, (0.0, 1.0)) == pytest.approx(2.0)
    assert flow_along(ev.x, ev.y, normal_only, (1.0, 0.0)) == pytest.approx(0.0)
