"""Training: data loading (synth, DSEC layout + flow PNGs), batches, loss, loop, CLI, DDP."""

import os
import re
import shutil
import subprocess
import sys

import h5py
import numpy as np
import pytest

torch = pytest.importorskip("torch")

from evaedge.errors import EvaedgeError  # noqa: E402
from evaedge.models import get_preset, load_checkpoint  # noqa: E402
from evaedge.io.dsecflow import read_dsec_flow_png, read_flow_timestamps, read_png16  # noqa: E402
from evaedge.models.data import index_windows  # noqa: E402
from evaedge.models.stream import TrainSamples, labelled_crop  # noqa: E402
from evaedge.models.supervised import final_epe, flow_loss  # noqa: E402
from evaedge.models.train import Trainer, TrainOptions  # noqa: E402
from fixtures.dsec_tree import encode_dsec_flow, write_png16_rgb  # noqa: E402

BINS, TAU_US, H, W = 5, 5000, 64, 96


def test_png_decoder_all_filters(tmp_path):
    rng = np.random.default_rng(0)
    img = rng.integers(0, 65536, (7, 5, 3), dtype=np.uint16)
    img[3] = img[2]  # repeated rows exercise Up/Paeth ties
    write_png16_rgb(tmp_path / "a.png", img)
    assert np.array_equal(read_png16(tmp_path / "a.png"), img)


def test_dsec_flow_png_values(tmp_path):
    flow = np.array([[[1.5, -2.25], [0.0, 100.0]], [[-0.0078125, 3.0], [-50.5, 0.5]]], np.float32)
    valid = np.array([[1, 0], [1, 1]], bool)
    write_png16_rgb(tmp_path / "f.png", encode_dsec_flow(flow, valid))
    got, got_valid = read_dsec_flow_png(tmp_path / "f.png")
    assert np.array_equal(got, flow) and np.array_equal(got_valid, valid)


def test_png_errors(tmp_path):
    (tmp_path / "x.png").write_bytes(b"not png")
    with pytest.raises(EvaedgeError, match="not a PNG"):
        read_png16(tmp_path / "x.png")
    write_png16_rgb(tmp_path / "t.png", np.zeros((4, 4, 3), np.uint16))
    data = (tmp_path / "t.png").read_bytes()
    (tmp_path / "t.png").write_bytes(data[:60])
    with pytest.raises(EvaedgeError, match="t.png"):
        read_png16(tmp_path / "t.png")


def test_flow_timestamps(tmp_path):
    path = tmp_path / "forward_timestamps.txt"
    path.write_text("# from_timestamp_us, to_timestamp_us\n100, 200\n200, 300\n")
    assert read_flow_timestamps(path).tolist() == [[100, 200], [200, 300]]
    path.write_text("# x\n300, 200\n")
    with pytest.raises(EvaedgeError, match="to_us > from_us"):
        read_flow_timestamps(path)


# --- data --------------------------------------------------------------------------------------

class Loaded:
    """Every window of an index read whole: bins [K,N,H,W], flows [K,G,2,H,W], valid [K,G,H,W]."""

    def __init__(self, index):
        parts = [index.read(i) for i in range(len(index))]
        self.bins, self.flows, self.valid = (np.stack(a) for a in zip(*parts))
        self.gt_bins, self.index = index.gt_bins, index


def load_windows(paths, **kw):
    return Loaded(index_windows(paths, **kw))

@pytest.fixture(scope="module")
def synth_dir(tmp_path_factory):
    """A short synth recording at 64×96, 5 bins of 5 ms (8 windows)."""
    synth = pytest.importorskip("evaedge.synth.recording")
    out = tmp_path_factory.mktemp("synth") / "rec"
    synth.synthesize(out, seconds=0.16, height=H, width=W, seed=5, motion="mixed", tau_us=TAU_US,
                     bins=BINS)
    return out


