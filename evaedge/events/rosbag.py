"""ROS 2 bags of `event_camera_msgs/msg/EventPacket` (metavision_driver, libcaer_driver), no ROS needed.

Storage and CDR come from the PyPI package `rosbags` (sqlite3 `.db3` and `.mcap`); the EventPacket
definition is registered here, so bags without embedded definitions read too. Accepted paths: a
bag folder (metadata.yaml + storage files; without metadata.yaml, its .db3 / .mcap files by name)
or one storage file. The storage of each file is told
by its content (MCAP magic / SQLite header), so a metadata.yaml with `storage_identifier: ""`
(as some recorders write it) still reads; a zstd-compressed bag goes through rosbags' own reader.

Topic: `topic=` names it; by default the only EventPacket topic (several or none: EvaedgeError
listing the topics). Encodings, time policies and the sensor size: rosbag_codecs.py (evt3 in
sensor µs, libcaer / libcaer_cmp in host µs since the epoch). Trigger edges are not CD events:
they are skipped by `read`, counted in `.num_triggers` and returned by `read_triggers()`.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Iterator

import numpy as np
from rosbags.rosbag2 import Reader
from rosbags.rosbag2.storage_mcap import McapReader
from rosbags.rosbag2.storage_sqlite3 import Sqlite3Reader
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from ruamel.yaml import YAML

from evaedge.errors import EvaedgeError
from evaedge.events.rosbag_codecs import SUPPORTED_ENCODINGS, CodecState, TriggerEvents, decode_packet
from evaedge.events.scan import Decoded, ScannedSource

EVENT_PACKET = "event_camera_msgs/msg/EventPacket"
# event_camera_msgs msg_ros2/EventPacket.msg, and the two standard types it uses
_DEFINITIONS = {
    "builtin_interfaces/msg/Time": "int32 sec\nuint32 nanosec\n",
    "std_msgs/msg/Header": "builtin_interfaces/Time stamp\nstring frame_id\n",
    EVENT_PACKET: ("std_msgs/Header header\nuint32 height\nuint32 width\nuint64 seq\n"
                   "uint64 time_base\nstring encoding\nbool is_bigendian\nuint8[] events\n"),
    "sensor_msgs/msg/Image": ("std_msgs/Header header\nuint32 height\nuint32 width\n"
                              "string encoding\nuint8 is_bigendian\nuint32 step\nuint8[] data\n"),
}
_MCAP_MAGIC, _SQLITE_MAGIC = b"\x89MCAP0\r\n", b"SQLite format 3\x00"
BLOCK_BYTES = 4 << 20  # payload bytes of the messages decoded together as one block


def typestore():
    """A rosbags typestore with EventPacket, Header, Time and sensor_msgs/Image registered."""
    store = get_typestore(Stores.EMPTY)
    types = {}
    for name, text in _DEFINITIONS.items():
        types.update(get_types_from_msg(text, name))
    store.register(types)
    return store


def storage_of(path: Path) -> str | None:
    """"mcap" or "sqlite3" from the file's first bytes (None for anything else)."""
    try:
        with open(path, "rb") as f:
            head = f.read(16)
    except OSError:
        return None
    if head.startswith(_MCAP_MAGIC):
        return "mcap"
    return "sqlite3" if head.startswith(_SQLITE_MAGIC) else None


