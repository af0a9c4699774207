"""`run --viz`: the flow frames as pictures people look at, a video (.mp4 / .gif) or a PNG folder.

A video frame is three panels side by side, events | flow colour | colour key, over a two-line
caption: the frame time and its window start (ms from the run's start, and the absolute µs), then
a note or the panels' names. A PNG folder gets each frame's flow panel, named like demo's:
`flow_{index:05d}_{t_us}us.png`. What the pictures promise, the same in every frame:

- **One colour scale for the whole video**: `scale_px`, the displacement drawn at full saturation,
  written large on the key. Given (`--viz-scale`), frames are drawn as they come. Otherwise it is
  the SCALE_PERCENTILE of |flow| at the pixels with events over all frames (at least MIN_SCALE_PX,
  so that sub-pixel noise never fills the wheel). That is known only at the end, so the frames
  wait in a spool: one temporary file beside the output (each frame's flow and its window's
  events, deflated), read back and drawn once the run has gone through. Memory stays at one frame;
  the disk holds the spool (about 2 MB per 640×480 frame) until the video is written.
- **No motion is white**: flow under STILL_PX is drawn as still; `motion_px` (the percentile)
  says whether the model saw almost no motion.
- **Colour is measurement**: where the window has no event within NEAR_EVENTS_PX, the network's
  flow is extrapolation, and it is drawn pale (`dense=True` draws it at full strength everywhere).
- **Arrows show sub-pixel flow** (`arrow_step`): every arrow_step px, scaled so that a flow of
  scale_px spans ARROW_SPAN of the step (the key gives the factor); an arrow that would be drawn
  shorter than MIN_ARROW_PX is left out rather than drawn as a dot.
- **Text sized to the frame** (a scalable font, about 1/80 of the flow panels' width), so it stays
  readable when a 1280×720 video is shown scaled down.

MP4 goes through the ffmpeg that ships in the `imageio-ffmpeg` wheel (H.264, yuv420p; frames are
padded to even sizes); GIF through Pillow, which also draws the text. Both are the optional extra
`video` (errors.install_hint). The file is written under a temporary name and renamed when the
run succeeds.
"""

from __future__ import annotations

import os
import tempfile
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from evaedge.errors import EvaedgeError, install_hint
from evaedge.fileio import atomic_output
from evaedge.io.viz import (events_image, faded, flow_to_color, near_events, side_by_side, wheel_image,
                            write_png)

VIDEO_SUFFIXES = (".mp4", ".gif")
STILL_PX = 0.1  # flow shorter than this is drawn as no motion
MIN_SCALE_PX = 1.0  # the automatic colour scale is at least this
SCALE_PERCENTILE = 99.0  # of |flow| at the pixels with events, over all frames
NEAR_EVENTS_PX = 3  # flow within this many pixels of an event is drawn at full strength
ARROW_SPAN = 0.9  # an arrow of scale_px is this share of the arrow spacing
MIN_ARROW_PX = 2.0  # shorter arrows would be dots: left out
_GAP = 6
_INSTALL_HINT = install_hint("video")


def png_name(index: int, t_us: int) -> str:
    """The name of the index-th flow PNG (zero-padded, so names sort in time order)."""
    return f"flow_{index:05d}_{int(t_us)}us.png"


def is_video(path) -> bool:
    return Path(path).suffix.lower() in VIDEO_SUFFIXES


def _pillow():
    try:  # lazy: Pillow is the video extra; a PNG folder needs none
        from PIL import Image, ImageDraw, ImageFont
    except ImportError:
        raise EvaedgeError(f"--viz video needs Pillow and imageio-ffmpeg: {_INSTALL_HINT}") from None
    return Image, ImageDraw, ImageFont


# -- the colour scale -------------------------------------------------------------------------------

class MagnitudeHistogram:
    """|flow| values counted in log-spaced bins (1e-3 to 1e4 px, each 0.5 % wide), so that a
    percentile over a whole run needs no list of every value."""

    EDGES = np.concatenate([[0.0], np.geomspace(1e-3, 1e4, 3233), [np.inf]])

    def __init__(self):
        self.counts = np.zeros(len(self.EDGES) - 1, np.int64)

    def add(self, values: np.ndarray) -> None:
        values = values[np.isfinite(values)]
        self.counts += np.histogram(values, self.EDGES)[0]

    def percentile(self, q: float) -> float | None:
        """The upper edge of the bin holding the q-th percentile (None with no values)."""
        total = int(self.counts.sum())
        if total == 0:
            return None
        k = int(np.searchsorted(np.cumsum(self.counts), q / 100 * total))
        return float(min(self.EDGES[k + 1], self.EDGES[-2]))