def test_synth_windows_dense_and_final(synth_dir):
    from evaedge.io.flowio import read_flow_file

    dense = load_windows([synth_dir], bins=BINS, tau_us=TAU_US, dense=True)
    final = load_windows([synth_dir], bins=BINS, tau_us=TAU_US)
    gt = read_flow_file(synth_dir / "flow_gt.h5")
    assert dense.bins.shape == (8, BINS, H, W) and dense.gt_bins == (1, 2, 3, 4)
    assert final.flows.shape == (8, 1, 2, H, W) and final.gt_bins == (4,)
    assert np.array_equal(dense.flows[:, -1], final.flows[:, 0])
    last = (gt.window_start_us == gt.window_start_us.min()) & (gt.bin_index == BINS - 1)
    assert np.allclose(final.flows[0, 0], gt.flow[last][0], atol=0.02)
    assert np.abs(dense.bins).max() > 0
    from evaedge.events import read_events
    from evaedge.uvg import unified_voxel_grid

    ev, t0 = read_events(synth_dir / "events.h5"), int(gt.window_start_us.min())
    batch = unified_voxel_grid(ev.x, ev.y, ev.t_us, ev.p, t0_us=t0, tau_us=TAU_US, bins=BINS, height=H, width=W)
    assert np.array_equal(dense.bins[0], batch)  # the streaming builder's bins are the batch UVG's


def test_windows_of_several_recordings_are_concatenated_in_order(synth_dir):
    one = load_windows([synth_dir], bins=BINS, tau_us=TAU_US, dense=True)
    two = load_windows([synth_dir, synth_dir], bins=BINS, tau_us=TAU_US, dense=True)
    for name in ("bins", "flows", "valid"):
        single, double = getattr(one, name), getattr(two, name)
        assert np.array_equal(double, np.concatenate([single, single])), name
    assert [two.index.name(i) for i in range(len(two.index))] == [
        one.index.name(i) for i in range(len(one.index))] * 2 and two.gt_bins == one.gt_bins
    with pytest.raises(EvaedgeError, match="no training data"):
        load_windows([], bins=BINS, tau_us=TAU_US)


def test_synth_windows_wrong_tau(synth_dir):
    with pytest.raises(EvaedgeError, match="tau_us"):
        load_windows([synth_dir], bins=BINS, tau_us=2 * TAU_US)
    with pytest.raises(EvaedgeError, match="training needs 9"):
        load_windows([synth_dir], bins=9, tau_us=TAU_US)


def _dsec_sequence(synth_dir, root):
    """A DSEC-layout copy of the synth recording: events + final-flow PNGs + timestamps."""
    from evaedge.io.flowio import read_flow_file

    seq = root / "seq"
    (seq / "flow" / "forward").mkdir(parents=True)
    shutil.copy(synth_dir / "events.h5", seq / "events.h5")
    gt = read_flow_file(synth_dir / "flow_gt.h5")
    rows = []
    for k in np.flatnonzero(gt.bin_index == BINS - 1):
        write_png16_rgb(seq / "flow" / "forward" / f"{len(rows):06d}.png",
                        encode_dsec_flow(gt.flow[k], gt.valid[k]), filters=(0, 2))
        rows.append(f"{gt.window_start_us[k]}, {gt.t_us[k]}")
    (seq / "flow" / "forward_timestamps.txt").write_text("# from_us, to_us\n" + "\n".join(rows) + "\n")
    return seq


def test_dsec_layout_windows_match_synth(synth_dir, tmp_path):
    seq = _dsec_sequence(synth_dir, tmp_path)
    dsec = load_windows([seq], bins=BINS, tau_us=TAU_US)
    synth = load_windows([synth_dir], bins=BINS, tau_us=TAU_US)
    assert np.array_equal(dsec.bins, synth.bins)
    assert np.abs(dsec.flows.astype(np.float32) - synth.flows.astype(np.float32)).max() <= 0.01
    with pytest.raises(EvaedgeError, match="--all-bins-loss"):
        load_windows([seq], bins=BINS, tau_us=TAU_US, dense=True)
    with pytest.raises(EvaedgeError, match="do not equal"):
        load_windows([seq], bins=BINS + 2, tau_us=TAU_US)


def _write_rectify_map(path, shift_x: float) -> None:
    yy, xx = np.mgrid[0:H, 0:W].astype(np.float32)
    with h5py.File(path, "w") as f:
        f["rectify_map"] = np.stack([xx + shift_x, yy], axis=-1)


