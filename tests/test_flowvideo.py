"""`run --viz out.mp4 / out.gif`: one video frame per window end (or per bin with --viz-all), of
the composed size (events | flow | key over a caption), a fixed colour scale; PNG folders get
zero-padded names shared with `demo`."""

from types import SimpleNamespace

import numpy as np
import pytest
from typer.testing import CliRunner

from evaedge.cli import app
from evaedge.events.array import EventArray
from evaedge.io.flowvideo import CAPTION_PX, FlowVideo, png_name
from evaedge.io.viz import flow_to_color

pytest.importorskip("imageio_ffmpeg", reason="the 'video' extra (imageio-ffmpeg) is not installed")
pytest.importorskip("PIL", reason="the 'video' extra (Pillow) is not installed")

runner = CliRunner()
H, W, BINS, KEY = 64, 96, 5, 64  # the synth recording; the key is max(64, H/2) px


@pytest.fixture(scope="module")
def rec(tmp_path_factory):
    from evaedge.synth.recording import synthesize

    return synthesize(tmp_path_factory.mktemp("rec"), seconds=0.1, height=H, width=W, seed=3,
                      motion="linear", tau_us=5000, bins=BINS)


def _run(rec, model, *args):
    result = runner.invoke(app, ["run", str(rec.events_path), "-m", str(model), "--threads", "1",
                                 *map(str, args)])
    assert result.exit_code == 0, result.output
    return result


def _frame_size():
    width = W + 6 + W + 6 + KEY
    height = max(H, KEY + 16) + CAPTION_PX
    return width + width % 2, height + height % 2  # mp4 frames are padded to even sizes


def test_mp4_and_gif_have_one_frame_per_window_end(tmp_path, rec, toy_onnx_dynamic):
    import imageio_ffmpeg
    from PIL import Image

    mp4, gif = tmp_path / "flow.mp4", tmp_path / "flow.gif"
    out = _run(rec, toy_onnx_dynamic, "-o", tmp_path / "a.h5", "--viz", mp4, "--viz-scale", "5px",
               "--viz-arrows", 16)
    assert "wrote " + str(mp4) + ": 5 video frames" in out.stdout
    frames = imageio_ffmpeg.read_frames(str(mp4))
    meta = next(frames)
    assert tuple(meta["size"]) == _frame_size() and sum(1 for _ in frames) == 5
    _run(rec, toy_onnx_dynamic, "-o", tmp_path / "b.h5", "--viz", gif, "--viz-all")
    with Image.open(gif) as im:
        assert im.n_frames == 20 and im.size == (W + 6 + W + 6 + KEY, max(H, KEY + 16) + CAPTION_PX)
    assert not list(tmp_path.glob(".*tmp-*"))


def test_png_folder_names_are_zero_padded_like_demo(tmp_path, rec, toy_onnx_dynamic):
    _run(rec, toy_onnx_dynamic, "-o", tmp_path / "a.h5", "--viz", tmp_path / "png")
    names = sorted(p.name for p in (tmp_path / "png").glob("*.png"))
    assert len(names) == 5 and names[0] == png_name(0, 20000) == "flow_00000_20000us.png"
    assert names == sorted(names, key=lambda n: int(n.split("_")[2][:-6]))  # name order = time order


def test_fixed_scale_colours_every_frame_alike(tmp_path):
    video = FlowVideo(tmp_path / "v.gif", 16, 24, t0_us=0, fps=10, scale_px=5.0)
    empty = EventArray.empty(24, 16)
    small = np.full((2, 16, 24), 1.0, np.float32)
    for flow in (small, small * 4):  # the larger frame must not rescale the first one's colours
        frame = SimpleNamespace(t_us=20000, window_start_us=0, flow=flow)
        picture = video.compose(frame, empty)
        np.testing.assert_array_equal(picture[:16, 24 + 6:48 + 6], flow_to_color(flow, max_flow=5.0))
        video.add(frame, empty)
    assert video.scale_px == 5.0
    video.close()
    assert (tmp_path / "v.gif").stat().st_size > 0


def test_bad_viz_scale_is_a_usage_error(tmp_path, rec, toy_onnx_dynamic):
    result = runner.invoke(app, ["run", str(rec.events_path), "-m", str(toy_onnx_dynamic),
                                 "--viz", str(tmp_path / "v.mp4"), "--viz-scale", "fast"])
    assert result.exit_code == 2 and "not a length in pixels" in result.output + result.stderr
