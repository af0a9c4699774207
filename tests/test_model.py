"""EVA-Flow network: step vs window forward, reset contract, warp forms, presets, checkpoints."""

import pytest

torch = pytest.importorskip("torch")

from evaedge.contract import resolve_dim  # noqa: E402
from evaedge.errors import EvaedgeError  # noqa: E402
from evaedge.models import (PRESETS, STATE_NAMES, EvaFlow, count_macs, count_params,  # noqa: E402
                            get_preset, load_checkpoint, save_checkpoint)
from evaedge.models.warp import warp_gather, warp_grid_sample  # noqa: E402
from fixtures.model import randomize_flow_heads  # noqa: E402

H, W = 64, 96


def _model(seed=0, **changes):
    """A tiny model with random (non-zero) flow heads."""
    torch.manual_seed(seed)
    model = EvaFlow(get_preset("tiny").replace(**changes)).eval()
    return randomize_flow_heads(model, std=0.03)  # flows of a few pixels


def test_fresh_model_predicts_zero_flow():
    torch.manual_seed(0)
    model = EvaFlow(get_preset("tiny"))
    with torch.no_grad():
        assert torch.all(model(torch.randn(1, 3, H, W)) == 0)
    # He init keeps the encoder's output alive (no ReLU collapse to all-zero features)
    with torch.no_grad():
        feats = model.encoder(torch.randn(1, 1, H, W))
    assert all(float(f.std()) > 0.05 for f in feats)


def _step_loop(model, bins, state):
    """flows from step() over a window, reset on bin 0 (whose flow is dropped, i.e. zero)."""
    b, n = bins.shape[:2]
    flows = []
    for j in range(n):
        reset = torch.full((b,), 1.0 if j == 0 else 0.0)
        flow, state = model.step(bins[:, j:j + 1], state, reset)
        flows.append(torch.zeros_like(flow) if j == 0 else flow)
    return torch.stack(flows, dim=1), state


@pytest.mark.parametrize("upsample", ["convex", "bilinear"])
def test_step_loop_matches_forward(upsample):
    model = _model(upsample=upsample)
    bins = torch.randn(2, 5, H, W)
    # a non-zero incoming state: reset on bin 0 must discard it completely
    state = [torch.randn_like(s) for s in model.initial_state(2, H, W)]
    with torch.no_grad():
        window = model(bins)
        looped, _ = _step_loop(model, bins, state)
    assert window.shape == (2, 5, 2, H, W)
    assert torch.all(window[:, 0] == 0)
    assert window[:, 1:].abs().max() > 1e-3  # random weights give a non-trivial flow
    assert (looped - window).abs().max() <= 1e-5


def test_reset_flow_from_incoming_state_and_new_window_state():
    model = _model()
    bin_ = torch.randn(1, 1, H, W)
    state = [torch.randn_like(s) for s in model.initial_state(1, H, W)]
    with torch.no_grad():
        flow0, out0 = model.step(bin_, state, torch.zeros(1))
        flow1, out1 = model.step(bin_, state, torch.ones(1))
        feats = model.encoder(bin_)
    assert torch.equal(flow0, flow1)  # the flow never depends on reset
    names = list(STATE_NAMES)
    pyramid = [feats[4], feats[3], feats[2]]  # strides 32, 16, 8
    for i, name in enumerate(names[:3]):
        assert torch.equal(out1[i], pyramid[i]), name  # refs := this bin's features
        assert torch.equal(out0[i], state[i]), name  # refs carried without reset
    for i in range(3, 7):
        assert torch.all(out1[i] == 0), names[i]
        assert out0[i].abs().max() > 0, names[i]


def test_reset_is_per_batch_item():
    model = _model()
    bins = torch.randn(2, 1, H, W)
    state = [torch.randn_like(s) for s in model.initial_state(2, H, W)]
    with torch.no_grad():
        _, mixed = model.step(bins, state, torch.tensor([1.0, 0.0]))
        _, first = model.step(bins[:1], [s[:1] for s in state], torch.ones(1))
        _, second = model.step(bins[1:], [s[1:] for s in state], torch.zeros(1))
    for m, a, b in zip(mixed, first, second):
        assert torch.allclose(m[:1], a, atol=1e-6) and torch.allclose(m[1:], b, atol=1e-6)


def test_state_spec_matches_initial_state():
    model = _model()
    spec = model.state_spec()
    assert [n for n, _ in spec] == list(STATE_NAMES)
    assert STATE_NAMES == ("ref32", "ref16", "ref8", "h32", "h16", "h8", "flow32")
    for (name, shape), tensor in zip(spec, model.initial_state(1, 96, 128)):
        dims = tuple(resolve_dim(d, 96, 128) for d in shape.split(","))
        assert dims == tuple(tensor.shape), name
    assert dict(spec)["h32"] == f"1,{get_preset('tiny').hidden[0]},H/32,W/32"


