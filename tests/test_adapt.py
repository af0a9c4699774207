"""`evaedge adapt` and `evaedge train --self-supervised`: the shared self-supervised training path."""

from __future__ import annotations

import os
import re

import numpy as np
import pytest
from typer.testing import CliRunner

torch = pytest.importorskip("torch")

from evaedge.cli import app  # noqa: E402
from evaedge.models import get_preset, load_checkpoint  # noqa: E402
from evaedge.models.checkpoint import save_checkpoint  # noqa: E402
from evaedge.models.evaflow import EvaFlow  # noqa: E402
from evaedge.models.realdata import load_real_windows  # noqa: E402
from evaedge.models.realpool import RealEventPool  # noqa: E402
from evaedge.models.selfsup_train import HeldoutVerdict  # noqa: E402


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    """A 0.2 s shake recording at 64×96 (events.h5 read as an unlabelled recording)."""
    from evaedge.synth.recording import synthesize

    out = tmp_path_factory.mktemp("rec")
    synthesize(out, seconds=0.2, height=64, width=96, motion="shake", seed=3, bins=5, tau_us=5000,
               speed_px_s=150.0)
    return out


@pytest.fixture(scope="module")
def tiny_ckpt(tmp_path_factory):
    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("ckpt") / "tiny.pt"
    save_checkpoint(path, EvaFlow(get_preset("tiny")))
    return path


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def test_real_windows_keep_events_and_time_split(recording):
    events = str(recording / "events.h5")
    first = load_real_windows([events], bins=5, tau_us=5000, end_us=100_000)
    later = load_real_windows([events], bins=5, tau_us=5000, start_us=100_000)
    assert len(first) == 5 and len(later) >= 4  # 20 ms windows
    w = first.windows[1]
    assert w.bins.shape == (5, 64, 96) and w.t_us.min() >= 0 and w.t_us.max() <= 20_000
    from evaedge.events import open_events
    with open_events(events) as src:
        first_us = src.t_start_us
    assert w.source.endswith(f"@{first_us + 20_000}")  # windows start at the first event
    assert later.windows[0].source.endswith(f"@{first_us + 100_000}")


def test_event_pool_draws_augmented_windows_inside_the_crop(recording):
    pool = RealEventPool(bins=5, tau_us=5000)
    pool.add(str(recording / "events.h5"), end_us=150_000)
    bins, ev = pool.sample_batch(6, (32, 64), np.random.default_rng(0), max_events=1000)
    assert bins.shape == (6, 5, 32, 64) and bins.dtype == np.float32
    for x, y, t, p in ev:
        assert 0 < len(x) <= 1000 and x.min() >= 0 and x.max() < 64 and y.min() >= 0 and y.max() < 32
        assert t.min() >= 0 and t.max() <= 20_000 and set(np.unique(p)) <= {0, 1}


def test_adapt_two_steps_writes_a_loadable_checkpoint(recording, tiny_ckpt, tmp_path):
    out = tmp_path / "adapted.pt"
    result = CliRunner().invoke(app, ["adapt", str(recording / "events.h5"), "--init", str(tiny_ckpt),
                                      "--out", str(out), "--steps", "2", "--crop", "64x96", "--batch", "1",
                                      "--end", "0.1s", "--ckpt-every", "1"])
    assert result.exit_code == 0, result.output
    model = load_checkpoint(out)
    assert model.meta["step"] == 2 and model.meta["self_supervised"] == [str(recording / "events.h5")]
    assert "val_rfwl" in model.meta["history"][-1] and np.isfinite(model.meta["history"][-1]["val_rfwl"])
    before = load_checkpoint(tiny_ckpt).state_dict()
    assert any(not torch.equal(v, before[k]) for k, v in model.state_dict().items())


