"""`run --viz`: the flow frames as pictures people look at, a video (.mp4 / .gif) or a PNG folder.

A video frame is three panels side by side, events | flow colour | colour key, over a caption
strip: the frame time and its window start (ms from the run's start, and the absolute µs). The
flow colour uses one fixed scale for every frame (`scale_px`, the displacement drawn at full
saturation; default: the 99th percentile of the first frame's magnitudes), written on the key
with a pixel bar, so colours compare across frames. Optional sparse arrows (every `arrow_step`
pixels, drawn at true length) go over the flow panel.

MP4 goes through the ffmpeg that ships in the `imageio-ffmpeg` wheel (H.264, yuv420p; frames are
padded to even sizes); GIF through Pillow, which also draws the text. Both are the optional extra
`video` (`pip install 'evaedge[video]'`). The file is written under a temporary name and renamed
when the run succeeds. A PNG folder (no extra) gets each frame's flow colour, named like demo's:
`flow_{index:05d}_{t_us}us.png`.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from evaedge.errors import EvaedgeError
from evaedge.fileio import atomic_output
from evaedge.io.viz import events_image, flow_to_color, side_by_side, wheel_image, write_png

VIDEO_SUFFIXES = (".mp4", ".gif")
CAPTION_PX = 18
_GAP = 6


def png_name(index: int, t_us: int) -> str:
    """The name of the index-th flow PNG (zero-padded, so names sort in time order)."""
    return f"flow_{index:05d}_{int(t_us)}us.png"


def is_video(path) -> bool:
    return Path(path).suffix.lower() in VIDEO_SUFFIXES


def _pillow():
    try:  # lazy: Pillow is the video extra; a PNG folder needs none
        from PIL import Image, ImageDraw
    except ImportError:
        raise EvaedgeError("--viz video needs Pillow and imageio-ffmpeg: "
                           "pip install 'evaedge[video]'") from None
    return Image, ImageDraw


class PngFrames:
    """A folder of flow-colour PNGs, one per frame added."""

    needs_events = False

    def __init__(self, folder, scale_px: float | None = None):
        self.folder = Path(folder)
        self.scale_px = scale_px
        self.paths: list[str] = []

    def add(self, frame, events=None) -> None:
        path = os.fspath(self.folder / png_name(len(self.paths), frame.t_us))
        write_png(path, flow_to_color(frame.flow, max_flow=self.scale_px))
        self.paths.append(path)

    def close(self, ok: bool = True) -> None:
        pass


class FlowVideo:
    """Composes each frame (events | flow | key + caption) and appends it to a .mp4 / .gif."""

    needs_events = True

    def __init__(self, path, height: int, width: int, t0_us: int, fps: float,
                 scale_px: float | None = None, arrow_step: int = 0):
        self.path = os.fspath(path)
        if not is_video(self.path):
            raise EvaedgeError(f"{self.path}: --viz video must end in {' or '.join(VIDEO_SUFFIXES)}")
        self._image, self._draw = _pillow()
        self.height, self.width, self.t0_us = height, width, t0_us
        self.fps, self.scale_px, self.arrow_step = fps, scale_px, arrow_step
        self.count = 0
        self._atomic = atomic_output(self.path)
        self._tmp = self._atomic.__enter__()
        self._sink = None
        self._key_image = None  # the colour key: fixed once scale_px is
        self.paths = [self.path]

    def add(self, frame, events) -> None:
        """frame: a FlowFrame (t_us, window_start_us, flow [2,H,W]); events: EventArray of its window."""
        if self.scale_px is None:
            mag = np.hypot(frame.flow[0], frame.flow[1])
            self.scale_px = float(np.percentile(mag[np.isfinite(mag)], 99)) or 1.0
        rgb = self.compose(frame, events)
        if self._sink is None:
            self._sink = _open_sink(self._tmp, self.path, rgb.shape, self.fps)
        self._sink.append(rgb)
        self.count += 1

    def compose(self, frame, events) -> np.ndarray:
        """The picture of one frame, uint8 [H', W', 3]."""
        ev = events_image(events.x, events.y, events.p, self.height, self.width)
        flow = self._arrows(flow_to_color(frame.flow, max_flow=self.scale_px), frame.flow)
        if self._key_image is None:
            self._key_image = self._key(min(self.height, max(64, self.height // 2)))
        key = self._key_image
        panels = side_by_side([ev, flow, key], gap=_GAP)
        return self._caption(panels, frame)

    def _arrows(self, rgb: np.ndarray, flow: np.ndarray) -> np.ndarray:
        if self.arrow_step <= 0:
            return rgb
        img = self._image.fromarray(rgb)
        draw = self._draw.Draw(img)
        s = self.arrow_step
        for y in range(s // 2, self.height, s):
            for x in range(s // 2, self.width, s):
                dx, dy = float(flow[0, y, x]), float(flow[1, y, x])
                if np.isfinite(dx) and np.isfinite(dy) and np.hypot(dx, dy) >= 0.5:
                    draw.line([(x, y), (x + dx, y + dy)], fill=(0, 0, 0), width=1)
                    draw.ellipse([x + dx - 1, y + dy - 1, x + dx + 1, y + dy + 1], fill=(0, 0, 0))
        return np.asarray(img)

    def _key(self, size: int) -> np.ndarray:
        """The colour wheel (radius = scale_px) with its scale written under it and a px bar."""
        wheel = wheel_image(size)
        img = self._image.fromarray(np.vstack([wheel, np.full((16, size, 3), 255, np.uint8)]))
        draw = self._draw.Draw(img)
        bar = size // 2  # the wheel's radius in pixels
        draw.line([(size // 2, size + 3), (size // 2 + bar, size + 3)], fill=(0, 0, 0), width=2)
        draw.text((2, size + 5), f"r = {self.scale_px:.3g} px", fill=(0, 0, 0))
        return np.asarray(img)

    def _caption(self, panels: np.ndarray, frame) -> np.ndarray:
        h, w = panels.shape[:2]
        img = self._image.fromarray(np.vstack([panels, np.full((CAPTION_PX, w, 3), 255, np.uint8)]))
        t_ms = (frame.t_us - self.t0_us) / 1e3
        start_ms = (frame.window_start_us - self.t0_us) / 1e3
        text = (f"t = {t_ms:.1f} ms (window start {start_ms:.1f} ms)   "
                f"t_us {frame.t_us}   events | flow | key")
        self._draw.Draw(img).text((4, h + 3), text, fill=(0, 0, 0))
        return np.asarray(img)

    def close(self, ok: bool = True) -> None:
        if self._atomic is None:
            return
        try:
            if self._sink is not None:
                self._sink.close()
            if ok and self.count == 0:
                raise EvaedgeError(f"{self.path}: no frame to put in the video")
            self._atomic.__exit__(None if ok else RuntimeError, None, None)
        except BaseException:
            self._atomic.__exit__(RuntimeError, None, None)
            raise
        finally:
            self._atomic = None


def _open_sink(tmp: Path, path: str, shape: tuple, fps: float):
    return _Gif(tmp, fps) if path.lower().endswith(".gif") else _Mp4(tmp, shape, fps)


class _Mp4:
    """H.264 through imageio-ffmpeg's bundled ffmpeg (even sizes: yuv420p needs them)."""

    def __init__(self, tmp: Path, shape: tuple, fps: float):
        try:  # lazy: imageio-ffmpeg is the video extra
            import imageio_ffmpeg
        except ImportError:
            raise EvaedgeError("--viz .mp4 needs imageio-ffmpeg: pip install 'evaedge[video]'") from None
        self.h, self.w = shape[0] + shape[0] % 2, shape[1] + shape[1] % 2
        self._gen = imageio_ffmpeg.write_frames(os.fspath(tmp), (self.w, self.h), fps=fps,
                                                codec="libx264", pix_fmt_out="yuv420p",
                                                macro_block_size=2, output_params=["-f", "mp4"])
        self._gen.send(None)

    def append(self, rgb: np.ndarray) -> None:
        frame = np.full((self.h, self.w, 3), 255, np.uint8)
        frame[:rgb.shape[0], :rgb.shape[1]] = rgb
        self._gen.send(np.ascontiguousarray(frame))

    def close(self) -> None:
        self._gen.close()


class _Gif:
    """Frames kept (palette-quantised) and written once by Pillow at close."""

    def __init__(self, tmp: Path, fps: float):
        self._image, self._tmp, self._frames = _pillow()[0], tmp, []
        self._duration_ms = max(20, int(round(1000 / fps)))

    def append(self, rgb: np.ndarray) -> None:
        self._frames.append(self._image.fromarray(rgb).quantize(colors=255))

    def close(self) -> None:
        if self._frames:
            self._frames[0].save(self._tmp, format="GIF", save_all=True, append_images=self._frames[1:],
                                 duration=self._duration_ms, loop=0)