def test_four_level_config_with_correlation_step_matches_forward():
    model = _model(levels=(32, 16, 8, 4), hidden=(8, 8, 8, 4), head=(8, 8, 8, 4), corr_radius=1)
    assert [n for n, _ in model.state_spec()][-3:] == ["h8", "h4", "flow32"]
    assert dict(model.state_spec())["ref4"] == f"1,{get_preset('tiny').enc_channels[1]},H/4,W/4"
    bins = torch.randn(1, 4, H, W)
    state = [torch.randn_like(s) for s in model.initial_state(1, H, W)]
    with torch.no_grad():
        looped, _ = _step_loop(model, bins, state)
        assert (looped - model(bins)).abs().max() <= 1e-5


@pytest.mark.parametrize("changes", [dict(levels=(32, 8, 4)), dict(levels=(16,)),
                                     dict(hidden=(8, 8))])
def test_bad_level_config(changes):
    with pytest.raises(EvaedgeError, match="config"):
        get_preset("tiny").replace(**changes)


@pytest.mark.parametrize("size", [(64, 80), (50, 96), (0, 64)])
def test_size_not_multiple_of_32_is_refused(size):
    model = _model()
    with pytest.raises(EvaedgeError, match="multiples of 32"):
        model(torch.zeros(1, 2, *size))


def test_other_sizes_work():
    model = _model()
    with torch.no_grad():
        assert model(torch.randn(1, 3, 32, 160)).shape == (1, 3, 2, 32, 160)


def test_local_correlation_peaks_at_the_shift():
    from evaedge.models.layers import local_correlation

    torch.manual_seed(3)
    ref = torch.randn(1, 16, 10, 12)
    shifted = torch.roll(ref, shifts=(0, 1), dims=(2, 3))  # feat(x + (1, 0)) == ref(x)
    corr = local_correlation(ref, shifted, 1)
    assert corr.shape == (1, 9, 10, 12)
    # offset (dy, dx) = (0, +1) is channel 5 of the 3×3 grid
    assert torch.all(corr[:, :, 2:-2, 2:-2].argmax(dim=1) == 5)



def test_local_correlation_is_the_mean_product_at_each_shift():
    """The stacked form computes, per shift d, mean_c ref(x)·feat(x + d) with zeros outside."""
    from evaedge.models.layers import local_correlation

    torch.manual_seed(4)
    ref, feat = torch.randn(2, 6, 7, 9), torch.randn(2, 6, 7, 9)
    corr = local_correlation(ref, feat, 1)
    padded = torch.nn.functional.pad(feat, (1, 1, 1, 1))
    for k in range(9):
        dy, dx = divmod(k, 3)
        want = (ref * padded[:, :, dy:dy + 7, dx:dx + 9]).mean(dim=1)
        assert torch.allclose(corr[:, k], want, atol=1e-6), k

def test_warp_forms_agree_including_outside_the_image():
    torch.manual_seed(1)
    feat = torch.randn(2, 5, 12, 20)
    flow = torch.randn(2, 2, 12, 20) * 6  # many samples fall outside the image
    flow[0, :, 0, 0] = torch.tensor([3.0, 2.0])  # exact integer shift
    a, b = warp_gather(feat, flow), warp_grid_sample(feat, flow)
    assert (a - b).abs().max() <= 1e-5
    assert torch.allclose(a[0, :, 0, 0], feat[0, :, 2, 3], atol=1e-6)
    far = torch.full((1, 2, 12, 20), 100.0)  # everything outside: zero padding
    assert torch.all(warp_gather(feat[:1], far) == 0)


def test_warp_in_bfloat16_indexes_past_256_pixels():
    # bf16 counts exactly only to 256: a frame of 24x32 cells needs float32 pixel indices
    torch.manual_seed(2)
    feat = torch.randn(1, 3, 24, 32)
    flow = torch.randn(1, 2, 24, 32) * 3
    exact = warp_gather(feat.bfloat16().float(), flow.bfloat16().float())
    half = warp_gather(feat.bfloat16(), flow.bfloat16())
    assert half.dtype == torch.bfloat16
    assert (half.float() - exact).abs().max() <= 0.05


def test_warp_forms_agree_in_gradients():
    torch.manual_seed(2)
    feat = torch.randn(1, 3, 8, 8, requires_grad=True)
    flow = (torch.randn(1, 2, 8, 8) * 2).requires_grad_()
    grads = []
    for fn in (warp_gather, warp_grid_sample):
        feat.grad = flow.grad = None
        (fn(feat, flow) * torch.arange(192.0).view(1, 3, 8, 8)).sum().backward()
        grads.append((feat.grad.clone(), flow.grad.clone()))
    assert torch.allclose(grads[0][0], grads[1][0], atol=1e-4)
    assert torch.allclose(grads[0][1], grads[1][1], atol=1e-3)


def test_model_warp_modes_give_same_flow():
    bins = torch.randn(1, 4, H, W)
    with torch.no_grad():
        a = _model(warp="gather")(bins)
        b = _model(warp="grid_sample")(bins)
    assert (a - b).abs().max() <= 1e-4