def test_adapt_gives_its_verdict_and_exports_the_runtime_model(recording, tiny_ckpt, tmp_path):
    """One line before the first step and one at the end: the held-out RFWL, its change, the
    global shift's and zero flow's; --export leaves an ONNX step graph `run` takes."""
    out, onnx_out = tmp_path / "adapted.pt", tmp_path / "adapted.onnx"
    result = CliRunner().invoke(app, ["adapt", str(recording / "events.h5"), "--init", str(tiny_ckpt),
                                      "--out", str(out), "--steps", "2", "--crop", "64x96", "--batch", "1",
                                      "--end", "0.1s", "--ckpt-every", "1", "--export", str(onnx_out)])
    assert result.exit_code == 0, result.output
    start = re.search(r"held-out RFWL (\d\.\d{3}) at step 0; global shift (\d\.\d{3}), zero flow 1\.000",
                      result.output)
    end = re.search(r"held-out RFWL (\d\.\d{3}) → (\d\.\d{3}), ([+-]\d+\.\d) %; global shift (\d\.\d{3}), "
                    r"zero flow 1\.000: (sharper|no sharper) than at the start, (and above|still below) the "
                    r"global shift", result.output)
    assert start and end, result.output
    assert end.group(1) == start.group(1) and end.group(4) == start.group(2)  # the shift scored once
    history = load_checkpoint(out).meta["history"]
    assert float(end.group(2)) == pytest.approx(history[-1]["val_rfwl"], abs=5e-4)
    assert onnx_out.exists() and "wrote " + str(onnx_out) in result.output
    ran = CliRunner().invoke(app, ["run", str(recording / "events.h5"), "--model", str(onnx_out),
                                   "-o", str(tmp_path / "flows.h5")])
    assert ran.exit_code == 0, ran.output


def test_the_verdict_line_reads_as_the_issue_asked():
    verdict = HeldoutVerdict(start=1.583, shift=1.821).finished(1.674, 300)
    assert verdict.line() == ("held-out RFWL 1.583 → 1.674, +5.7 %; global shift 1.821, zero flow 1.000: "
                              "sharper than at the start, still below the global shift")
    assert HeldoutVerdict(start=1.583, shift=1.821).line() == ("held-out RFWL 1.583 at step 0; global shift "
                                                                "1.821, zero flow 1.000")
    assert "above the global shift" in HeldoutVerdict(1.7, 1.6).finished(1.9, 10).line()


def test_adapt_checks_the_export_path_before_training(recording, tiny_ckpt, tmp_path):
    folder = tmp_path / "models"
    folder.mkdir()
    result = CliRunner().invoke(app, ["adapt", str(recording / "events.h5"), "--init", str(tiny_ckpt),
                                      "--out", str(tmp_path / "a.pt"), "--steps", "1", "--export", str(folder)])
    assert result.exit_code == 1 and f"error: {folder}: is a directory" in result.output, result.output
    assert not (tmp_path / "a.pt").exists()


@pytest.mark.parametrize("args, words", [
    (["--start", "5s"], "to train on"),
    (["--crop", "128x160"], "larger than the sensor"),
])
def test_adapt_bad_input_is_one_line(recording, tiny_ckpt, tmp_path, args, words):
    out = tmp_path / "a.pt"
    result = CliRunner().invoke(app, ["adapt", str(recording / "events.h5"), "--init", str(tiny_ckpt),
                                      "--out", str(out), "--steps", "1", *args])
    assert result.exit_code == 1 and words in result.output, result.output
    assert not os.path.exists(out) and not list(tmp_path.iterdir())


def test_adapt_refuses_a_foreign_checkpoint(recording, tmp_path):
    foreign = tmp_path / "foreign.pt"
    torch.save({"weights": torch.zeros(3)}, foreign)
    result = CliRunner().invoke(app, ["adapt", str(recording / "events.h5"), "--init", str(foreign),
                                      "--out", str(tmp_path / "a.pt")])
    assert result.exit_code == 1 and "not an evaedge checkpoint" in result.output
    assert not os.path.exists(tmp_path / "a.pt")
