"""An ONNX file's `metadata_props`, read straight from the protobuf (no onnx, no onnxruntime).

`evaedge synth` takes its default τ and bins from the embedded default model; loading onnxruntime
(or the graph) for two numbers would slow every start. A ModelProto is a sequence of protobuf
fields; `metadata_props` is field 14, each a StringStringEntryProto (key = 1, value = 2). Every
other field, the graph included, is skipped by its length with a seek, so reading costs a few
small reads whatever the model's size.
"""

from __future__ import annotations

import io
import os
from typing import BinaryIO

from evaedge.contract import Contract
from evaedge.onnx.embedded import ASSETS_DIR, DEFAULT_NAME
from evaedge.errors import EvaedgeError

_METADATA_PROPS = 14
_VARINT, _FIXED64, _LENGTH, _FIXED32 = 0, 1, 2, 5


def read_metadata_props(path: str | os.PathLike) -> dict[str, str]:
    """{key: value} of the model's metadata_props, as onnxruntime's custom_metadata_map gives."""
    try:
        with open(path, "rb") as f:
            size = os.fstat(f.fileno()).st_size
            return _scan_model(f, size, path)
    except OSError as exc:
        raise EvaedgeError(f"{path}: cannot read: {exc.strerror}") from None


def _scan_model(f: BinaryIO, size: int, path) -> dict[str, str]:
    props: dict[str, str] = {}
    while f.tell() < size:
        field, wire = _read_key(f, path)
        if field == _METADATA_PROPS and wire == _LENGTH:
            key, value = _parse_entry(_read_bytes(f, _read_varint(f, path), path), path)
            props[key] = value
        else:
            _skip(f, wire, path)
    if f.tell() != size:
        raise EvaedgeError(f"{path}: not an ONNX model (a field runs past the end of the file)")
    return props


def _parse_entry(data: bytes, path) -> tuple[str, str]:
    """A StringStringEntryProto: key (1) and value (2), both strings; absent ones are empty."""
    buf, found = io.BytesIO(data), {1: b"", 2: b""}
    while buf.tell() < len(data):
        field, wire = _read_key(buf, path)
        if wire == _LENGTH and field in found:
            found[field] = _read_bytes(buf, _read_varint(buf, path), path)
        else:
            _skip(buf, wire, path)
    try:
        return found[1].decode("utf-8"), found[2].decode("utf-8")
    except UnicodeDecodeError:
        raise EvaedgeError(f"{path}: a metadata entry is not UTF-8 text") from None


def _read_key(f: BinaryIO, path) -> tuple[int, int]:
    key = _read_varint(f, path)
    return key >> 3, key & 7


def _read_varint(f: BinaryIO, path) -> int:
    value = shift = 0
    while shift < 64:
        byte = f.read(1)
        if not byte:
            raise EvaedgeError(f"{path}: not an ONNX model (truncated protobuf)")
        value |= (byte[0] & 0x7F) << shift
        if byte[0] < 0x80:
            return value
        shift += 7
    raise EvaedgeError(f"{path}: not an ONNX model (malformed protobuf varint)")


def _read_bytes(f: BinaryIO, n: int, path) -> bytes:
    data = f.read(n)
    if len(data) != n:
        raise EvaedgeError(f"{path}: not an ONNX model (truncated protobuf)")
    return data


def _skip(f: BinaryIO, wire: int, path) -> None:
    if wire == _VARINT:
        _read_varint(f, path)
    elif wire in (_FIXED64, _FIXED32):
        f.seek(8 if wire == _FIXED64 else 4, os.SEEK_CUR)
    elif wire == _LENGTH:
        f.seek(_read_varint(f, path), os.SEEK_CUR)
    else:  # groups (3, 4) are not used by ONNX; anything else is not protobuf
        raise EvaedgeError(f"{path}: not an ONNX model (protobuf wire type {wire})")


DEFAULT_MODEL_FILE = ASSETS_DIR / f"{DEFAULT_NAME}.onnx"


def read_contract(path: str | os.PathLike) -> Contract:
    """The step contract of an ONNX file, without loading it (see `read_metadata_props`)."""
    return Contract.from_metadata(read_metadata_props(path), os.fspath(path))


def default_window() -> tuple[int, int]:
    """(tau_us, bins_per_window) of the embedded default model: what `evaedge run` uses by default."""
    if not DEFAULT_MODEL_FILE.is_file():
        raise EvaedgeError(f"{DEFAULT_MODEL_FILE}: the embedded default model is not installed in this "
                           "build; pass --tau and --bins")
    contract = read_contract(DEFAULT_MODEL_FILE)
    return contract.tau_us, contract.bins_per_window