def test_dsec_layout_rectify_map_moves_events(synth_dir, tmp_path):
    """rectify_map.h5 is applied per event (evaedge.events.rectify.Rectifier); events leaving the
    image are dropped: an identity map changes nothing, a one-pixel shift moves every column."""
    seq = _dsec_sequence(synth_dir, tmp_path)
    plain = load_windows([seq], bins=BINS, tau_us=TAU_US, normalize="none")
    _write_rectify_map(seq / "rectify_map.h5", 0.0)
    same = load_windows([seq], bins=BINS, tau_us=TAU_US, normalize="none")
    _write_rectify_map(seq / "rectify_map.h5", 1.0)
    moved = load_windows([seq], bins=BINS, tau_us=TAU_US, normalize="none")
    assert np.abs(plain.bins[..., :-1]).max() > 0 and np.abs(plain.bins[..., -1]).max() > 0
    assert np.array_equal(same.bins, plain.bins)
    assert np.array_equal(moved.bins[..., 1:], plain.bins[..., :-1])
    assert not moved.bins[..., 0].any()  # nothing maps there; the last column's events left
    with h5py.File(seq / "rectify_map.h5", "a") as f:
        del f["rectify_map"]
    with pytest.raises(EvaedgeError, match="no 'rectify_map' dataset"):
        load_windows([seq], bins=BINS, tau_us=TAU_US)


def test_unknown_data_dir(tmp_path):
    with pytest.raises(EvaedgeError, match="neither a synth recording"):
        load_windows([tmp_path], bins=BINS, tau_us=TAU_US)


# --- batches and loss ------------------------------------------------------------------------

class _ArrayIndex:
    """A WindowIndex stand-in over arrays (read(i, box) -> the crop)."""

    def __init__(self, bins, flows, valid):
        self.bins, self.flows, self.valid = bins, flows, valid
        self.size = bins.shape[-2:]

    def __len__(self):
        return len(self.bins)

    def read(self, i, box):
        y0, x0, h, w = box
        return (self.bins[i, :, y0:y0 + h, x0:x0 + w], self.flows[i, ..., y0:y0 + h, x0:x0 + w],
                self.valid[i, :, y0:y0 + h, x0:x0 + w])


def test_crop_and_flip_negate_u():
    k, g = 3, 2
    ramp = np.broadcast_to(np.arange(96, dtype=np.float16), (k, BINS, 64, 96))
    flows = np.zeros((k, g, 2, 64, 96), np.float16)
    flows[:, :, 0] = 1.0  # u = +1 in the original orientation
    flows[:, :, 1] = 2.0
    data = _ArrayIndex(ramp.astype(np.float32), flows.astype(np.float32), np.ones((k, g, 64, 96), bool))
    rng = np.random.default_rng(0)
    bins, gt, valid = (torch.from_numpy(np.stack(a)) for a in
                       zip(*[labelled_crop(data, (32, 64), rng) for _ in range(64)]))
    assert bins.shape == (64, BINS, 32, 64) and gt.shape == (64, g, 2, 32, 64)
    flipped = bins[:, 0, 0, 0] > bins[:, 0, 0, 1]
    assert 10 < int(flipped.sum()) < 54
    assert torch.all(gt[flipped, :, 0] == -1) and torch.all(gt[~flipped, :, 0] == 1)
    assert torch.all(gt[:, :, 1] == 2)
    with pytest.raises(EvaedgeError, match="larger than the data"):
        TrainSamples(data, (96, 96))


def test_flow_loss_ignores_invalid_pixels():
    pred = torch.zeros(1, 3, 2, 4, 4)
    gt = torch.ones(1, 2, 2, 4, 4)
    valid = torch.ones(1, 2, 4, 4, dtype=torch.bool)
    assert float(flow_loss(pred, gt, valid, (1, 2), all_bins=True)) == pytest.approx(2.0)
    gt[:, 1, :, 0] = 100.0
    valid[:, 1, 0] = False
    assert float(flow_loss(pred, gt, valid, (1, 2), all_bins=False)) == pytest.approx(2.0)


