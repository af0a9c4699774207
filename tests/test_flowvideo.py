"""`run --viz out.mp4 / out.gif / DIR`: one picture per window end (or per bin with --viz-all); one
colour scale over the whole video, white where the flow is under 0.1 px, pale away from events;
a recording too short for a window still gets its last anytime frame; PNG folders get
zero-padded names shared with `demo`."""

from types import SimpleNamespace

import numpy as np
import pytest
from typer.testing import CliRunner

import evaedge.io.flowvideo as flowvideo
from evaedge.cli import app
from evaedge.commands.run import picture_lines
from evaedge.events import open_events
from evaedge.events.array import EventArray
from evaedge.events.dsec import DsecWriter
from evaedge.io.flowio import read_flow_file
from evaedge.io.flowvideo import MIN_SCALE_PX, STILL_PX, FlowVideo, png_name
from evaedge.io.viz import faded, flow_to_color, near_events
from evaedge.runtime import Runtime, default_model_path
from evaedge.runtime.outputs import flows_output, viz_output
from evaedge.runtime.pipeline import run_recording
from evaedge.runtime.window import window_timing
from test_viz import decode_png

pytest.importorskip("imageio_ffmpeg", reason="the 'video' extra (imageio-ffmpeg) is not installed")
pytest.importorskip("PIL", reason="the 'video' extra (Pillow) is not installed")

runner = CliRunner()
H, W, BINS = 64, 96, 5  # the synth recording


@pytest.fixture(scope="module")
def rec(tmp_path_factory):
    from evaedge.synth.recording import synthesize

    return synthesize(tmp_path_factory.mktemp("rec"), seconds=0.1, height=H, width=W, seed=3,
                      motion="linear", tau_us=5000, bins=BINS)


def _run(rec_path, model, *args):
    result = runner.invoke(app, ["run", str(rec_path), "-m", str(model), "--threads", "1",
                                 *map(str, args)])
    assert result.exit_code == 0, result.output
    return result


def test_mp4_and_gif_have_one_frame_per_window_end(tmp_path, rec, toy_onnx_dynamic):
    import imageio_ffmpeg
    from PIL import Image

    mp4, gif = tmp_path / "flow.mp4", tmp_path / "flow.gif"
    out = _run(rec.events_path, toy_onnx_dynamic, "-o", tmp_path / "a.h5", "--viz", mp4, "--viz-scale", "5px",
               "--viz-arrows", 16)
    assert f"wrote {mp4}: 5 video frames, colour scale r = 5 px (--viz-scale)" in out.stdout
    frames = imageio_ffmpeg.read_frames(str(mp4))
    width, height = next(frames)["size"]
    assert width >= 2 * W + 12 + 64 and height > H and sum(1 for _ in frames) == 5
    _run(rec.events_path, toy_onnx_dynamic, "-o", tmp_path / "b.h5", "--viz", gif, "--viz-all")
    with Image.open(gif) as im:
        assert im.n_frames == 20 and im.size[0] >= 2 * W + 12 + 64
    assert not list(tmp_path.glob(".*tmp-*")) and not list(tmp_path.glob(".evaedge-viz-*"))


def test_png_folder_names_are_zero_padded_like_demo(tmp_path, rec, toy_onnx_dynamic):
    _run(rec.events_path, toy_onnx_dynamic, "-o", tmp_path / "a.h5", "--viz", tmp_path / "png")
    names = sorted(p.name for p in (tmp_path / "png").glob("*.png"))
    assert len(names) == 5 and names[0] == png_name(0, 20000) == "flow_00000_20000us.png"
    assert names == sorted(names, key=lambda n: int(n.split("_")[2][:-6]))  # name order = time order


def _frame(t_us, flow):
    return SimpleNamespace(t_us=t_us, window_start_us=t_us - 20_000, flow=flow.astype(np.float32))


def _events_at(xs, ys, h=16, w=24):
    xs, ys = np.asarray(xs, np.uint16), np.asarray(ys, np.uint16)
    return EventArray(xs, ys, np.zeros(len(xs), np.int64), np.ones(len(xs), np.uint8), w, h)


def _recording_video(monkeypatch, *args, **kw):
    """A FlowVideo whose composed frames are kept in a list instead of encoded."""
    shots = []

    def open_sink(tmp, *_):
        tmp.write_bytes(b"")  # the file the video would be
        return SimpleNamespace(append=shots.append, close=lambda: None)

    monkeypatch.setattr(flowvideo, "_open_sink", open_sink)
    return FlowVideo(*args, **kw), shots


