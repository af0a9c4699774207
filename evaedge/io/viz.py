"""Pictures without extra dependencies: Middlebury flow colours, event images, a zlib PNG writer.

flow_to_color follows the Middlebury colour wheel (Baker et al., "A Database and Evaluation
Methodology for Optical Flow"; the colour code of their flowToColor / the flow_vis package): hue
is the flow direction, saturation its magnitude relative to the largest in the image (or
`max_flow`), white means no motion.
"""

from __future__ import annotations

import os
import struct
import zlib

import numpy as np

from evaedge.fileio import atomic_output

# Segment lengths of the wheel: red-yellow, yellow-green, green-cyan, cyan-blue, blue-magenta,
# magenta-red (chosen by Baker et al. for perceptually similar steps).
_SEGMENTS = (("RY", 15), ("YG", 6), ("GC", 4), ("CB", 11), ("BM", 13), ("MR", 6))


def color_wheel() -> np.ndarray:
    """The 55 reference colours, float [55, 3] in 0..255."""
    rows = []
    for name, n in _SEGMENTS:
        up = np.floor(255 * np.arange(n) / n)
        down = 255 - up
        full = np.full(n, 255.0)
        zero = np.zeros(n)
        rows.append({"RY": (full, up, zero), "YG": (down, full, zero), "GC": (zero, full, up),
                     "CB": (zero, down, full), "BM": (up, zero, full), "MR": (full, zero, down)}[name])
    return np.concatenate([np.stack(r, axis=1) for r in rows])


_WHEEL = color_wheel()


def flow_to_color(flow: np.ndarray, max_flow: float | None = None, still_px: float = 0.0) -> np.ndarray:
    """flow float [2,H,W] (x, y displacement) -> uint8 RGB [H,W,3]; flow shorter than `still_px`
    is drawn white, as no motion."""
    u, v = np.asarray(flow[0], np.float64), np.asarray(flow[1], np.float64)
    finite = np.isfinite(u) & np.isfinite(v)
    u, v = np.where(finite, u, 0), np.where(finite, v, 0)
    rad = np.hypot(u, v)
    still = rad < still_px
    scale = float(max_flow) if max_flow else float(rad.max())
    scale = scale if scale > 0 else 1.0
    u, v, rad = u / scale, v / scale, rad / scale
    n = _WHEEL.shape[0]
    angle = np.arctan2(-v, -u) / np.pi  # -1..1
    fk = (angle + 1) / 2 * (n - 1)
    k0 = np.floor(fk).astype(np.int64)
    k1 = (k0 + 1) % n
    f = (fk - k0)[..., None]
    col = ((1 - f) * _WHEEL[k0] + f * _WHEEL[k1]) / 255
    inside = (rad <= 1)[..., None]
    col = np.where(inside, 1 - rad[..., None] * (1 - col), col * 0.75)  # out of range: darker
    col[still] = 1.0
    return np.floor(255 * col).astype(np.uint8)


def wheel_image(size: int = 64, still: float = 0.0) -> np.ndarray:
    """A legend: the colour of every displacement within one radius (white at the centre; white
    too within `still` of a radius, the share flow_to_color's still_px makes of the scale)."""
    r = np.linspace(-1, 1, size)
    u, v = np.meshgrid(r, r)
    img = flow_to_color(np.stack([u, v]), max_flow=1.0, still_px=still)
    img[np.hypot(u, v) > 1] = 255
    return img


def near_events(x, y, height: int, width: int, radius: int = 2) -> np.ndarray:
    """bool [H,W]: the pixels within `radius` (a square) of an event."""
    hit = np.zeros((height + 1, width + 1), np.int32)
    keep = (np.asarray(x) < width) & (np.asarray(y) < height)
    hit[np.asarray(y)[keep].astype(np.int64) + 1, np.asarray(x)[keep].astype(np.int64) + 1] = 1
    total = hit.cumsum(0).cumsum(1)  # summed-area table: a box count in four lookups
    y0 = np.clip(np.arange(height) - radius, 0, height)
    y1 = np.clip(np.arange(height) + radius + 1, 0, height)
    x0 = np.clip(np.arange(width) - radius, 0, width)
    x1 = np.clip(np.arange(width) + radius + 1, 0, width)
    box = (total[y1][:, x1] - total[y0][:, x1] - total[y1][:, x0] + total[y0][:, x0])
    return box > 0