def test_epe_loss_is_the_mean_end_point_error():
    pred = torch.zeros(1, 3, 2, 4, 4)
    gt = torch.zeros(1, 2, 2, 4, 4)
    gt[:, :, 0], gt[:, :, 1] = 3.0, 4.0  # |(3, 4)| = 5; L1 would be 7
    valid = torch.ones(1, 2, 4, 4, dtype=torch.bool)
    valid[:, 1, 0] = False
    gt[:, 1, :, 0] = 100.0  # invalid: ignored
    assert float(flow_loss(pred, gt, valid, (1, 2), all_bins=True, kind="epe")) == pytest.approx(5.0)
    assert float(flow_loss(pred, gt, valid, (1, 2), all_bins=True)) == pytest.approx(7.0)
    exact = torch.cat([pred[:, :1], gt], dim=1).requires_grad_(True)  # zero error: a finite gradient
    flow_loss(exact, gt, valid, (1, 2), all_bins=True, kind="epe").backward()
    assert torch.isfinite(exact.grad).all() and float(exact.grad.abs().max()) == 0.0
    with pytest.raises(ValueError, match="unknown flow loss"):
        flow_loss(pred, gt, valid, (1, 2), all_bins=True, kind="l2")


# --- the loop -----------------------------------------------------------------------------------

def _opts(tmp_path, **kw):
    base = dict(steps=60, out=str(tmp_path / "t.pt"), batch=2, lr=3e-3, crop=(64, 96),
                ckpt_every=30, warmup=5, all_bins_loss=True)
    return TrainOptions(**{**base, **kw})


@pytest.mark.slow
def test_tiny_training_loss_falls_and_resumes(synth_dir, tmp_path):
    torch.set_num_threads(2)
    full = index_windows([synth_dir], bins=BINS, tau_us=TAU_US, dense=True)
    # two windows: the tiny net must fit them (flow from zero init down to a fraction of |F|)
    data = full.subset([2, 3])
    trainer = Trainer(get_preset("tiny"), data, _opts(tmp_path), val=data, log=lambda s: None)
    before = final_epe(trainer.model, data)
    history = trainer.run()
    assert [r["step"] for r in history] == [30, 60]
    assert history[-1]["val_epe"] < 0.8 * before
    ckpt = load_checkpoint(tmp_path / "t.pt")
    assert ckpt.meta["step"] == 60 and ckpt.meta["all_bins_loss"] is True
    resumed = Trainer(get_preset("tiny"), data, _opts(tmp_path, steps=70, resume=True),
                      log=lambda s: None)
    assert resumed.step == 60 and resumed.optimizer.state  # Adam moments came back
    resumed.run()
    assert load_checkpoint(tmp_path / "t.pt").meta["step"] == 70


def test_resume_refuses_other_config(synth_dir, tmp_path):
    data = index_windows([synth_dir], bins=BINS, tau_us=TAU_US)
    Trainer(get_preset("tiny"), data, _opts(tmp_path, steps=2, ckpt_every=2), log=lambda s: None).run()
    with pytest.raises(EvaedgeError, match="different model config"):
        Trainer(get_preset("tiny").replace(hidden=(8, 8, 16)), data,
                _opts(tmp_path, steps=4, resume=True))


def test_init_fine_tunes_from_weights_with_a_fresh_optimizer(synth_dir, tmp_path):
    data = index_windows([synth_dir], bins=BINS, tau_us=TAU_US)
    first = Trainer(get_preset("tiny"), data, _opts(tmp_path, steps=3, ckpt_every=3),
                    log=lambda s: None)
    first.run()
    tuned = Trainer(get_preset("tiny"), data, _opts(tmp_path, steps=2, ckpt_every=2, seed=5,
                                                    out=str(tmp_path / "ft.pt"),
                                                    init=str(tmp_path / "t.pt")), log=lambda s: None)
    assert tuned.step == 0 and not tuned.optimizer.state  # weights only: step and Adam restart
    for name, value in first.model.state_dict().items():
        assert torch.equal(value, tuned.model.state_dict()[name]), name
    tuned.run()
    assert load_checkpoint(tmp_path / "ft.pt").meta["init"] == str(tmp_path / "t.pt")
    with pytest.raises(EvaedgeError, match="--init checkpoint has a different model config"):
        Trainer(get_preset("tiny").replace(hidden=(8, 8, 16)), data,
                _opts(tmp_path, steps=1, out=str(tmp_path / "x.pt"), init=str(tmp_path / "t.pt")))