class RosbagReader(ScannedSource):
    """An open ROS 2 bag; one decoding pass on open builds the time index (blocks of messages)."""

    def __init__(self, path: str | os.PathLike, topic: str | None = None,
                 block_bytes: int = BLOCK_BYTES):
        self.path = os.fspath(path)
        self._block_bytes = block_bytes
        self._store = typestore()
        self._storages = _open_storages(Path(self.path))
        try:
            self.topic = self._pick_topic(topic)
            self.size_origin = "message"
            self.encoding: str | None = None
            self.num_triggers = 0
            self._guard(self._index)
        except BaseException:
            self.close()
            raise

    def _pick_topic(self, topic: str | None) -> str:
        types = {}
        for storage in self._storages:
            for conn in storage.connections:
                types[conn.topic] = conn.msgtype
        listed = ", ".join(f"{t} ({m})" for t, m in sorted(types.items())) or "none"
        if topic is not None:
            if types.get(topic) != EVENT_PACKET:
                what = "is not in the bag" if topic not in types else f"is {types[topic]}"
                raise EvaedgeError(f"{self.path}: topic {topic} {what}, expected {EVENT_PACKET}; "
                                   f"topics: {listed}")
            return topic
        found = sorted(t for t, m in types.items() if m == EVENT_PACKET)
        if len(found) == 1:
            return found[0]
        if not found:
            raise EvaedgeError(f"{self.path}: no {EVENT_PACKET} topic; topics: {listed}")
        raise EvaedgeError(f"{self.path}: {len(found)} EventPacket topics ({', '.join(found)}); "
                           f"choose one with --topic")

    def _guard(self, fn, *args):
        """Runs fn, turning a damaged bag's library error into one EvaedgeError line."""
        try:
            return fn(*args)
        except EvaedgeError:
            raise
        except Exception as exc:  # rosbags, apsw and the MCAP parser raise their own types
            raise EvaedgeError(f"{self.path}: cannot read the bag, truncated or corrupt "
                               f"({type(exc).__name__}: {exc})") from None

    def _messages(self, start: int = 0) -> Iterator[Any]:
        """The topic's messages in bag order, deserialised, from the start-th on."""
        i = 0
        for storage in self._storages:
            conns = [c for c in storage.connections if c.topic == self.topic]
            if not conns:
                continue
            for conn, _, raw in storage.messages(conns):
                if i >= start:
                    yield self._store.deserialize_cdr(raw, EVENT_PACKET)
                i += 1

    def _scan(self):
        state, first, msgs, nbytes = CodecState(), 0, [], 0
        self._state_after = state
        for i, msg in enumerate(self._messages()):
            self._check_message(msg, i)
            msgs.append(msg)
            nbytes += msg.events.size
            if nbytes >= self._block_bytes:
                yield from self._flush_block(first, msgs, state)
                state, first, msgs, nbytes = self._state_after, i + 1, [], 0
        if msgs:
            yield from self._flush_block(first, msgs, state)
        self.dropped_events = self._state_after.outside  # outside the sensor (as the codecs)
        self.clamped_events = self._state_after.clamped
        if self.encoding is None:
            raise EvaedgeError(f"{self.path}: topic {self.topic} has no messages")

    def _flush_block(self, first: int, msgs: list, state: CodecState):
        dec, triggers, self._state_after = _decode_messages(msgs, state)
        self.num_triggers += int(triggers.t_us.size)
        yield (first, len(msgs), state), dec

    def _check_message(self, msg, i: int) -> None:
        if msg.encoding not in SUPPORTED_ENCODINGS:
            raise EvaedgeError(f"{self.path}: message {i} of {self.topic} has encoding "
                               f"'{msg.encoding}'; supported: {', '.join(SUPPORTED_ENCODINGS)}")
        if self.encoding is None:
            self.encoding = msg.encoding
            self.declared_size = (int(msg.width), int(msg.height)) if msg.width and msg.height \
                else None
        elif msg.encoding != self.encoding:
            raise EvaedgeError(f"{self.path}: encoding changes from '{self.encoding}' to "
                               f"'{msg.encoding}' at message {i} of {self.topic}")

    def _decode(self, handle) -> Decoded:
        return self._guard(self._decode_block, handle, False)[0]

    def _decode_block(self, handle, triggers: bool = True) -> tuple[Decoded, TriggerEvents]:
        first, count, state = handle
        msgs = []
        for msg in self._messages(first):
            msgs.append(msg)
            if len(msgs) == count:
                break
        dec, edges, _ = _decode_messages(msgs, state, triggers)
        return dec, edges

    def read_triggers(self) -> TriggerEvents:
        """Every external-trigger edge of the topic (evt3 bags; empty for the others)."""
        parts = [self._guard(self._decode_block, b.handle)[1] for b in self._blocks]
        return TriggerEvents(*(np.concatenate([getattr(p, f) for p in parts] or [np.zeros(0)])
                               for f in ("t_us", "edge", "id")))

    def close(self) -> None:
        for storage in getattr(self, "_storages", []):
            try:
                storage.close()
            except Exception:  # closing a damaged storage can fail again; nothing to keep
                pass
        self._storages = []