def test_a_given_scale_colours_every_frame_alike_and_pales_where_no_events(tmp_path):
    video = FlowVideo(tmp_path / "v.gif", 16, 24, t0_us=0, fps=10, scale_px=5.0)
    events = _events_at([3], [3])
    small = np.full((2, 16, 24), 1.0, np.float32)
    for flow in (small, small * 4):  # the larger frame must not rescale the first one's colours
        picture = video.compose(_frame(20000, flow), events)
        full = flow_to_color(flow, max_flow=5.0, still_px=STILL_PX)
        expected = faded(full, near_events(events.x, events.y, 16, 24, flowvideo.NEAR_EVENTS_PX))
        np.testing.assert_array_equal(picture[:16, 24 + 6:48 + 6], expected)
        assert (picture[3, 24 + 6 + 3] == full[3, 3]).all() and (picture[15, 24 + 6 + 23] > full[15, 23]).any()
        video.add(_frame(20000, flow), events)
    dense = FlowVideo(tmp_path / "d.gif", 16, 24, t0_us=0, fps=10, scale_px=5.0, dense=True)
    np.testing.assert_array_equal(dense.compose(_frame(20000, small), events)[:16, 30:54],
                                  flow_to_color(small, max_flow=5.0, still_px=STILL_PX))
    assert video.scale_px == 5.0
    video.close()
    dense.close(ok=False)
    assert (tmp_path / "v.gif").stat().st_size > 0 and not (tmp_path / "d.gif").exists()


def test_still_segment_then_motion_keeps_one_scale_from_first_to_last_frame(tmp_path, monkeypatch):
    """Three still frames (0.02 px of noise flow), then three moving ones (4 px): the scale comes
    from all six (not from the first), every frame is drawn at it, and the still frames show no
    colour at all."""
    rng = np.random.default_rng(0)
    video, shots = _recording_video(monkeypatch, tmp_path / "v.mp4", 16, 24, t0_us=0, fps=10)
    frames, events = [], _events_at(rng.integers(0, 24, 200), rng.integers(0, 16, 200))
    for k in range(6):
        flow = rng.normal(0, 0.01, (2, 16, 24)) if k < 3 else np.stack([np.full((16, 24), 4.0),
                                                                        rng.normal(0, 0.3, (16, 24))])
        frames.append(_frame(20_000 * (k + 1), flow))
        video.add(frames[-1], events)
    assert not shots  # nothing drawn before the scale is known
    video.close()
    assert len(shots) == 6 and video.scale_px > MIN_SCALE_PX and 3.9 < video.scale_px < 4.5
    panels = shots[0].shape[0] - (2 * round(1.3 * video.text_px) + 6)  # above the caption
    for frame, shot in zip(frames, shots):
        np.testing.assert_array_equal(shot[:16, 30:54], video.flow_panel(frame.flow, events))
        np.testing.assert_array_equal(shot[:panels, 60:], shots[0][:panels, 60:])  # one key
    for shot in shots[:3]:
        assert (shot[:16, 30:54] == 255).all()  # still: white, no colour
    assert (shots[-1][:16, 30:54] < 200).any()


def _still_then_moving(tmp_path, synth_recording, still_us=100_000):
    """Noise and a hot pixel for `still_us`, then the synth fixture's moving scene."""
    rng = np.random.default_rng(1)
    with open_events(synth_recording.events_path) as src:
        t0, moving = src.t_offset_us, src.read(src.t_start_us, src.t_end_us + 1)
        h, w = src.height, src.width
    n = 3000
    t = np.sort(rng.integers(t0, t0 + still_us, n))
    x = np.where(np.arange(n) % 10 == 0, 5, rng.integers(0, w, n)).astype(np.uint16)
    y = np.where(np.arange(n) % 10 == 0, 7, rng.integers(0, h, n)).astype(np.uint16)
    still = EventArray(x, y, t.astype(np.int64), rng.integers(0, 2, n).astype(np.uint8), w, h)
    later = EventArray(moving.x, moving.y, moving.t_us + still_us + 5000, moving.p, w, h)
    path = tmp_path / "still_then_moving.h5"
    with DsecWriter(path, w, h, t0) as writer:
        writer.append(still)
        writer.append(later)
    return path


