"""Seeded mutations of a seed file: bit flips, overwrites with extreme values, truncations,
duplicated and deleted ranges, edits of header / text tokens, and (HDF5) structure edits.
`mutate(fmt, seed, out, rng)` writes the mutated file and returns what it did (to reproduce)."""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import numpy as np

# values that break parsers: empty, signs, exponents, non-ASCII digits, int32 / int64 / uint64
# limits, NaN and infinity, and sizes beyond any sensor
TOKENS = ["", "0", "-1", "abc", "1e3", "\u00b2", "4294967295", "18446744073709551615",
          "9223372036854775807", "9223372036854775808", "100000", "nan", "inf", "-inf", "1e20",
          "65536", "70000", "-0", "1.5", "0x10", "1000000000"]
_EXTREME = [b"\x00", b"\xff", b"\x7f", b"\x80"]
_NUMBER = re.compile(rb"-?[0-9]+(\.[0-9]+)?([eE][-+]?[0-9]+)?")
_HDF5 = ("dsec", "mvsec")


def mutate(fmt: str, seed: Path, out: Path, rng: np.random.Generator) -> str:
    """Write a mutation of `seed` to `out`; returns its description."""
    if fmt in _HDF5 and rng.random() < 0.5:
        shutil.copyfile(seed, out)
        return _h5_edit(fmt, out, rng)
    data = bytearray(seed.read_bytes())
    kinds = ["flip", "overwrite", "field", "truncate", "duplicate", "delete", "token", "xml"]
    weights = [3, 3, 2, 1, 1, 1, 3 if fmt in ("ecd", "evt2", "evt3", "dat") else 0,
               3 if fmt == "aedat4" else 0]
    p = np.asarray(weights, float) / sum(weights)
    steps = [str(rng.choice(kinds, p=p)) for _ in range(int(rng.integers(1, 3)))]
    done = [BYTE_EDITS[kind](data, rng) for kind in steps]
    out.write_bytes(bytes(data))
    return "; ".join(done)


def byte_edit(seed: Path, out: Path, rng: np.random.Generator) -> str:
    """One generic byte edit of `seed` (no text tokens) written to `out`; returns what it did."""
    data = bytearray(seed.read_bytes())
    kind = str(rng.choice(["flip", "overwrite", "field", "truncate", "duplicate", "delete"]))
    done = BYTE_EDITS[kind](data, rng)
    out.write_bytes(bytes(data))
    return done


def _offset(data: bytearray, rng: np.random.Generator) -> int:
    """Half the edits hit the first 512 bytes (headers), the rest anywhere."""
    n = max(len(data), 1)
    return int(rng.integers(0, min(n, 512))) if rng.random() < 0.5 else int(rng.integers(0, n))


def _flip(data, rng) -> str:
    flips = []
    for _ in range(int(rng.integers(1, 9))):
        at, bit = _offset(data, rng), int(rng.integers(0, 8))
        if at < len(data):
            data[at] ^= 1 << bit
            flips.append(f"{at}.{bit}")
    return "flip " + ",".join(flips)


def _overwrite(data, rng) -> str:
    at, n = _offset(data, rng), int(rng.integers(1, 9))
    fill = bytes(rng.integers(0, 256, n, dtype=np.uint8)) if rng.random() < 0.5 \
        else _EXTREME[int(rng.integers(0, 4))] * n
    data[at:at + n] = fill
    return f"overwrite {at}+{n}={fill.hex()}"


def _field(data, rng) -> str:
    """An aligned 4- or 8-byte little-endian integer field set to a limit value."""
    size = 4 if rng.random() < 0.6 else 8
    at = _offset(data, rng) // size * size
    value = [0, 1, 2**31 - 1, 2**31, 2**32 - 1, 2**63 - 1, 2**63, 2**64 - 1][int(rng.integers(0, 8))]
    value &= (1 << (8 * size)) - 1
    data[at:at + size] = value.to_bytes(size, "little")
    return f"field {at}:{size}={value}"


def _truncate(data, rng) -> str:
    n = int(rng.integers(0, len(data) + 1))
    del data[n:]
    return f"truncate {n}"


def _duplicate(data, rng) -> str:
    a = _offset(data, rng)
    b = min(len(data), a + int(rng.integers(1, 4096)))
    at = int(rng.integers(0, len(data) + 1))
    data[at:at] = data[a:b]
    return f"duplicate {a}:{b}@{at}"


def _delete(data, rng) -> str:
    a = _offset(data, rng)
    b = min(len(data), a + int(rng.integers(1, 4096)))
    del data[a:b]
    return f"delete {a}:{b}"


