"""The `edge` preset's blocks (separable GRU, conv bilinear), its export, and models by name."""

from __future__ import annotations

from pathlib import Path

import pytest

torch = pytest.importorskip("torch")

import torch.nn.functional as F  # noqa: E402

from evaedge.errors import EvaedgeError  # noqa: E402
from evaedge.models import EvaFlow, get_preset, load_checkpoint  # noqa: E402
from evaedge.models.checkpoint import read_checkpoint  # noqa: E402
from evaedge.models.layers import ConvGRU, SeparableConv  # noqa: E402
from evaedge.models.resample import ShuffleBilinear  # noqa: E402
from fixtures.model import randomize_flow_heads  # noqa: E402

pytestmark = pytest.mark.torch
REPO = Path(__file__).resolve().parent.parent
H, W = 64, 96


def _edge(seed=0, **changes):
    """The edge preset with random (non-zero) flow heads."""
    torch.manual_seed(seed)
    model = EvaFlow(get_preset("edge").replace(**changes)).eval()
    return randomize_flow_heads(model, std=0.003)  # flows of a few pixels


@pytest.mark.parametrize("factor", [2, 4, 8])
def test_shuffle_bilinear_is_bilinear_interpolation(factor):
    x = torch.randn(2, 3, 5, 7) * 10
    ours = ShuffleBilinear(factor)(x)
    ref = F.interpolate(x, scale_factor=float(factor), mode="bilinear", align_corners=False)
    assert ours.shape == ref.shape
    assert (ours - ref).abs().max() <= 1e-5 * x.abs().max()


def test_separable_gru_pads_its_input_to_a_block_of_16_channels():
    gru = ConvGRU(32, 91, separable=True)  # 123 channels -> 128
    assert isinstance(gru.convzr, SeparableConv) and gru.pad == 5
    assert gru.convzr[0].in_channels == 128 and gru.convzr[0].groups == 128
    h, x = torch.randn(1, 32, 4, 6), torch.randn(1, 91, 4, 6)
    assert gru(h, x).shape == h.shape
    # the input in parts (what SMRLevel hands it): the same numbers, bit for bit
    assert torch.equal(gru(h, [x[:, :60], x[:, 60:]]), gru(h, x))
    assert ConvGRU(32, 96, separable=True).pad == 0
    assert ConvGRU(32, 91).pad == 0 and isinstance(ConvGRU(32, 91).convzr, torch.nn.Conv2d)


def test_resample_shuffle_gives_the_resize_numbers_with_the_same_weights():
    a = _edge(resample="resize")
    b = _edge(resample="shuffle")
    b.load_state_dict(a.state_dict())
    bins = torch.randn(1, 5, H, W)
    with torch.no_grad():
        fa, fb = a(bins), b(bins)
    assert fa[:, 1:].abs().max() > 1e-3
    assert (fa - fb).abs().max() <= 1e-4


def test_edge_step_loop_matches_window_forward():
    model = _edge()
    bins = torch.randn(1, 5, H, W)
    state = [torch.randn_like(s) for s in model.initial_state(1, H, W)]
    flows = []
    with torch.no_grad():
        window = model(bins)
        for j in range(5):
            flow, state = model.step(bins[:, j:j + 1], state, torch.full((1,), float(j == 0)))
            flows.append(torch.zeros_like(flow) if j == 0 else flow)
    assert window[:, 1:].abs().max() > 1e-3
    # float rounding only (one batched encoder call against per-bin calls)
    assert (torch.stack(flows, dim=1) - window).abs().max() <= 1e-5 * (1 + window.abs().max())


def test_edge_preset_is_cheaper_than_small_and_has_no_quarter_level():
    from evaedge.models import count_macs

    edge, small = get_preset("edge"), get_preset("small")
    assert edge.levels == (32, 16, 8) and edge.separable and edge.upsample == "bilinear"
    # the default model's encoder fits it: scripts/train_edge.sh trains it with --init-encoder
    assert (edge.enc_channels, edge.enc_blocks) == (small.enc_channels, small.enc_blocks)
    assert count_macs(EvaFlow(edge), 288, 352) * 5 < count_macs(EvaFlow(small), 288, 352)


def test_shipped_small_checkpoint_loads_unchanged():
    """New config fields default to the old behaviour: same config, same tensors, strict load."""
    path = REPO / "models" / "evaflow-small-synth.pt"
    raw = read_checkpoint(path)
    model = load_checkpoint(path)
    assert not model.config.separable and model.config.resample == "resize"
    state = model.state_dict()
    assert set(state) == set(raw["model"])
    assert all(torch.equal(state[k], raw["model"][k]) for k in state)


