"""DSEC optical flow as files: 16-bit RGB PNGs (ground truth and benchmark submissions) and the
timestamp tables beside them, read and written with zlib + numpy (no image library, no torch).

DSEC (`check_optical_flow_submission.py: flow_16bit_to_float`): u = (R − 2^15)/128,
v = (G − 2^15)/128, valid = B == 1 (read as RGB); written as round(flow·128 + 2^15), clipped to
16 bits (|flow| < 256 px). Ground-truth timestamps (`forward_timestamps.txt`): `#` header, rows
"from_us, to_us". The benchmark's test timestamps (`test_forward_flow_timestamps/<seq>.csv`): a
`#` header, rows "from_us, to_us, file_index"; a submission holds `<seq>/<file_index:06d>.png`.
"""

from __future__ import annotations

import os
import struct
import zlib

import numpy as np

from evaedge.errors import EvaedgeError
from evaedge.fileio import atomic_output
from evaedge.io.viz import png_bytes

_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_CHANNELS = {0: 1, 2: 3, 4: 2, 6: 4}  # colour type -> samples per pixel (no palette)


def read_png16(path) -> np.ndarray:
    """A non-interlaced greyscale/RGB(A) PNG at bit depth 8 or 16 -> uint16/uint8 [H,W,C]."""
    path = os.fspath(path)
    with open(path, "rb") as f:
        data = f.read()
    if not data.startswith(_SIGNATURE):
        raise EvaedgeError(f"{path}: not a PNG file")
    header, idat = _chunks(path, data)
    width, height, depth, ctype, interlace = header
    if ctype not in _CHANNELS or depth not in (8, 16) or interlace:
        raise EvaedgeError(f"{path}: unsupported PNG (colour type {ctype}, depth {depth}, "
                           f"interlace {interlace})")
    channels = _CHANNELS[ctype]
    bpp = channels * depth // 8
    try:
        raw = zlib.decompress(idat)
    except zlib.error as exc:
        raise EvaedgeError(f"{path}: corrupt PNG image data ({exc})") from None
    stride = width * bpp
    if len(raw) != height * (stride + 1):
        raise EvaedgeError(f"{path}: truncated PNG image data")
    pixels = _unfilter(path, np.frombuffer(raw, np.uint8).reshape(height, stride + 1), bpp)
    if depth == 16:
        return pixels.view(">u2").astype(np.uint16).reshape(height, width, channels)
    return pixels.reshape(height, width, channels)


def _chunks(path: str, data: bytes):
    pos, header, idat = 8, None, []
    while pos + 8 <= len(data):
        length, kind = struct.unpack(">I4s", data[pos:pos + 8])
        body = data[pos + 8:pos + 8 + length]
        if len(body) != length:
            raise EvaedgeError(f"{path}: truncated PNG chunk {kind!r}")
        if kind == b"IHDR":
            w, h, depth, ctype, _, _, interlace = struct.unpack(">IIBBBBB", body)
            header = (w, h, depth, ctype, interlace)
        elif kind == b"IDAT":
            idat.append(body)
        elif kind == b"IEND":
            break
        pos += 12 + length
    if header is None or not idat:
        raise EvaedgeError(f"{path}: PNG without IHDR or IDAT")
    return header, b"".join(idat)


def _unfilter(path: str, rows: np.ndarray, bpp: int) -> np.ndarray:
    """Undo the per-row PNG filters (0 None, 1 Sub, 2 Up, 3 Average, 4 Paeth)."""
    height, stride = rows.shape[0], rows.shape[1] - 1
    out = np.zeros((height, stride), np.uint8)
    prev = np.zeros(stride, np.uint8)
    for y in range(height):
        kind, line = rows[y, 0], rows[y, 1:]
        if kind == 0:
            cur = line.copy()
        elif kind == 1:  # Sub: running sum along each byte lane, mod 256
            cur = np.cumsum(line.reshape(-1, bpp), axis=0, dtype=np.uint64)
            cur = (cur % 256).astype(np.uint8).reshape(-1)
        elif kind == 2:
            cur = line + prev
        elif kind in (3, 4):
            cur = _sequential(line, prev, bpp, kind)
        else:
            raise EvaedgeError(f"{path}: bad PNG filter type {kind} in row {y}")
        out[y] = cur
        prev = cur
    return out


