"""widen(): wider SMR levels that compute exactly the old model's flows, and that can learn."""

import pytest

torch = pytest.importorskip("torch")

from evaedge.errors import EvaedgeError  # noqa: E402
from evaedge.models import EvaFlow, get_preset  # noqa: E402
from evaedge.models.widen import widen  # noqa: E402
from fixtures.model import randomize_flow_heads  # noqa: E402

H, W = 64, 96


def _trained_like(**changes):
    """A tiny model with random non-zero weights everywhere (as after training)."""
    torch.manual_seed(0)
    model = EvaFlow(get_preset("tiny").replace(**changes)).eval()
    return randomize_flow_heads(model, std=0.03)


@pytest.mark.parametrize("changes", [dict(), dict(separable=True, upsample="bilinear", corr_radius=1),
                                     dict(separable=True, upsample="bilinear", levels=(16, 8), hidden=(8, 8),
                                          head=(8, 8), fine_corr=4)])
def test_widened_model_gives_the_same_flows(changes):
    old = _trained_like(**changes)
    n = len(old.config.levels)
    wider_hidden = tuple(h + 8 for h in old.config.hidden[:-1]) + (old.config.hidden[-1],)
    if old.config.upsample == "bilinear":
        wider_hidden = tuple(h + 8 for h in old.config.hidden)
    new = widen(old, old.config.replace(hidden=wider_hidden, head=tuple(h + 4 for h in old.config.head))).eval()
    assert sum(p.numel() for p in new.parameters()) > sum(p.numel() for p in old.parameters())
    bins = torch.randn(2, old.config.bins, H, W)
    with torch.no_grad():
        a, b = old(bins), new(bins)
    assert float(a.abs().max()) > 0.05  # the flows are not trivially zero
    assert torch.allclose(a, b, atol=1e-5), float((a - b).abs().max())
    assert len(new.config.hidden) == n


def test_new_channels_get_gradients():
    old = _trained_like(separable=True, upsample="bilinear")
    new = widen(old, old.config.replace(hidden=tuple(h + 8 for h in old.config.hidden)))
    new(torch.randn(1, old.config.bins, H, W)).abs().mean().backward()
    # the zeroed weights from the new hidden channels into the old gates learn
    grad = new.levels[0].gru.convzr[1].weight.grad[:, old.config.hidden[0]:new.config.hidden[0]]
    assert float(grad.abs().max()) > 0


def test_only_smr_widths_may_grow():
    old = _trained_like()
    with pytest.raises(EvaedgeError, match="only the SMR"):
        widen(old, old.config.replace(corr_radius=2))
    with pytest.raises(EvaedgeError, match="narrower"):
        widen(old, old.config.replace(head=tuple(h - 1 for h in old.config.head)))
    with pytest.raises(EvaedgeError, match="convex"):
        widen(old, old.config.replace(hidden=tuple(h + 8 for h in old.config.hidden)))


def test_train_init_widens_a_narrower_checkpoint(tmp_path):
    from evaedge.models import save_checkpoint
    from evaedge.models.train import TrainOptions, Trainer

    old = _trained_like(separable=True, upsample="bilinear")
    save_checkpoint(tmp_path / "narrow.pt", old)
    wide = old.config.replace(hidden=tuple(h + 8 for h in old.config.hidden))
    from evaedge.models.data import index_windows
    from evaedge.synth.recording import synthesize

    tau_us = int(old.meta.get("tau_us", 5000))
    synthesize(tmp_path / "rec", seconds=0.05, height=H, width=W, seed=5, motion="mixed",
               tau_us=tau_us, bins=old.config.bins)
    data = index_windows([tmp_path / "rec"], bins=old.config.bins, tau_us=tau_us)
    logged = []
    trainer = Trainer(wide, data, TrainOptions(out=str(tmp_path / "out.pt"), steps=1, crop=(H, W),
                                               init=str(tmp_path / "narrow.pt")), log=logged.append)
    assert any("widened" in line for line in logged)
    bins = torch.randn(1, old.config.bins, H, W)
    with torch.no_grad():
        assert torch.allclose(old(bins), trainer.model.eval()(bins), atol=1e-5)