def test_ema_checkpoint_holds_the_average_and_resume_continues_the_raw_weights(synth_dir, tmp_path):
    data = index_windows([synth_dir], bins=BINS, tau_us=TAU_US)
    trainer = Trainer(get_preset("tiny"), data, _opts(tmp_path, steps=1, ckpt_every=1, ema=0.9),
                      val=data, log=lambda s: None)
    start = {k: v.clone() for k, v in trainer.model.state_dict().items()}
    history = trainer.run()
    raw = trainer.model.state_dict()
    decay = min(0.9, 2 / 11)  # the ramp at step 1
    moved = 0
    for name, avg in trainer.average.state_dict().items():
        expected = decay * start[name] + (1 - decay) * raw[name]
        assert torch.allclose(avg, expected, atol=1e-6), name
        moved += int(not torch.equal(avg, raw[name]))
    assert moved  # the average is not the raw weights
    ckpt = load_checkpoint(tmp_path / "t.pt")
    assert ckpt.meta["ema"] == 0.9
    for name, value in ckpt.state_dict().items():
        assert torch.equal(value, trainer.average.state_dict()[name]), name
    assert history[-1]["val_epe"] == pytest.approx(final_epe(ckpt, data), rel=1e-5)
    resumed = Trainer(get_preset("tiny"), data, _opts(tmp_path, steps=2, ckpt_every=1, ema=0.9,
                                                      resume=True), log=lambda s: None)
    for name, value in raw.items():
        assert torch.equal(resumed.model.state_dict()[name], value), name
        assert torch.equal(resumed.average.state_dict()[name], ckpt.state_dict()[name]), name


def test_the_epe_loss_reaches_the_step_and_the_checkpoint(synth_dir, tmp_path):
    """Same seed, same first batch and weights: the EPE loss lies between L1/√2 and L1."""
    data = index_windows([synth_dir], bins=BINS, tau_us=TAU_US)
    first = {}
    for kind in ("l1", "epe"):
        (tmp_path / kind).mkdir()
        trainer = Trainer(get_preset("tiny"), data, _opts(tmp_path / kind, steps=1, ckpt_every=1, loss=kind),
                          log=lambda s: None)
        first[kind] = trainer.train_step()
        trainer.checkpoint(first[kind])
        assert load_checkpoint(tmp_path / kind / "t.pt").meta["flow_loss"] == kind
    assert first["l1"] / 2 ** 0.5 - 1e-6 <= first["epe"] < first["l1"]


def test_without_ema_the_checkpoint_is_the_trained_weights(synth_dir, tmp_path):
    data = index_windows([synth_dir], bins=BINS, tau_us=TAU_US)
    trainer = Trainer(get_preset("tiny"), data, _opts(tmp_path, steps=1, ckpt_every=1), log=lambda s: None)
    trainer.run()
    assert trainer.average is None
    ckpt = load_checkpoint(tmp_path / "t.pt")
    assert "ema" not in ckpt.meta
    for name, value in ckpt.state_dict().items():
        assert torch.equal(value, trainer.model.state_dict()[name]), name


def test_init_accepts_a_checkpoint_written_before_newer_config_fields(synth_dir, tmp_path):
    """The shipped default predates the `separable` / `resample` fields: --init must still take it."""
    from evaedge.models.checkpoint import read_checkpoint

    data = index_windows([synth_dir], bins=BINS, tau_us=TAU_US)
    Trainer(get_preset("tiny"), data, _opts(tmp_path, steps=1, ckpt_every=1), log=lambda s: None).run()
    old = read_checkpoint(tmp_path / "t.pt")
    for field in ("separable", "resample"):
        assert field in old["config"]
        del old["config"][field]
    torch.save(old, tmp_path / "old.pt")
    tuned = Trainer(get_preset("tiny"), data, _opts(tmp_path, steps=1, out=str(tmp_path / "ft.pt"),
                                                    init=str(tmp_path / "old.pt")), log=lambda s: None)
    assert tuned.step == 0