def magnitudes_at_events(flow: np.ndarray, events) -> np.ndarray:
    """|flow| at the pixels with events (each pixel once); at every pixel when there is none."""
    mag = np.hypot(flow[0], flow[1])
    h, w = mag.shape
    keep = (events.x < w) & (events.y < h)
    if not keep.any():
        return mag.ravel()
    pixels = np.unique(events.y[keep].astype(np.int64) * w + events.x[keep])
    return mag.ravel()[pixels]


# -- frames waiting for the scale ------------------------------------------------------------------

@dataclass(frozen=True)
class PictureFrame:
    """What a picture needs of a frame: its times and flow [2,H,W]."""

    t_us: int
    window_start_us: int
    flow: np.ndarray


@dataclass(frozen=True)
class EventPixels:
    """What a picture needs of the window's events: x, y, p."""

    x: np.ndarray
    y: np.ndarray
    p: np.ndarray


class FrameSpool:
    """Frames kept on disk until the colour scale is known (module notes): one unnamed temporary
    file in `directory` (gone when closed, or when the process dies), read back in order."""

    def __init__(self, directory):
        self._file = tempfile.TemporaryFile(dir=directory, prefix=".evaedge-viz-")
        self._items: list[tuple] = []

    def put(self, frame, events, note: str = "") -> None:
        flow = np.asarray(frame.flow, np.float32)
        x, y = np.asarray(events.x, np.uint16), np.asarray(events.y, np.uint16)
        p = np.asarray(events.p, np.uint8)
        blob = zlib.compress(b"".join(a.tobytes() for a in (flow, x, y, p)), 1)
        self._file.write(blob)
        self._items.append((int(frame.t_us), int(frame.window_start_us), flow.shape, len(x), len(blob),
                            note))

    def __len__(self) -> int:
        return len(self._items)

    def frames(self):
        """(PictureFrame, EventPixels, note) of every frame put, in order."""
        self._file.seek(0)
        for t_us, start_us, shape, n, size, note in self._items:
            data = zlib.decompress(self._file.read(size))
            cut = int(np.prod(shape)) * 4
            flow = np.frombuffer(data[:cut], np.float32).reshape(shape)
            x = np.frombuffer(data[cut:cut + 2 * n], np.uint16)
            y = np.frombuffer(data[cut + 2 * n:cut + 4 * n], np.uint16)
            p = np.frombuffer(data[cut + 4 * n:], np.uint8)
            yield PictureFrame(t_us, start_us, flow), EventPixels(x, y, p), note

    def close(self) -> None:
        self._file.close()


def _existing_folder(path: Path) -> Path:
    """`path` if it is a folder, else its nearest existing ancestor (where a spool may go)."""
    path = path.absolute()
    while not path.is_dir() and path != path.parent:
        path = path.parent
    return path


# -- what a video and a PNG folder share -------------------------------------------------------------