def faded(rgb: np.ndarray, keep: np.ndarray, strength: float = 0.3) -> np.ndarray:
    """uint8 RGB with the pixels outside `keep` moved towards white: `strength` of their colour left."""
    pale = 255 - np.rint((255 - rgb.astype(np.float64)) * strength)
    return np.where(keep[..., None], rgb, pale.astype(np.uint8))


def events_image(x, y, p, height: int, width: int) -> np.ndarray:
    """Events as a picture: white background, ON events blue, OFF events red, shade by count."""
    x = np.asarray(x).astype(np.int64)
    y = np.asarray(y).astype(np.int64)
    on = np.asarray(p).astype(bool)
    keep = (x >= 0) & (x < width) & (y >= 0) & (y < height)
    counts = np.zeros((2, height, width), np.float64)
    np.add.at(counts, (on[keep].astype(np.int64), y[keep], x[keep]), 1.0)
    total = counts.sum(0)
    top = np.percentile(total[total > 0], 99) if (total > 0).any() else 1.0
    strength = np.clip(total / max(top, 1.0), 0, 1)
    share_on = np.divide(counts[1], total, out=np.zeros_like(total), where=total > 0)
    target = share_on[..., None] * np.array([40, 80, 230]) + (1 - share_on[..., None]) * np.array(
        [220, 40, 40])
    img = 255 - strength[..., None] * (255 - target)
    return np.clip(img, 0, 255).astype(np.uint8)


def side_by_side(images: list[np.ndarray], gap: int = 6, background: int = 255) -> np.ndarray:
    """Images (uint8 [H,W,3] or [H,W]) left to right, top-aligned, separated by `gap` pixels."""
    rgb = [np.repeat(im[..., None], 3, 2) if im.ndim == 2 else im for im in images]
    height = max(im.shape[0] for im in rgb)
    width = sum(im.shape[1] for im in rgb) + gap * (len(rgb) - 1)
    out = np.full((height, width, 3), background, np.uint8)
    x = 0
    for im in rgb:
        out[: im.shape[0], x: x + im.shape[1]] = im
        x += im.shape[1] + gap
    return out


def png_bytes(image: np.ndarray) -> bytes:
    """uint8 or uint16 [H,W] (grey) or [H,W,3] (RGB) -> PNG file bytes (8- or 16-bit, no filter, zlib)."""
    depth = 16 if np.asarray(image).dtype == np.uint16 else 8
    img = np.ascontiguousarray(image, ">u2" if depth == 16 else np.uint8)
    if img.ndim == 2:
        color_type = 0
    elif img.ndim == 3 and img.shape[2] == 3:
        color_type = 2
    else:
        raise ValueError(f"PNG needs [H,W] or [H,W,3], got shape {list(img.shape)}")
    h, w = img.shape[:2]
    rows = img.reshape(h, -1).view(np.uint8)
    raw = np.concatenate([np.zeros((h, 1), np.uint8), rows], axis=1).tobytes()  # filter 0 per row
    header = struct.pack(">IIBBBBB", w, h, depth, color_type, 0, 0, 0)
    return (b"\x89PNG\r\n\x1a\n" + _chunk(b"IHDR", header) + _chunk(b"IDAT", zlib.compress(raw, 6))
            + _chunk(b"IEND", b""))


def _chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))


def write_png(path: str | os.PathLike, image: np.ndarray) -> None:
    """Write a PNG atomically (temporary name, then rename)."""
    data = png_bytes(image)
    with atomic_output(path) as tmp:
        with open(tmp, "wb") as f:
            f.write(data)