def test_edge_exports_with_parity(tmp_path):
    pytest.importorskip("onnxruntime")
    from evaedge.export import export_model

    report = export_model(_edge(), tmp_path / "edge.onnx", height=H, width=W, dynamic=True)
    assert len(report.parity) == 2 and report.max_parity_px <= 1e-4
    assert report.contract.preset == "edge" and report.contract.height is None  # symbolic H/W
    shuffled = export_model(_edge(resample="shuffle"), tmp_path / "shuffle.onnx", height=H, width=W)
    assert shuffled.max_parity_px <= 1e-4
    assert shuffled.macs.count("Resize") == 0  # bilinear as conv + DepthToSpace


# -- models by name (no torch needed, but this file needs it anyway) ------------------------------

def test_model_names_resolve_to_embedded_assets(tmp_path, monkeypatch):
    from evaedge.onnx import embedded
    from evaedge.runtime import resolve_model_path

    (tmp_path / "default.onnx").write_bytes(b"x")
    (tmp_path / "edge.onnx").write_bytes(b"x")
    monkeypatch.setattr(embedded, "ASSETS_DIR", tmp_path)
    assert resolve_model_path("edge") == str(tmp_path / "edge.onnx")
    assert list(embedded.embedded_models()) == ["default", "edge"]
    assert resolve_model_path("some/dir/m.onnx") == "some/dir/m.onnx"  # paths stay paths
    assert resolve_model_path("m.onnx") == "m.onnx"
    with pytest.raises(EvaedgeError, match=r"nope: no embedded model .*embedded: default, edge"):
        resolve_model_path("nope")


def test_embedded_edge_model_runs_by_name():
    pytest.importorskip("onnxruntime")
    import numpy as np

    from evaedge.runtime import Runtime, resolve_model_path

    path = resolve_model_path("edge")
    assert path.endswith("assets/edge.onnx")
    runtime = Runtime(path, threads=1)
    assert runtime.contract.preset == "edge" and runtime.contract.height is None  # dynamic H/W
    feeds = {s: np.zeros(runtime.contract.state_shape(s, 64, 96), np.float32) for s in runtime.state_names}
    # ref32/16/8, h32/16/8, flow32 and the fine cue's ref4 (8 channels): no 1/4 SMR level
    assert list(feeds) == ["ref32", "ref16", "ref8", "h32", "h16", "h8", "flow32", "ref4"]


def test_sized_sessions_give_the_generic_sessions_numbers():
    """The runtime fixes a dynamic model's symbolic dimensions per input size (shape arithmetic
    folds: fewer nodes); the flows and states must stay those of the generic session."""
    pytest.importorskip("onnxruntime")
    import numpy as np

    from evaedge.runtime import Runtime, resolve_model_path

    path = resolve_model_path("edge")
    sized, generic = Runtime(path, threads=1), Runtime(path, threads=1, specialize=False)
    rng = np.random.default_rng(0)
    for h, w in ((64, 96), (96, 64)):
        states = [r.initial_state(h, w) for r in (sized, generic)]
        for j in range(4):
            b = (rng.standard_normal((h, w)) * (rng.random((h, w)) < 0.2)).astype(np.float32)
            fa, states[0] = sized.step(b, states[0], reset=j == 0)
            fb, states[1] = generic.step(b, states[1], reset=j == 0)
            np.testing.assert_array_equal(fa, fb)
            for name in sized.state_names:
                np.testing.assert_array_equal(states[0][name], states[1][name])
    assert set(sized._sized) == {(64, 96), (96, 64)} and not generic._sized
    assert sized.session_for((64, 96)) is sized.session_for((64, 96)) is not sized.session
    assert generic.session_for((64, 96)) is generic.session


def test_fine_correlation_adds_ref4_last_and_checks_its_stride():
    """fine_corr=4: bin 0's stride-4 features ride in the state (last), and the finest level's GRU
    takes 9·(8/4)² = 36 more input channels; a stride that is not half the finest level's fails."""
    edge = get_preset("edge")
    assert edge.fine_corr == 4
    model = EvaFlow(edge)
    assert model.state_spec()[-1] == ("ref4", "1,8,H/4,W/4")  # projected to fine_channels
    plain = EvaFlow(edge.replace(fine_corr=0))
    assert "ref4" not in dict(plain.state_spec())
    widths = [lvl.gru.convq[0].in_channels - lvl.gru.pad for lvl in model.levels]
    plain_widths = [lvl.gru.convq[0].in_channels - lvl.gru.pad for lvl in plain.levels]
    assert widths[:2] == plain_widths[:2] and widths[2] == plain_widths[2] + 36
    with pytest.raises(EvaedgeError, match="fine_corr must be half the finest level's stride"):
        edge.replace(fine_corr=8)