def test_init_encoder_transfers_and_freezes_only_the_encoder(synth_dir, tmp_path):
    """--init-encoder takes another preset's encoder (same widths); --freeze-encoder keeps it fixed
    while the SMR levels train; an encoder of other widths is refused."""
    data = index_windows([synth_dir], bins=BINS, tau_us=TAU_US)
    donor_cfg = get_preset("tiny").replace(hidden=(8, 8, 16), corr_radius=1)  # another model, same encoder
    Trainer(donor_cfg, data, _opts(tmp_path, steps=2, ckpt_every=2, seed=3), log=lambda s: None).run()
    donor = load_checkpoint(tmp_path / "t.pt").encoder.state_dict()
    opts = _opts(tmp_path, steps=3, ckpt_every=3, out=str(tmp_path / "e.pt"),
                 init_encoder=str(tmp_path / "t.pt"), freeze_encoder=True)
    trainer = Trainer(get_preset("tiny"), data, opts, log=lambda s: None)
    for name, value in donor.items():
        assert torch.equal(trainer.model.encoder.state_dict()[name], value), name
    levels_before = {k: v.clone() for k, v in trainer.model.levels.state_dict().items()}
    trainer.run()
    for name, value in donor.items():
        assert torch.equal(trainer.model.encoder.state_dict()[name], value), name  # frozen
    assert any(not torch.equal(v, trainer.model.levels.state_dict()[k]) for k, v in levels_before.items())
    meta = load_checkpoint(tmp_path / "e.pt").meta
    assert meta["init_encoder"] == str(tmp_path / "t.pt") and meta["freeze_encoder"] is True
    with pytest.raises(EvaedgeError, match="--init-encoder checkpoint's encoder has other widths"):
        Trainer(get_preset("tiny").replace(enc_channels=(4, 8, 8, 8, 16)), data,
                _opts(tmp_path, steps=1, out=str(tmp_path / "x.pt"), init_encoder=str(tmp_path / "t.pt")))

# --- CLI and DDP ------------------------------------------------------------------------------

def test_cli_train(synth_dir, tmp_path):
    from typer.testing import CliRunner

    from evaedge.cli import app

    out = tmp_path / "cli.pt"
    args = ["train", str(synth_dir), "--preset", "tiny", "--steps", "3", "--out", str(out),
            "--crop", "64x96", "--bins", str(BINS), "--ckpt-every", "2", "--val", str(synth_dir)]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    model = load_checkpoint(out)
    assert model.meta["step"] == 3 and model.meta["data"] == [str(synth_dir)]
    assert "val_epe" in model.meta["history"][-1]
    # --keep-best: OUT.best.pt holds the step of the lowest validation EPE so far
    kept = CliRunner().invoke(app, args + ["--keep-best", "--steps", "6"])
    assert kept.exit_code == 0, kept.output
    history = load_checkpoint(out).meta["history"]
    best = min((r for r in history if "val_epe" in r), key=lambda r: (r["val_epe"], -r["step"]))
    assert load_checkpoint(tmp_path / "cli.best.pt").meta["step"] == best["step"]
    no_val = CliRunner().invoke(app, args[:-2] + ["--keep-best"])
    assert no_val.exit_code == 2 and "--val" in no_val.output
    bad = CliRunner().invoke(app, args[:-2] + ["--crop", "60x96"])
    assert bad.exit_code == 2 and "multiples of 32" in re.sub(r"[\s│╭╮╰╯─]+", " ", bad.output)
    missing = CliRunner().invoke(app, ["train", str(tmp_path), "--preset", "tiny", "--steps", "1",
                                       "--out", str(out)])
    assert missing.exit_code == 1 and "neither a synth recording" in missing.output


@pytest.mark.slow
def test_ddp_two_cpu_processes(synth_dir, tmp_path):
    out = tmp_path / "ddp.pt"
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
           "-m", "evaedge.cli", "train", str(synth_dir), "--preset", "tiny", "--steps", "4",
           "--batch", "1", "--crop", "64x96", "--bins", str(BINS), "--ckpt-every", "2",
           "--threads", "1", "--out", str(out)]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=120, env=env)
    assert done.returncode == 0, done.stderr[-2000:]
    model = load_checkpoint(out)
    assert model.meta["step"] == 4 and model.meta["batch"] == 2  # 2 processes × batch 1