class _Pictures:
    """The colour scale (given, or from every frame through a spool), the still and pale rules,
    and the count of frames added. Subclasses draw a frame (`_draw`) and finish (`_finish`)."""

    needs_events = True

    def __init__(self, spool_dir: Path, height: int, width: int, scale_px: float | None, dense: bool):
        self.height, self.width, self.dense = height, width, dense
        self.scale_px, self.scale_given = scale_px, scale_px is not None
        self.motion = MagnitudeHistogram()
        self.count = 0
        self._spool = None if self.scale_given else FrameSpool(_existing_folder(spool_dir))

    @property
    def motion_px(self) -> float | None:
        """The SCALE_PERCENTILE of |flow| at the events over the frames added."""
        return self.motion.percentile(SCALE_PERCENTILE)

    def add(self, frame, events, note: str = "") -> None:
        """frame: t_us, window_start_us, flow [2,H,W]; events: the window's (x, y, p)."""
        self.motion.add(magnitudes_at_events(frame.flow, events))
        if self._spool is None:
            self._draw(frame, events, note)
        else:
            self._spool.put(frame, events, note)
        self.count += 1

    def flow_panel(self, flow: np.ndarray, events) -> np.ndarray:
        """The flow colour at the video's scale: white under STILL_PX, pale away from events."""
        rgb = flow_to_color(flow, max_flow=self.scale_px, still_px=STILL_PX)
        if self.dense:
            return rgb
        return faded(rgb, near_events(events.x, events.y, self.height, self.width, NEAR_EVENTS_PX))

    def close(self, ok: bool = True) -> None:
        try:
            if ok and self._spool is not None:
                self.scale_px = max(self.motion_px or 0.0, MIN_SCALE_PX)
                for frame, events, note in self._spool.frames():
                    self._draw(frame, events, note)
        except BaseException:
            self._finish(False)
            raise
        finally:
            if self._spool is not None:
                self._spool.close()
                self._spool = None
        self._finish(ok)

    def _draw(self, frame, events, note: str) -> None:
        raise NotImplementedError

    def _finish(self, ok: bool) -> None:
        pass


class PngFrames(_Pictures):
    """A folder of flow-colour PNGs, one per frame added, written when the scale is known."""

    def __init__(self, folder, height: int, width: int, scale_px: float | None = None,
                 dense: bool = False):
        self.folder = Path(folder)
        super().__init__(self.folder, height, width, scale_px, dense)
        self.paths: list[str] = []

    def _draw(self, frame, events, note: str) -> None:
        path = os.fspath(self.folder / png_name(len(self.paths), frame.t_us))
        write_png(path, self.flow_panel(frame.flow, events))
        self.paths.append(path)


# -- the video ----------------------------------------------------------------------------------------

