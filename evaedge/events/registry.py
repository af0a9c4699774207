"""Pick the reader for a file by its content (magic bytes, header) first and its extension second.

Content decides whenever it can: a RAW file named `.dat` is read as RAW. The extension is only
used when the content matches nothing, to say what the file was expected to be.

| content                                   | format                   | reader          |
|-------------------------------------------|--------------------------|-----------------|
| HDF5 with `events/{x,y,t,p}`              | DSEC layout              | DsecReader      |
| HDF5 with `davis/left/events`             | MVSEC                    | MvsecReader     |
| `#!AER-DAT4.0`                            | iniVation AEDAT 4.0      | Aedat4Reader    |
| `#!AER-DAT2.0` / `#!AER-DAT3.1`           | jAER AEDAT 2.0 / 3.1     | Aedat2Reader / Aedat3Reader |
| `%` header with `evt` / `format` line     | Prophesee RAW EVT 2.0/3.0| RawReader       |
| `%` header otherwise, then type + size 8  | Prophesee DAT            | DatReader       |
| `EVEDGEB1`                                | evaedge bindump          | BinDumpReader   |
| `Event Stream`                            | Event Stream 2.x (DVS, ATIS) | EventStreamReader |
| text lines `t x y p`                      | ECD events.txt           | EcdReader       |
| MCAP / SQLite, or a folder with metadata.yaml | ROS 2 bag (EventPacket) | RosbagReader  |
"""

from __future__ import annotations

import contextlib
import importlib
import os

from evaedge.errors import EvaedgeError
from evaedge.events.array import EventArray
from evaedge.events.limits import H5_ERRORS
from evaedge.events.prophesee_header import read_header
from evaedge.events.source import EventSource, set_sensor_size

# kind (from detect_format) -> (module under evaedge.events, reader class); imported on demand so
# that opening a RAW file never imports h5py. A new format adds one row here and one test in
# _by_content.
READERS = {
    "dsec": ("dsec", "DsecReader"),
    "mvsec": ("mvsec", "MvsecReader"),
    "aedat4": ("aedat4", "Aedat4Reader"),
    "aedat2": ("aedat2", "Aedat2Reader"),
    "aedat3": ("aedat3", "Aedat3Reader"),
    "raw": ("raw", "RawReader"),
    "dat": ("dat", "DatReader"),
    "bindump": ("bindump", "BinDumpReader"),
    "es": ("es", "EventStreamReader"),
    "ecd": ("ecd", "EcdReader"),
    "rosbag": ("rosbag", "RosbagReader"),
}

_HDF5 = b"\x89HDF\r\n\x1a\n"
_HEAD_BYTES = 1 << 16
_KNOWN_OTHER = {
    b"#!AER-DAT1.0": "AEDAT 1.0", b"#!AER-DAT3.0": "AEDAT 3.0",
}
_EXTENSIONS = {".h5": "an HDF5 (DSEC) file", ".hdf5": "an HDF5 (DSEC / MVSEC) file",
               ".raw": "a Prophesee RAW file", ".dat": "a Prophesee DAT file",
               ".aedat4": "an AEDAT 4.0 file", ".aedat": "an AEDAT 2.0 / 3.1 file", ".txt": "an ECD events.txt file",
               ".bin": "an evaedge bindump", ".es": "an Event Stream file", ".mcap": "an MCAP ROS 2 bag", ".db3": "an SQLite ROS 2 bag"}


def detect_format(path: str | os.PathLike) -> str:
    """One of READERS' kinds ("dsec", "aedat4", "aedat2", "raw", ...); EvaedgeError otherwise."""
    path = os.fspath(path)
    if not os.path.exists(path):
        raise EvaedgeError(f"{path}: no such file")
    if os.path.isdir(path) and _is_bag_folder(path):
        return "rosbag"
    if os.path.isdir(path):
        raise EvaedgeError(f"{path}: is a directory, expected an event file")
    with open(path, "rb") as f:
        head = f.read(_HEAD_BYTES)
    if not head:
        raise EvaedgeError(f"{path}: empty file")
    kind = _by_content(path, head)
    if kind is None:
        raise EvaedgeError(_unknown_message(path, head))
    return kind


def _is_bag_folder(path: str) -> bool:
    """A rosbag2 folder: metadata.yaml, or (metadata lost) .db3 / .mcap storage files."""
    return any(n == "metadata.yaml" or n.endswith((".db3", ".mcap")) for n in os.listdir(path))