def _decode_messages(msgs: list, state: CodecState,
                     triggers: bool = True) -> tuple[Decoded, TriggerEvents, CodecState]:
    if msgs and msgs[0].encoding == "evt3":
        # one decode for the block: EVT 3 carries no per-packet time base, and each message's
        # whole words (an odd trailing byte is dropped, as per message) continue the stream
        words = np.concatenate([m.events[:m.events.size - m.events.size % 2] for m in msgs])
        return decode_packet("evt3", words, 0, int(msgs[0].width), int(msgs[0].height), state,
                             triggers)
    parts, trig = [], []
    for msg in msgs:
        dec, edges, state = decode_packet(msg.encoding, msg.events, int(msg.time_base),
                                          int(msg.width), int(msg.height), state, triggers)
        parts.append(dec)
        trig.append(edges)
    cat = [np.concatenate([getattr(d, f) for d in parts]) for f in ("x", "y", "t_us", "p")]
    tcat = [np.concatenate([getattr(t, f) for t in trig]) for f in ("t_us", "edge", "id")]
    return Decoded(*cat), TriggerEvents(*tcat), state


def _open_storages(path: Path) -> list:
    """rosbags storage readers, opened, in bag order (EvaedgeError for anything unreadable)."""
    if not path.exists():
        raise EvaedgeError(f"{path}: no such file or folder")
    files = _bag_files(path) if path.is_dir() else [path]
    if path.is_dir() and _compressed(path):
        return [_open_one(path, lambda: _dir_reader(path))]
    storages = []
    try:
        for file in files:
            storages.append(_open_one(file, lambda f=file: _storage_reader(f)))
    except BaseException:
        for s in storages:
            s.close()
        raise
    return storages


def _open_one(path: Path, make):
    try:
        reader = make()
        reader.open()
    except EvaedgeError:
        raise
    except Exception as exc:  # rosbags / apsw / MCAP errors of a damaged or partial bag
        raise EvaedgeError(f"{path}: cannot open as a ROS 2 bag, truncated or corrupt "
                           f"({type(exc).__name__}: {exc})") from None
    return reader


def _storage_reader(file: Path):
    kind = storage_of(file)
    if kind is None:
        raise EvaedgeError(f"{file}: neither an MCAP nor an SQLite (.db3) bag file")
    return McapReader(file) if kind == "mcap" else Sqlite3Reader(file)


def _metadata(folder: Path) -> dict:
    try:
        data = YAML(typ="safe").load((folder / "metadata.yaml").read_text())
        return data["rosbag2_bagfile_information"]
    except Exception as exc:  # ruamel raises many types; a bad metadata.yaml is one error
        raise EvaedgeError(f"{folder}/metadata.yaml: not a rosbag2 metadata file "
                           f"({type(exc).__name__}: {exc})") from None


def _bag_files(folder: Path) -> list[Path]:
    """The storage files in bag order: metadata.yaml's list, else (metadata lost) the folder's
    .db3 / .mcap files by name (rosbag2 numbers its splits _0, _1, ...)."""
    if not (folder / "metadata.yaml").is_file():
        files = sorted(p for p in folder.iterdir() if p.suffix in (".db3", ".mcap"))
        if not files:
            raise EvaedgeError(f"{folder}: is a folder without metadata.yaml or bag files, "
                               f"expected a ROS 2 bag")
        return sorted(files, key=lambda p: (len(p.name), p.name))
    names = _metadata(folder).get("relative_file_paths") or []
    files = [folder / Path(n).name for n in names]
    missing = [str(f) for f in files if not f.exists()]
    if missing:
        raise EvaedgeError(f"{folder}: bag files missing: {', '.join(missing)}")
    if not files:
        raise EvaedgeError(f"{folder}/metadata.yaml lists no bag files")
    return files


def _compressed(folder: Path) -> bool:
    if not (folder / "metadata.yaml").is_file():
        return False
    mode = str(_metadata(folder).get("compression_mode") or "").lower()
    return mode not in ("", "none")


def _dir_reader(folder: Path):
    """rosbags' own folder reader (zstd file / message compression); needs a storage id."""
    if not _metadata(folder).get("storage_identifier"):
        raise EvaedgeError(f"{folder}: compressed bag whose metadata.yaml names no storage")
    return _FolderStorage(Reader(folder))


class _FolderStorage:
    """rosbags.rosbag2.Reader seen as one storage (connections, messages, open, close)."""

    def __init__(self, reader):
        self._reader = reader

    @property
    def connections(self):
        return self._reader.connections

    def messages(self, connections):
        return self._reader.messages(connections)

    def open(self) -> None:
        self._reader.open()

    def close(self) -> None:
        self._reader.close()