def test_dsec_preset_matches_paper_scale():
    model = EvaFlow(PRESETS["dsec"])
    # MACs scale exactly with area (tested below): count at 160×320, a sixth of 480×640
    params, macs = count_params(model), 6 * count_macs(model, 160, 320)
    assert abs(params - 5.0e6) / 5.0e6 < 0.05, params
    assert abs(macs - 16.8e9) / 16.8e9 < 0.05, macs
    assert PRESETS["dsec"].bins == 21 and PRESETS["dsec"].tau_us == 5000


def test_small_and_tiny_presets_are_small():
    small = EvaFlow(PRESETS["small"])
    assert 0.3e6 <= count_params(small) <= 1.0e6
    assert 0.2e9 <= count_macs(small, 240, 320) <= 1.0e9
    assert count_params(EvaFlow(PRESETS["tiny"])) < 100_000


def test_macs_scale_with_area_and_count_one_conv_exactly():
    model = _model()
    assert count_macs(model, 128, 192) == 4 * count_macs(model, 64, 96)
    # the encoder's first conv alone: 1 -> C channels, 3×3, at H/2 × W/2
    c0 = get_preset("tiny").enc_channels[0]
    conv = model.encoder.stages[0][0]
    from torch.utils.flop_counter import FlopCounterMode
    with FlopCounterMode(display=False) as counter:
        conv(torch.zeros(1, 1, H, W))
    assert counter.get_total_flops() // 2 == c0 * 9 * (H // 2) * (W // 2)


def test_unknown_preset():
    with pytest.raises(EvaedgeError, match="known: dsec"):
        get_preset("huge")


# --- checkpoints -----------------------------------------------------------------------------

def test_checkpoint_round_trip(tmp_path):
    model = _model(seed=3)
    path = tmp_path / "m.pt"
    save_checkpoint(path, model, {"data": ["a", "b"], "step": 7})
    loaded = load_checkpoint(path)
    assert loaded.config == model.config
    assert loaded.meta["step"] == 7 and loaded.meta["preset"] == "tiny"
    assert loaded.meta["bins"] == 5 and loaded.meta["tau_us"] == 5000
    assert loaded.meta["normalization"] == "bin"
    bins = torch.randn(1, 3, H, W)
    with torch.no_grad():
        assert torch.equal(loaded(bins), model(bins))


def test_fixture_checkpoint_loads(tiny_checkpoint, tiny_model):
    assert tiny_model.config.name == "tiny"
    assert not tiny_model.training
    assert load_checkpoint(tiny_checkpoint).state_dict().keys() == tiny_model.state_dict().keys()


def _raw(path):
    return torch.load(path, weights_only=True)


def test_checkpoint_shape_mismatch_names_the_tensor(tmp_path):
    path = tmp_path / "m.pt"
    save_checkpoint(path, _model())
    data = _raw(path)
    data["config"]["hidden"] = (16, 8, 8)  # config and weights now disagree
    torch.save(data, path)
    with pytest.raises(EvaedgeError, match=r"shape: levels\.0\.gru"):
        load_checkpoint(path)


def test_checkpoint_missing_and_unexpected_tensors(tmp_path):
    path = tmp_path / "m.pt"
    save_checkpoint(path, _model())
    data = _raw(path)
    data["model"]["extra.weight"] = torch.zeros(1)
    del data["model"]["upsample.conv2.bias"]
    torch.save(data, path)
    with pytest.raises(EvaedgeError) as info:
        load_checkpoint(path)
    assert "missing: upsample.conv2.bias" in str(info.value)
    assert "unexpected: extra.weight" in str(info.value)


def test_not_a_checkpoint(tmp_path):
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a checkpoint at all")
    with pytest.raises(EvaedgeError, match="not an evaedge checkpoint"):
        load_checkpoint(junk)
    other = tmp_path / "other.pt"
    torch.save({"state_dict": {}}, other)
    with pytest.raises(EvaedgeError, match="not an evaedge checkpoint"):
        load_checkpoint(other)
    with pytest.raises(EvaedgeError, match="no such file"):
        load_checkpoint(tmp_path / "absent.pt")


class _Evil:
    def __reduce__(self):
        return (print, ("pickled code ran",))


def test_checkpoint_with_pickled_code_is_refused(tmp_path, capsys):
    path = tmp_path / "evil.pt"
    torch.save({"format": "evaedge-checkpoint", "payload": _Evil()}, path)
    with pytest.raises(EvaedgeError, match="not an evaedge checkpoint"):
        load_checkpoint(path)
    assert "pickled code ran" not in capsys.readouterr().out


def test_bilinear_upsampler_matmul_form_equals_interpolate():
    """The ×8 bilinear flow upsampling as two interpolation matmuls: F.interpolate's numbers
    (align_corners=False, borders clamped), for odd sizes and a single row too."""
    import torch.nn.functional as F

    from evaedge.models.layers import BilinearUpsampler

    torch.manual_seed(5)
    for shape in [(1, 2, 9, 11), (2, 2, 1, 3), (1, 2, 4, 4)]:
        flow = torch.randn(*shape) * 3
        want = 8 * F.interpolate(flow, scale_factor=8.0, mode="bilinear", align_corners=False)
        assert torch.allclose(BilinearUpsampler(8)(flow, None), want, atol=2e-5), shape