def _by_content(path: str, head: bytes) -> str | None:
    if head.startswith(_HDF5):
        return _hdf5_kind(path)
    if head.startswith(b"#!AER-DAT4.0"):
        return "aedat4"
    if head.startswith((b"#!AER-DAT2.0", b"#!AER-DAT3.1")):
        return "aedat2" if head.startswith(b"#!AER-DAT2.0") else "aedat3"
    if head.startswith(b"EVEDGEB1"):
        return "bindump"
    if head.startswith(b"Event Stream"):
        return "es"
    if head.startswith((b"\x89MCAP0\r\n", b"SQLite format 3\x00")):
        return "rosbag"
    if head.startswith(b"%"):
        header = read_header(path, head)
        if header.evt_version is not None:
            return "raw"
        if "Version" in header.keys or "Data" in header.keys:
            return "dat"  # a DAT header; DatReader checks the event type and size after it
        raise EvaedgeError(f"{path}: Prophesee '%' header with neither an '% evt' / '% format' "
                           f"line (RAW) nor '% Version' (DAT)")
    from evaedge.events.ecd import looks_like_ecd  # lazy: reader modules load on demand (READERS)
    return "ecd" if looks_like_ecd(head) else None


def _hdf5_kind(path: str) -> str:
    import h5py  # lazy: opening a file that is not HDF5 never imports h5py
    try:
        with h5py.File(path, "r") as f:
            if _is_group(f, "events") and "t" in f["events"]:
                return "dsec"
            if "davis" in f:
                return "mvsec"
            if _is_group(f, "CD") and "events" in f["CD"]:
                raise EvaedgeError(f"{path}: Prophesee HDF5 (ECF-compressed CD/events) is not "
                                   f"supported; export it to RAW or DAT with Metavision")
            keys = ", ".join(sorted(f.keys())[:8]) or "none"
    except H5_ERRORS as exc:
        raise EvaedgeError(f"{path}: HDF5 file that cannot be opened, truncated or corrupt "
                           f"({exc})") from None
    raise EvaedgeError(f"{path}: HDF5 file without events/x,y,t,p (DSEC) or davis/left/events "
                       f"(MVSEC); top-level keys: {keys}")


def _is_group(f, name: str) -> bool:
    import h5py  # lazy: as in _hdf5_kind
    return name in f and isinstance(f[name], h5py.Group)


def _unknown_message(path: str, head: bytes) -> str:
    for magic, name in _KNOWN_OTHER.items():
        if head.startswith(magic):
            return f"{path}: {name} files are not supported"
    ext = os.path.splitext(path)[1].lower()
    shown = head[:16]
    if ext in _EXTENSIONS:
        return (f"{path}: named like {_EXTENSIONS[ext]}, but its content is not one "
                f"(starts with {shown!r})")
    return f"{path}: unknown event file format (starts with {shown!r})"


def open_events(path: str | os.PathLike, topic: str | None = None,
                size: tuple[int, int] | None = None, sensor: str | None = None,
                keep_all: bool = False) -> EventSource:
    """Open any supported recording for chunked reading by time (`topic`: of a ROS 2 bag; `size`:
    (width, height) of a recording that does not carry it, checked against its events; `sensor`:
    the chip of an AEDAT 2.0 file whose header names none). keep_all: the whole file will be read
    (read_events): readers that can decode it once straight into columns of every event do (RAW,
    DAT, AEDAT 4, Event Stream; see evaedge/events/scan.py)."""
    path = os.fspath(path)
    kind = detect_format(path)
    if topic is not None and kind != "rosbag":
        raise EvaedgeError(f"{path}: --topic applies to ROS 2 bags, this is a {kind} file")
    if sensor is not None and kind != "aedat2":
        raise EvaedgeError(f"{path}: --sensor applies to AEDAT 2.0 files, this is a {kind} file")
    module, reader = READERS[kind]
    cls = getattr(importlib.import_module(f"{__package__}.{module}"), reader)
    if kind == "rosbag":
        options = {"topic": topic}
    elif kind == "aedat2":
        options = {"sensor": sensor}
    else:
        options = {"keep_all": True} if keep_all and getattr(cls, "supports_keep_all", False) else {}
    source = cls(path, **options)
    if size is not None:
        with _closed_on_error(source):
            set_sensor_size(source, *size)
    return source


@contextlib.contextmanager
def _closed_on_error(source: EventSource):
    try:
        yield
    except BaseException:
        source.close()
        raise


def read_events(path: str | os.PathLike, topic: str | None = None,
                size: tuple[int, int] | None = None, sensor: str | None = None) -> EventArray:
    """Read a whole recording into memory: one decode straight into the returned columns for
    RAW, DAT and AEDAT 4 (use open_events to read a recording in bounded memory)."""
    with open_events(path, topic=topic, size=size, sensor=sensor, keep_all=True) as source:
        return source.read_all()
