"""Training at scale: a DSEC tree end to end (train --dsec-split, dsec-submit and its checker),
exact resume, DDP's first-step gradient, devices, and the bad inputs of each."""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from typer.testing import CliRunner  # noqa: E402

from evaedge.cli import app  # noqa: E402
from evaedge.errors import EvaedgeError  # noqa: E402
from evaedge.io.dsecflow import read_dsec_flow_png  # noqa: E402
from evaedge.models import get_preset, load_checkpoint  # noqa: E402
from evaedge.models.data import index_windows  # noqa: E402
from evaedge.models.train import Trainer, TrainOptions  # noqa: E402
from fixtures.dsec_tree import DSEC_BINS, DSEC_TAU_US, copy_tree, write_png16_rgb  # noqa: E402

TESTS = Path(__file__).parent


def _invoke(args):
    result = CliRunner().invoke(app, [str(a) for a in args])
    return result.exit_code, result.output


def _one_error_line(output: str, *needles) -> None:
    lines = [line for line in output.strip().splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), output
    for needle in needles:
        assert needle in lines[0], output
    assert "Traceback" not in output


# --- the DSEC tree as training data ----------------------------------------------------------------

def test_dsec_root_lists_every_sequence_and_splits_four_to_one(dsec_tree):
    index = index_windows([dsec_tree], bins=DSEC_BINS, tau_us=DSEC_TAU_US)
    assert [s.name for s in index.sources] == ["zurich_a", "zurich_b"] and len(index) == 10
    bins, flows, valid = index.read(3)
    png = dsec_tree / "train_optical_flow" / "zurich_a" / "flow" / "forward" / "000006.png"
    assert np.array_equal(flows[0], read_dsec_flow_png(png)[0]) and bins.shape == (DSEC_BINS, 64, 96)
    train, val = index.split(0.8)
    again, _ = index.split(0.8)
    names = {index.name(i) for i in range(len(index))}
    got = [{part.name(i) for i in range(len(part))} for part in (train, val)]
    assert len(got[0]) == 8 and len(got[1]) == 2 and got[0] | got[1] == names and not got[0] & got[1]
    assert np.array_equal(again.windows, train.windows)  # a fixed seed: the same split every run


def test_cli_train_on_a_dsec_root_with_a_split(dsec_tree, tmp_path):
    out = tmp_path / "d.pt"
    code, output = _invoke(["train", dsec_tree, "--preset", "tiny", "--steps", 2, "--out", out,
                            "--crop", "32x64", "--dsec-split", "0.8", "--workers", 1,
                            "--ckpt-every", 2, "--device", "cpu", "--lr-drop-at", 1])
    assert code == 0, output
    assert "8 training windows" in output and "2 validation windows" in output
    meta = load_checkpoint(out).meta
    assert meta["step"] == 2 and "val_epe" in meta["history"][-1] and meta["lr_drop_at"] == 1


def _break(tree: Path, how: str) -> str:
    """Break one part of a tree copy; returns the file the error must name."""
    seq = tree / "train_optical_flow" / "zurich_b" / "flow"
    if how == "missing rectify map":
        target = tree / "train_events" / "zurich_a" / "events" / "left" / "rectify_map.h5"
        target.unlink()
        return str(target)
    if how == "timestamps out of order":
        rows = (seq / "forward_timestamps.txt").read_text().splitlines()
        rows[2], rows[3] = rows[3], rows[2]
        (seq / "forward_timestamps.txt").write_text("\n".join(rows) + "\n")
        return str(seq / "forward_timestamps.txt")
    target = seq / "forward" / "000004.png"
    write_png16_rgb(target, np.zeros((32, 96, 3), np.uint16))
    return str(target)


@pytest.mark.parametrize("how", ["missing rectify map", "timestamps out of order", "PNG of the wrong size"])
def test_a_broken_dsec_tree_is_one_clear_line(dsec_tree, tmp_path, how):
    tree = copy_tree(dsec_tree, tmp_path / "DSEC")
    target = _break(tree, how)
    code, output = _invoke(["train", tree, "--preset", "tiny", "--steps", 1, "--out", tmp_path / "x.pt",
                            "--crop", "32x64", "--dsec-split", "0.8", "--device", "cpu"])
    assert code == 1
    _one_error_line(output, target)
    assert not (tmp_path / "x.pt").exists()


@pytest.mark.skipif(torch.cuda.is_available(), reason="checks the refusal on a machine without a GPU")
def test_device_cuda_without_a_gpu_is_one_clear_line(dsec_tree, tmp_path):
    code, output = _invoke(["train", dsec_tree, "--preset", "tiny", "--steps", 1, "--out", tmp_path / "x.pt",
                            "--crop", "32x64", "--device", "cuda"])
    assert code == 1
    _one_error_line(output, "--device cuda", "no CUDA GPU")


# --- the benchmark's submission -------------------------------------------------------------------

def _runtime_flows(model_path, tree: Path, name: str):
    """The runtime's final flows over the whole test recording in one stream: {t_us: flow}."""
    from evaedge.events import open_events
    from evaedge.events.rectify import Rectifier
    from evaedge.runtime import FlowStream, Runtime

    left = tree / "test_events" / name / "events" / "left"
    rows = np.loadtxt(tree / "test_forward_flow_timestamps" / f"{name}.csv", delimiter=",", dtype=np.int64)
    with open_events(left / "events.h5") as src:
        ev = src.read_all()
        stream = FlowStream(Runtime(model_path), t0_us=int(rows[0, 0]), height=src.height, width=src.width,
                            rectifier=Rectifier(left / "rectify_map.h5"))
    frames = stream.push(ev.x, ev.y, ev.t_us, ev.p) + stream.flush()
    return rows, {f.t_us: f.flow for f in frames if f.bin_index == DSEC_BINS - 1}


