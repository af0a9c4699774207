"""`train --distill`: a teacher's flows blended into the training targets."""

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from evaedge.errors import EvaedgeError  # noqa: E402
from evaedge.models import get_preset, load_checkpoint  # noqa: E402
from evaedge.models.data import index_windows  # noqa: E402
from evaedge.models.distill import blend_targets, load_teacher  # noqa: E402

BINS, TAU_US, H, W = 5, 5000, 64, 96  # the tiny preset's bins; fixtures/synth.py's sensor


@pytest.fixture(scope="module")
def synth_dir(tmp_path_factory):
    from fixtures.synth import small_config

    from evaedge.synth.recording import synthesize

    out = tmp_path_factory.mktemp("distill") / "rec"
    synthesize(out, small_config(bins=BINS, seconds=0.11))
    return out


@pytest.mark.parametrize("weight", [0.0, 0.25, 1.0])
def test_targets_are_the_weighted_blend_of_ground_truth_and_teacher(synth_dir, tiny_flow_checkpoint, weight):
    data = index_windows([synth_dir], bins=BINS, tau_us=TAU_US, dense=True)
    crops = [data.read(i, (0, 0, 64, 64)) for i in range(3)]  # crops, as training blends them
    bins, gt = (torch.from_numpy(np.stack(a)) for a in list(zip(*crops))[:2])
    teacher = load_checkpoint(tiny_flow_checkpoint).eval()
    with torch.no_grad():
        predicted = teacher(bins)[:, list(data.gt_bins)]
    assert float((predicted - gt).abs().mean()) > 0.1  # the check below could fail
    blended = blend_targets(load_teacher(str(tiny_flow_checkpoint), get_preset("tiny")), bins, gt,
                            data.gt_bins, weight)
    torch.testing.assert_close(blended, (1 - weight) * gt + weight * predicted, rtol=1e-5, atol=1e-5)


def test_teacher_must_bin_events_as_the_student_does(tiny_flow_checkpoint):
    with pytest.raises(EvaedgeError, match="teacher bins events differently"):
        load_teacher(str(tiny_flow_checkpoint), get_preset("tiny").replace(bins=7))
    with pytest.raises(EvaedgeError, match="--distill-weight"):
        blend_targets(None, None, None, (), 1.5)


def test_cli_train_distill_records_the_teacher(synth_dir, tiny_flow_checkpoint, tmp_path):
    from typer.testing import CliRunner

    from evaedge.cli import app

    out = tmp_path / "d.pt"
    args = ["train", str(synth_dir), "--preset", "tiny", "--steps", "2", "--out", str(out),
            "--crop", "64x96", "--bins", str(BINS), "--ckpt-every", "2", "--all-bins-loss",
            "--distill", str(tiny_flow_checkpoint), "--distill-weight", "0.3"]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    meta = load_checkpoint(out).meta
    assert meta["distill"] == str(tiny_flow_checkpoint) and meta["distill_weight"] == 0.3
    wrong = CliRunner().invoke(app, args[:-4] + ["--bins", "4", "--distill", str(tiny_flow_checkpoint)])
    assert wrong.exit_code == 1 and "teacher bins events differently" in wrong.output