def _token(data, rng) -> str:
    """A number in the text part (header lines, ECD lines, AEDAT XML) replaced by a bad token."""
    text_end = len(data) if data[:1] != b"#" and data[:1] != b"%" else _text_end(data)
    numbers = [m for m in _NUMBER.finditer(bytes(data[:text_end]))]
    if not numbers:
        return "token (none)"
    m = numbers[int(rng.integers(0, len(numbers)))] if rng.random() < 0.7 else numbers[0]
    token = TOKENS[int(rng.integers(0, len(TOKENS)))].encode()
    data[m.start():m.end()] = token
    return f"token {m.group().decode()}@{m.start()}={token.decode()!r}"


def _text_end(data: bytearray) -> int:
    """End of an ASCII header: up to `% end`, the AEDAT XML's `</dv>`, or 4 KiB."""
    for marker in (b"% end\n", b"</dv>"):
        at = data.find(marker, 0, 1 << 16)
        if at >= 0:
            return at + len(marker)
    return min(len(data), 4096)


def _xml_token(data, rng) -> str:
    """AEDAT 4.0: a number of the XML description (sizeX, sizeY, a stream's name) replaced by a
    bad token, with the string and header lengths fixed so that the flatbuffer stays valid."""
    start, end = data.find(b"<dv"), data.find(b"</dv>")
    if start < 22 or end < 0:
        return "xml (none)"
    numbers = list(_NUMBER.finditer(bytes(data[start:end])))
    if not numbers:
        return "xml (none)"
    m = numbers[int(rng.integers(0, len(numbers)))]
    token = TOKENS[int(rng.integers(0, len(TOKENS)))].encode()
    delta = len(token) - (m.end() - m.start())
    data[start + m.start():start + m.end()] = token
    for at in (start - 4, 14):  # the description string's length, the IOHeader's length
        value = int.from_bytes(data[at:at + 4], "little") + delta
        data[at:at + 4] = (value & 0xFFFFFFFF).to_bytes(4, "little")
    return f"xml {m.group().decode()}={token.decode()!r}"


BYTE_EDITS = {"flip": _flip, "overwrite": _overwrite, "field": _field, "truncate": _truncate,
               "duplicate": _duplicate, "delete": _delete, "token": _token, "xml": _xml_token}


def _h5_edit(fmt: str, path: Path, rng: np.random.Generator) -> str:
    """One structural edit of an HDF5 file: a dataset replaced by a group, another rank, dtype
    or length, extreme values, a removed dataset, odd attributes or t_offset."""
    import h5py

    with h5py.File(path, "r+") as f:
        names = []
        f.visit(lambda n: names.append(n) if isinstance(f[n], h5py.Dataset) else None)
        name = names[int(rng.integers(0, len(names)))]
        kind = ["group", "rank", "dtype", "length", "values", "delete", "attrs"][int(rng.integers(0, 7))]
        data = f[name][()]
        if kind == "attrs":
            key = ["width", "height", "tau_us"][int(rng.integers(0, 3))]
            value = [0, -1, 2**40, "abc", 1.5, np.zeros(3)][int(rng.integers(0, 6))]
            f.attrs[key] = value
            return f"attrs {key}={value!r}"
        del f[name]
        if kind == "group":
            f.create_group(name)
        elif kind == "rank":
            arr = np.asarray(data)
            f[name] = arr.reshape(-1) if arr.ndim > 1 else arr.reshape(-1, 1)
        elif kind == "dtype":
            dtype = ["S8", "f4", "i1", "bool", "u8", "c8"][int(rng.integers(0, 6))]
            arr = np.asarray(data)
            with np.errstate(all="ignore"):
                f[name] = arr.astype(str).astype("S8") if dtype == "S8" else arr.astype(dtype)
            kind = f"dtype {dtype}"
        elif kind == "length":
            arr = np.atleast_1d(np.asarray(data))
            f[name] = arr[:int(rng.integers(0, arr.shape[0] + 1))]
        elif kind == "values":
            arr = np.array(data, copy=True)
            flat = arr.reshape(-1)
            if flat.size and arr.dtype.kind in "fiu":
                at = int(rng.integers(0, flat.size))
                is_float = arr.dtype.kind == "f"
                info = np.finfo(arr.dtype) if is_float else np.iinfo(arr.dtype)
                extreme = [info.max, info.min, 0, 7, 2**16 + 1] + ([np.nan, np.inf] if is_float else [])
                value = extreme[int(rng.integers(0, len(extreme)))]
                with np.errstate(all="ignore"):  # ints wrap on purpose (65537 -> 1 in uint16)
                    flat[at] = np.array(value).astype(arr.dtype)
                kind = f"values [{at}]={value}"
            f[name] = arr
        return f"h5 {kind} {name}"