def test_dsec_submit_round_trips_to_the_runtime_flows(dsec_tree, tiny_onnx, tmp_path):
    out = tmp_path / "submission"
    code, output = _invoke(["dsec-submit", dsec_tree, "--model", tiny_onnx, "-o", out])
    assert code == 0, output
    assert "6 PNGs in 2 sequence folder(s)" in output
    for name in ("zurich_a", "zurich_b"):
        rows, flows = _runtime_flows(tiny_onnx, dsec_tree, name)
        assert sorted(os.listdir(out / name)) == [f"{i:06d}.png" for i in rows[:, 2]]
        for t_from, t_to, index in rows:
            decoded, valid = read_dsec_flow_png(out / name / f"{index:06d}.png")
            assert valid.all() and np.abs(flows[t_to]).max() > 0.01  # real flow, not zeros
            assert np.abs(decoded - flows[t_to]).max() <= 1 / 128
    (out / "zurich_b" / "000004.png").unlink()
    code, output = _invoke(["dsec-submit", dsec_tree, "--check", "-o", out])
    assert code == 1
    _one_error_line(output, str(out / "zurich_b" / "000004.png"), "missing")


def test_dsec_submit_refuses_a_tree_without_its_test_part(dsec_tree, tiny_onnx, tmp_path):
    tree = copy_tree(dsec_tree, tmp_path / "DSEC")
    target = tree / "test_events" / "zurich_b" / "events" / "left" / "events.h5"
    target.unlink()
    code, output = _invoke(["dsec-submit", tree, "--model", tiny_onnx, "-o", tmp_path / "s"])
    assert code == 1
    _one_error_line(output, str(target))


# --- resume and DDP ------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def synth_dir(tmp_path_factory):
    from evaedge.synth.recording import synthesize

    out = tmp_path_factory.mktemp("synth") / "rec"
    synthesize(out, seconds=0.12, height=64, width=96, seed=5, motion="mixed", tau_us=DSEC_TAU_US,
               bins=DSEC_BINS)
    return out


def _trained(synth_dir, out, steps, resume=False, workers=0):
    config = get_preset("tiny")
    index = index_windows([synth_dir], bins=config.bins, tau_us=config.tau_us, dense=True)
    opts = TrainOptions(steps=steps, out=str(out), batch=2, lr=3e-3, crop=(32, 64), ckpt_every=100,
                        warmup=2, all_bins_loss=True, resume=resume, ema=0.9, workers=workers)
    trainer = Trainer(config, index, opts, log=lambda s: None)
    trainer.run()
    return trainer


def test_resume_is_exact(synth_dir, tmp_path, one_torch_thread):
    """2N steps in one run == N steps, stop, --resume, N more (same seed, CPU), whatever the workers."""
    straight = _trained(synth_dir, tmp_path / "a.pt", 6)
    first = _trained(synth_dir, tmp_path / "b.pt", 3, workers=2)
    assert first.step == 3
    resumed = _trained(synth_dir, tmp_path / "b.pt", 6, resume=True)
    assert resumed.step == 6
    moved = 0
    for (name, a), b in zip(straight.model.state_dict().items(), resumed.model.state_dict().values()):
        torch.testing.assert_close(b, a, rtol=1e-6, atol=0, msg=name)
        moved += int(not torch.equal(a, first.model.state_dict()[name]))
    assert moved  # the second half trained: the check could fail
    for a, b in zip(straight.average.state_dict().values(), resumed.average.state_dict().values()):
        torch.testing.assert_close(b, a, rtol=1e-6, atol=0)


@pytest.mark.slow
def test_ddp_first_step_gradient_equals_the_doubled_batch(synth_dir, tmp_path):
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": os.pathsep.join(
        [str(TESTS.parent), os.environ.get("PYTHONPATH", "")])}
    script = str(TESTS / "ddp_first_step.py")
    two = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
           script, str(synth_dir), "2", str(tmp_path / "two.pt")]
    one = [sys.executable, script, str(synth_dir), "4", str(tmp_path / "one.pt")]
    for cmd in (two, one):
        done = subprocess.run(cmd, capture_output=True, text=True, timeout=240, env=env)
        assert done.returncode == 0, done.stderr[-3000:]
    ddp, single = (torch.load(tmp_path / f, weights_only=True) for f in ("two.pt", "one.pt"))
    assert ddp.keys() == single.keys()
    nonzero = [name for name, grad in single.items() if float(grad.abs().max()) > 0]
    assert len(nonzero) >= 4, nonzero  # the first step trains the flow heads at least
    for name, grad in single.items():
        if name in nonzero:
            rel = float((ddp[name] - grad).norm() / grad.norm())
            assert rel <= 1e-6, (name, rel)
        else:
            assert torch.equal(ddp[name], grad), name


def test_trainer_refuses_an_unknown_precision(synth_dir, tmp_path):
    index = index_windows([synth_dir], bins=DSEC_BINS, tau_us=DSEC_TAU_US)
    with pytest.raises(EvaedgeError, match="--precision fp8"):
        Trainer(get_preset("tiny"), index, TrainOptions(steps=1, out=str(tmp_path / "x.pt"), precision="fp8"))