def _sequential(line: np.ndarray, prev: np.ndarray, bpp: int, kind: int) -> np.ndarray:
    """Average / Paeth depend on the left neighbour: loop over pixels, vectorised over bytes."""
    line = line.astype(np.int32).reshape(-1, bpp)
    up = prev.astype(np.int32).reshape(-1, bpp)
    cur = np.zeros_like(line)
    left = np.zeros(bpp, np.int32)
    upleft = np.zeros(bpp, np.int32)
    for i in range(line.shape[0]):
        b = up[i]
        if kind == 3:
            pred = (left + b) // 2
        else:
            p = left + b - upleft
            pa, pb, pc = np.abs(p - left), np.abs(p - b), np.abs(p - upleft)
            pred = np.where((pa <= pb) & (pa <= pc), left, np.where(pb <= pc, b, upleft))
        cur[i] = (line[i] + pred) & 255
        left, upleft = cur[i], b
    return cur.astype(np.uint8).reshape(-1)


def read_dsec_flow_png(path) -> tuple[np.ndarray, np.ndarray]:
    """DSEC flow PNG -> (flow float32 [2,H,W] in pixels, valid bool [H,W])."""
    img = read_png16(path)
    if img.dtype != np.uint16 or img.shape[2] < 3:
        raise EvaedgeError(f"{os.fspath(path)}: a DSEC flow PNG is 16-bit RGB, got "
                           f"{img.dtype} with {img.shape[2]} channels")
    flow = (img[:, :, :2].astype(np.float32) - 2.0 ** 15) / 128.0
    return np.ascontiguousarray(flow.transpose(2, 0, 1)), img[:, :, 2] == 1


def png_size(path) -> tuple[int, int]:
    """(height, width) from a PNG's header alone (the image data is not read)."""
    path = os.fspath(path)
    with open(path, "rb") as f:
        head = f.read(24)
    if not head.startswith(_SIGNATURE) or head[12:16] != b"IHDR":
        raise EvaedgeError(f"{path}: not a PNG file")
    width, height = struct.unpack(">II", head[16:24])
    return height, width


def encode_dsec_flow(flow: np.ndarray, valid: np.ndarray | None = None) -> np.ndarray:
    """flow [2,H,W] px (+ valid [H,W]) -> uint16 [H,W,3] as DSEC stores it."""
    img = np.empty(flow.shape[1:] + (3,), np.uint16)
    img[..., :2] = np.clip(np.rint(np.moveaxis(flow, 0, -1) * 128.0 + 2.0 ** 15), 0, 65535)
    img[..., 2] = 1 if valid is None else valid
    return img


def write_dsec_flow_png(path, flow: np.ndarray, valid: np.ndarray | None = None) -> None:
    """One DSEC flow PNG, written atomically (a temporary name, then renamed)."""
    data = png_bytes(encode_dsec_flow(flow, valid))
    with atomic_output(path) as tmp:
        with open(tmp, "wb") as f:
            f.write(data)


def read_flow_timestamps(path, columns: int = 2) -> np.ndarray:
    """A DSEC timestamps table -> int64 [K, columns]: (from_us, to_us) of forward_timestamps.txt,
    or (from_us, to_us, file_index) of a test sequence's csv (columns=3). Every interval must end
    after it starts and start after the previous one."""
    path = os.fspath(path)
    try:
        rows = np.loadtxt(path, dtype=np.int64, delimiter=",", comments="#", ndmin=2)
    except (OSError, ValueError) as exc:
        raise EvaedgeError(f"{path}: not a flow timestamps file ({exc})") from None
    names = "'from_us, to_us'" + (", file_index" if columns == 3 else "")
    if rows.shape[1] < columns or np.any(rows[:, 1] <= rows[:, 0]):
        raise EvaedgeError(f"{path}: expected rows {names} with to_us > from_us")
    late = np.flatnonzero(np.diff(rows[:, 0]) <= 0)
    if late.size:
        raise EvaedgeError(f"{path}: timestamps out of order (row {late[0] + 2} starts at "
                           f"{rows[late[0] + 1, 0]} µs, not after row {late[0] + 1}'s {rows[late[0], 0]} µs)")
    return rows[:, :columns]