class FlowVideo(_Pictures):
    """Composes each frame (events | flow | key over a caption) and appends it to a .mp4 / .gif."""

    def __init__(self, path, height: int, width: int, t0_us: int | None, fps: float,
                 scale_px: float | None = None, arrow_step: int = 0, dense: bool = False):
        self.path = os.fspath(path)
        if not is_video(self.path):
            raise EvaedgeError(f"{self.path}: --viz video must end in {' or '.join(VIDEO_SUFFIXES)}")
        self._image, self._draw_module, font_module = _pillow()
        super().__init__(Path(self.path).parent, height, width, scale_px, dense)
        self.t0_us, self.fps, self.arrow_step = t0_us, fps, arrow_step
        self.text_px = max(11, round(2 * width / 80))
        self._font = _font(font_module, self.text_px)
        self._big_font = _font(font_module, round(1.5 * self.text_px))
        self._atomic = atomic_output(self.path)
        self._tmp = self._atomic.__enter__()
        self._sink = None
        self._key_image = None  # the colour key: fixed once scale_px is
        self.paths = [self.path]

    @property
    def arrow_gain(self) -> float:
        """Arrow length per px of flow: a flow of scale_px spans ARROW_SPAN of the spacing."""
        return ARROW_SPAN * self.arrow_step / self.scale_px

    def compose(self, frame, events, note: str = "") -> np.ndarray:
        """The picture of one frame, uint8 [H', W', 3] (scale_px must be known)."""
        ev = events_image(events.x, events.y, events.p, self.height, self.width)
        flow = self._arrows(self.flow_panel(frame.flow, events), frame.flow, events)
        if self._key_image is None:
            self._key_image = self._key(min(self.height, max(64, self.height // 2)))
        panels = side_by_side([ev, flow, self._key_image], gap=_GAP)
        return self._caption(panels, frame, note)

    def _draw(self, frame, events, note: str) -> None:
        rgb = self.compose(frame, events, note)
        if self._sink is None:
            self._sink = _open_sink(self._tmp, self.path, rgb.shape, self.fps)
        self._sink.append(rgb)

    def _arrows(self, rgb: np.ndarray, flow: np.ndarray, events) -> np.ndarray:
        if self.arrow_step <= 0:
            return rgb
        near = None if self.dense else near_events(events.x, events.y, self.height, self.width,
                                                   NEAR_EVENTS_PX)
        img = self._image.fromarray(rgb)
        draw = self._draw_module.Draw(img)
        s, gain, line = self.arrow_step, self.arrow_gain, max(1, self.text_px // 12)
        for y in range(s // 2, self.height, s):
            for x in range(s // 2, self.width, s):
                dx, dy = float(flow[0, y, x]), float(flow[1, y, x])
                length = np.hypot(dx, dy)
                if not np.isfinite(length) or length < STILL_PX or gain * length < MIN_ARROW_PX:
                    continue
                if near is not None and not near[y, x]:
                    continue
                tip = (x + gain * dx, y + gain * dy)
                draw.line([(x, y), tip], fill=(0, 0, 0), width=line)
                draw.ellipse([tip[0] - line, tip[1] - line, tip[0] + line, tip[1] + line], fill=(0, 0, 0))
        return np.asarray(img)

    def _key_lines(self) -> list[str]:
        lines = [f"white: < {STILL_PX:g} px"]
        if not self.dense:
            lines.append("pale: no events")
        if self.arrow_step > 0:
            lines.append(f"arrows x{self.arrow_gain:.3g}")
        return lines

    def _key(self, size: int) -> np.ndarray:
        """The colour wheel (radius = scale_px, white inside STILL_PX) with a px bar under it, the
        scale written large and what white, pale and the arrows mean."""
        wheel = wheel_image(size, still=STILL_PX / self.scale_px)
        title, lines = f"r = {self.scale_px:.3g} px", self._key_lines()
        probe = self._draw_module.Draw(self._image.new("RGB", (1, 1)))
        width = max([size] + [int(probe.textlength(t, font=f)) + 4 for t, f in
                              [(title, self._big_font)] + [(t, self._font) for t in lines]])
        line_h, big_h = round(1.3 * self.text_px), round(1.3 * 1.5 * self.text_px)
        height = size + 8 + big_h + line_h * len(lines)
        img = self._image.fromarray(np.full((height, width, 3), 255, np.uint8))
        img.paste(self._image.fromarray(wheel), (0, 0))
        draw = self._draw_module.Draw(img)
        bar = size // 2  # the wheel's radius in pixels
        draw.line([(size // 2, size + 3), (size // 2 + bar, size + 3)], fill=(0, 0, 0), width=2)
        draw.text((2, size + 6), title, fill=(0, 0, 0), font=self._big_font)
        for k, text in enumerate(lines):
            draw.text((2, size + 6 + big_h + k * line_h), text, fill=(0, 0, 0), font=self._font)
        return np.asarray(img)

    def _caption(self, panels: np.ndarray, frame, note: str) -> np.ndarray:
        h, w = panels.shape[:2]
        line_h = round(1.3 * self.text_px)
        if self.t0_us is None:  # a live stream: times count from its first window
            self.t0_us = frame.window_start_us
        img = self._image.fromarray(np.vstack([panels, np.full((2 * line_h + 6, w, 3), 255, np.uint8)]))
        t_ms = (frame.t_us - self.t0_us) / 1e3
        start_ms = (frame.window_start_us - self.t0_us) / 1e3
        draw = self._draw_module.Draw(img)
        draw.text((4, h + 3), f"t = {t_ms:.1f} ms (window from {start_ms:.1f} ms), t_us {frame.t_us}",
                  fill=(0, 0, 0), font=self._font)
        draw.text((4, h + 3 + line_h), note or "events | flow | key", fill=(0, 0, 0), font=self._font)
        return np.asarray(img)

    def _finish(self, ok: bool) -> None:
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


def _font(font_module, size: int):
    """A scalable font of `size` px (Pillow >= 10.1), else Pillow's small bitmap font."""
    try:
        return font_module.load_default(size=size)
    except (TypeError, OSError, ImportError):  # an older Pillow, or one built without FreeType
        return font_module.load_default()


def _open_sink(tmp: Path, path: str, shape: tuple, fps: float):
    return _Gif(tmp, fps) if path.lower().endswith(".gif") else _Mp4(tmp, shape, fps)


class _Mp4:
    """H.264 through imageio-ffmpeg's bundled ffmpeg (even sizes: yuv420p needs them)."""

    def __init__(self, tmp: Path, shape: tuple, fps: float):
        try:  # lazy: imageio-ffmpeg is the video extra
            import imageio_ffmpeg
        except ImportError:
            raise EvaedgeError(f"--viz .mp4 needs imageio-ffmpeg: {_INSTALL_HINT}") from None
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