def test_a_run_of_a_still_scene_then_motion_draws_every_png_at_one_scale(tmp_path, synth_recording):
    """End to end with the default model: every PNG is the flow at the one scale of the whole run,
    white wherever |flow| < 0.1 px, pale away from the window's events."""
    rec = _still_then_moving(tmp_path, synth_recording)
    runtime = Runtime(default_model_path(), threads=1)
    with open_events(rec) as source:
        timing = window_timing(runtime.contract)
        t0 = source.t_offset_us
        flows = flows_output(tmp_path / "flows.h5", runtime, source, timing)
        pictures = viz_output(tmp_path / "png", source, timing, t0)
        run_recording(runtime, source, [flows, pictures], timing=timing, start_us=t0)
        saved = read_flow_file(tmp_path / "flows.h5")
        finals = np.flatnonzero(saved.bin_index == timing.bins_per_window - 1)
        assert len(pictures.paths) == len(finals) >= 4
        own_scales = []  # what each frame alone would have set the scale to
        for path, k in zip(pictures.paths, finals):
            events = source.read(int(saved.window_start_us[k]), int(saved.t_us[k]) + 1)
            own_scales.append(np.percentile(flowvideo.magnitudes_at_events(saved.flow[k], events), 99))
            png = decode_png(open(path, "rb").read())
            flow = saved.flow[k]
            expected = faded(flow_to_color(flow, pictures.scale_px, STILL_PX),
                             near_events(events.x, events.y, source.height, source.width, 3))
            np.testing.assert_array_equal(png, expected)
            assert (png[np.hypot(flow[0], flow[1]) < STILL_PX] == 255).all()
    assert own_scales[0] < 0.5 * max(own_scales)  # the still start would have set another scale
    assert pictures.scale_px == pytest.approx(max(MIN_SCALE_PX, pictures.motion_px))


def test_a_recording_shorter_than_a_window_gives_its_last_anytime_frame(tmp_path, rec, toy_onnx_dynamic):
    short = tmp_path / "short.h5"
    with open_events(rec.events_path) as src:
        with DsecWriter(short, src.width, src.height, src.t_offset_us) as writer:
            writer.append(src.read(src.t_start_us, src.t_offset_us + 12_000))  # 2 bins of 5 ms
    out = _run(short, toy_onnx_dynamic, "-o", tmp_path / "a.h5", "--viz", tmp_path / "short.mp4")
    assert f"wrote {tmp_path / 'short.mp4'}: 1 video frames" in out.stdout
    assert "note: the recording is shorter than one window (20ms): its last anytime frame, bin 2 of 4" \
        in out.stdout
    assert (tmp_path / "a.h5").exists() and (tmp_path / "short.mp4").stat().st_size > 0


def test_the_summary_says_when_the_model_saw_almost_no_motion():
    timing = SimpleNamespace(window_us=50_000, tau_us=5000)
    still = SimpleNamespace(count=40, is_video=True, paths=["v.mp4"], motion_px=0.03, scale_px=1.0,
                            scale_given=False, note="", every_frame=False, timing=timing)
    lines = picture_lines(still)
    assert lines[0] == ("wrote v.mp4: 40 video frames, colour scale r = 1 px (99th percentile of |flow| "
                        "at the events: 0.03 px)")
    assert "the model saw almost no motion" in lines[1]
    moving = SimpleNamespace(**{**vars(still), "motion_px": 4.2, "scale_px": 4.2, "count": 2})
    assert not any("no motion" in line for line in picture_lines(moving))
    assert "--viz-all draws one per bin" in picture_lines(moving)[-1]


def test_an_existing_video_is_replaced_only_with_force(tmp_path, rec, toy_onnx_dynamic):
    video = tmp_path / "v.mp4"
    video.write_bytes(b"an earlier video")
    args = ["run", str(rec.events_path), "-m", str(toy_onnx_dynamic), "--viz", str(video)]
    refused = runner.invoke(app, args + ["-o", str(tmp_path / "a.h5")])
    assert refused.exit_code == 1 and "already exists" in refused.stderr and "--force" in refused.stderr
    assert video.read_bytes() == b"an earlier video" and not (tmp_path / "a.h5").exists()
    _run(rec.events_path, toy_onnx_dynamic, "--viz", video, "-o", tmp_path / "b.h5", "--force")
    assert video.read_bytes() != b"an earlier video"


def test_bad_viz_scale_is_a_usage_error(tmp_path, rec, toy_onnx_dynamic):
    result = runner.invoke(app, ["run", str(rec.events_path), "-m", str(toy_onnx_dynamic),
                                 "--viz", str(tmp_path / "v.mp4"), "--viz-scale", "fast"])
    assert result.exit_code == 2 and "not a length in pixels" in result.output + result.stderr
