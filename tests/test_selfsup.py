"""The self-supervised, time-dense contrast-maximisation loss (evaedge.models.selfsup)."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from evaedge.synth.recording import generate  # noqa: E402
from evaedge.models import get_preset  # noqa: E402
from evaedge.models.evaflow import EvaFlow  # noqa: E402
from evaedge.models.selfsup import EventBatch, contrast_loss, selfsup_loss  # noqa: E402
from fixtures.synth import small_config  # noqa: E402


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _window(motion: str, seed: int):
    """One 50 ms window (11 bins of 5 ms) of a synth recording: its events as an EventBatch and its
    time-dense ground truth as flows [1, 11, 2, H, W] (bin 0 = zero flow)."""
    cfg = small_config(motion=motion, seed=seed, seconds=0.05)
    rec = generate(cfg)
    n, gt = cfg.bins, rec.gt
    t0 = int(gt.window_start_us[0])
    ev = rec.events.time_slice(t0, t0 + cfg.window_us + 1)
    events = EventBatch.from_lists([(ev.x, ev.y, ev.t_us - t0, ev.p)], cfg.tau_us)
    flows = np.concatenate([np.zeros((1, 2, cfg.height, cfg.width), np.float32), gt.flow[:n - 1]])
    return events, torch.from_numpy(flows)[None]


@pytest.mark.parametrize("motion, seed", [("linear", 0), ("shake", 1)])
def test_true_flow_scores_best(motion, seed):
    """Lower for the true time-dense flow than for zero, reversed, halved or doubled flow; on
    shake also lower than the final flow interpolated in time (the motion turns in the window)."""
    torch.manual_seed(0)
    events, true = _window(motion, seed)
    n = true.shape[1]
    interp = true[:, -1:] * torch.linspace(0, 1, n).view(1, n, 1, 1, 1)
    loss = {name: float(selfsup_loss(f, events)) for name, f in
            [("true", true), ("zero", true * 0), ("reversed", -true), ("half", true * 0.5),
             ("double", true * 2), ("interpolated", interp)]}
    assert abs(loss["zero"] - 1.0) < 0.01  # normalised by the zero-flow score
    others = {k: v for k, v in loss.items() if k not in ("true", "interpolated")}
    assert all(loss["true"] < v - 0.02 for v in others.values()), loss
    if motion == "shake":
        assert loss["true"] < loss["interpolated"] - 0.05, loss


def test_events_out_of_frame_earn_nothing():
    """A flow that pushes every event out of the image scores no better than zero flow."""
    events, true = _window("linear", 0)
    far = torch.zeros_like(true)
    far[:, 1:, 0] = 500.0
    assert float(contrast_loss(far, events)) == pytest.approx(1.0, abs=1e-6)
    half_out = true.clone()
    half_out[:, 1:, 0, :, 48:] = 500.0  # the right half of the events leave, the left half are true
    assert float(contrast_loss(half_out, events)) > float(contrast_loss(true, events))


def test_gradients_reach_every_bin_of_the_model():
    torch.manual_seed(0)
    cfg = get_preset("tiny")
    model = EvaFlow(cfg)
    for level in model.levels:  # the heads start at zero; give them weights so flows vary
        torch.nn.init.normal_(level.head.conv2.weight, std=0.1)
    events, _ = _window("shake", 1)
    n, h, w = cfg.bins, 64, 96
    # re-time the window's events onto the tiny preset's bins (τ = 5 ms, 5 bins): first 20 ms
    keep = events.t[0] <= n - 1
    ev = EventBatch(*(getattr(events, k)[:, keep] for k in ("x", "y", "t", "p", "mask")))
    bins = torch.rand(2, n, h, w)
    flows = model(bins)
    flows.retain_grad()
    batch = EventBatch(*(torch.cat([getattr(ev, k)] * 2) for k in ("x", "y", "t", "p", "mask")))
    selfsup_loss(flows, batch).backward()
    per_bin = flows.grad.abs().sum(dim=(0, 2, 3, 4))
    assert torch.all(per_bin[1:] > 0), per_bin
    assert all(p.grad is not None for p in model.parameters() if p.requires_grad)


def test_padding_is_ignored():
    """Padding entries (mask False) change nothing."""
    torch.manual_seed(0)
    events, true = _window("linear", 0)
    pad = 500
    padded = EventBatch(*(torch.cat([getattr(events, k), torch.zeros(1, pad, dtype=getattr(events, k).dtype)],
                                    dim=1) for k in ("x", "y", "t", "p", "mask")))
    a = float(contrast_loss(true, events, jitter=False))
    b = float(contrast_loss(true, padded, jitter=False))
    assert a == pytest.approx(b, rel=1e-5)
