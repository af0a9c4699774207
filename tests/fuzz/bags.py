"""ROS 2 bags as a fuzz kind: single .db3 / .mcap storage files of EventPacket messages (evt3,
libcaer, libcaer_cmp; small synthetic bags, and the first messages of the real bags of
../shared/data/real/ros2-* when present), mutated at four levels:

- bytes: the generic byte edits of mutate.py on the whole file;
- container: SQLite tables and rows (rows deleted, duplicated, re-timed, re-topiced; topics and
  metadata lying; tables dropped) or MCAP records and chunks (lengths, opcodes, records dropped or
  duplicated, chunk headers, records inside chunks; a chunk edited gets CRC 0 = unchecked);
- CDR: one message's fields (width, height, encoding, time_base, seq, stamp) or its raw bytes;
- codec: one message's payload words (EVT 3 word types, libcaer times and addresses, libcaer_cmp
  codes), or the message list itself (dropped, duplicated, swapped messages).
The check is that of every event input (formats.check_events)."""

from __future__ import annotations

import dataclasses
import shutil
import sqlite3
import struct
import tempfile
from pathlib import Path

import numpy as np

from .formats import check_events, preload_readers
from .kinds import Kind, register
from .mutate import BYTE_EDITS, byte_edit
from .seeds import REAL_DIR, random_events

_REAL = [("ros2-evt3-db3/test_events_1.db3", "real-evt3.db3"),
         ("ros2-davis346-mcap/test_events_2_0.mcap", "real-libcaer_cmp.mcap")]
_REAL_MESSAGES = 12
_LIMITS = [0, 1, -1, 2**31 - 1, 2**31, 2**32 - 1, 2**63 - 1, -2**63, 2**62]


# -- seeds ---------------------------------------------------------------------------------------

def _payloads(encoding: str, n_packets: int = 6, per_packet: int = 100) -> list[dict]:
    from evaedge.events.evt3_encoder import encode_evt3

    ev = random_events(n_packets * per_packet, (64, 48), seed=3)
    t, x, y, p = (np.asarray(a, np.int64) for a in (ev.t_us, ev.x, ev.y, ev.p))
    packets = []
    for k in range(n_packets):
        s = slice(k * per_packet, (k + 1) * per_packet)
        base_us = int(t[s][0])
        if encoding == "evt3":
            payload = b""  # the whole stream's words, split below
        elif encoding == "libcaer":
            data = (x[s].astype(np.uint32) << 17) | (y[s].astype(np.uint32) << 2) \
                | (p[s].astype(np.uint32) << 1) | 1
            payload = np.stack([data, (t[s] - base_us).astype(np.uint32)], 1).astype("<u4").tobytes()
        else:
            payload = _cmp_words(t[s] - base_us, x[s], y[s], p[s])
        packets.append(dict(encoding=encoding, events=payload, time_base=base_us * 1000,
                            width=64, height=48, stamp_ns=base_us * 1000))
    if encoding == "evt3":  # one stream split into packets (EVT 3 carries its state across them)
        words = encode_evt3(t, x, y, p)
        for k, part in enumerate(np.array_split(words, n_packets)):
            packets[k]["events"], packets[k]["time_base"] = part.tobytes(), 0
    return packets


def _cmp_words(t, x, y, p) -> bytes:
    """libcaer_cmp words, one event each: TIME_HIGH, TIME_LOW, ADDR_X, ADDR_Y with polarity."""
    w = np.stack([(0 << 12) | ((t >> 12) & 0xFFF), (1 << 12) | (t & 0xFFF), (2 << 12) | x,
                  (3 << 12) | y | (p << 11)], 1)
    return w.astype("<u2").tobytes()


def _write_bag(out: Path, messages: list[tuple], storage: str) -> None:
    """Raw CDR messages [(topic, msgtype, timestamp, raw)] as one storage file `out`."""
    from evaedge.events.rosbag import typestore
    from evaedge.io.flowbag import _open_writer

    store = typestore()
    with tempfile.TemporaryDirectory(dir=out.parent) as tmp:
        folder = Path(tmp) / "bag"
        writer = _open_writer(folder, storage)
        conns = {}
        for topic, msgtype, stamp, raw in messages:
            if topic not in conns:
                conns[topic] = writer.add_connection(topic, msgtype, typestore=store)
            writer.write(conns[topic], stamp, raw)
        writer.close()
        (stored,) = [p for p in folder.iterdir() if p.suffix in (".db3", ".mcap")]
        shutil.move(stored, out)


def _read_bag(path: Path, limit: int | None = None) -> list[tuple]:
    from rosbags.rosbag2.storage_mcap import McapReader
    from rosbags.rosbag2.storage_sqlite3 import Sqlite3Reader

    reader = McapReader(path) if path.suffix == ".mcap" else Sqlite3Reader(path)
    reader.open()
    try:
        out = []
        for conn, stamp, raw in reader.messages(reader.connections):
            out.append((conn.topic, conn.msgtype, stamp, bytes(raw)))
            if limit is not None and len(out) == limit:
                break
        return out
    finally:
        reader.close()


def make_bag_seeds(folder: Path, real: bool) -> list[Path]:
    from evaedge.events.rosbag import EVENT_PACKET, typestore

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    store, seeds = typestore(), []
    for encoding in ("evt3", "libcaer", "libcaer_cmp"):
        messages = []
        for seq, pk in enumerate(_payloads(encoding)):
            header = store.types["std_msgs/msg/Header"](
                stamp=store.types["builtin_interfaces/msg/Time"](
                    sec=pk["stamp_ns"] // 10**9, nanosec=pk["stamp_ns"] % 10**9), frame_id="camera")
            msg = store.types[EVENT_PACKET](
                header=header, height=pk["height"], width=pk["width"], seq=seq,
                time_base=pk["time_base"], encoding=encoding, is_bigendian=False,
                events=np.frombuffer(pk["events"], np.uint8))
            messages.append(("/event_camera/events", EVENT_PACKET, pk["stamp_ns"],
                             bytes(store.serialize_cdr(msg, EVENT_PACKET))))
        for storage, ext in (("sqlite3", ".db3"), ("mcap", ".mcap")):
            seeds.append(folder / f"{encoding}{ext}")
            _write_bag(seeds[-1], messages, storage)
    for rel, name in _REAL if real else []:
        if (REAL_DIR / rel).is_file():  # their first messages, rewritten: cases stay fast
            seeds.append(folder / name)
            storage = "mcap" if name.endswith(".mcap") else "sqlite3"
            _write_bag(seeds[-1], _read_bag(REAL_DIR / rel, _REAL_MESSAGES), storage)
    return seeds


# -- mutations -----------------------------------------------------------------------------------

def mutate_bag(seed: Path, out: Path, rng: np.random.Generator) -> str:
    levels = ["bytes", "container", "cdr", "codec", "messages"]
    level = str(rng.choice(levels, p=[0.25, 0.3, 0.15, 0.2, 0.1]))
    if level == "bytes":
        return byte_edit(seed, out, rng)
    if level == "container":
        shutil.copyfile(seed, out)
        if out.suffix == ".db3":
            return "sql " + _sql_edit(out, rng)
        data = bytearray(out.read_bytes())
        done = _mcap_edit(data, rng)
        out.write_bytes(bytes(data))
        return "mcap " + done
    messages = _read_bag(seed)
    done = _messages_edit(messages, rng) if level == "messages" else _message_edit(messages, level, rng)
    _write_bag(out, messages, "mcap" if out.suffix == ".mcap" else "sqlite3")
    return done


def _pick(rng, options):
    return options[int(rng.integers(0, len(options)))]


def _sql_edit(path: Path, rng: np.random.Generator) -> str:
    con = sqlite3.connect(path)
    try:
        ids = [r[0] for r in con.execute("SELECT id FROM messages")]
        mid = _pick(rng, ids) if ids else 1
        edits = {
            "delete row": "DELETE FROM messages WHERE id = ?",
            "duplicate row": "INSERT INTO messages (topic_id, timestamp, data) "
                             "SELECT topic_id, timestamp, data FROM messages WHERE id = ?",
            "timestamp": f"UPDATE messages SET timestamp = {_pick(rng, _LIMITS)} WHERE id = ?",
            "topic_id": f"UPDATE messages SET topic_id = {_pick(rng, [0, 2, -1, 99])} WHERE id = ?",
            "empty data": "UPDATE messages SET data = x'' WHERE id = ?",
            "short data": "UPDATE messages SET data = substr(data, 1, length(data) / 2) WHERE id = ?",
            "text data": "UPDATE messages SET data = 'abc' WHERE id = ?",
            "null-ish data": "UPDATE messages SET data = zeroblob(64) WHERE id = ?",
            "swap ids": "UPDATE messages SET id = -id WHERE id = ?",
        }
        topics = {
            "topic type": "UPDATE topics SET type = '{}'".format(
                _pick(rng, ["", "sensor_msgs/msg/Image", "a/b", "event_camera_msgs/msg/EventPacket2"])),
            "topic name": "UPDATE topics SET name = ''",
            "serialization": "UPDATE topics SET serialization_format = 'json'",
            "qos": "UPDATE topics SET offered_qos_profiles = '- {{:'",
            "no topics": "DELETE FROM topics",
            "definition": "UPDATE message_definitions SET encoded_message_definition = 'uint8 x [' ",
            "schema": f"UPDATE schema SET schema_version = {_pick(rng, [0, 99, -1])}",
            "metadata": "UPDATE metadata SET metadata = '{{['",
        }
        tables = ["messages", "topics", "schema", "metadata", "message_definitions"]
        choice = _pick(rng, list(edits) + list(topics) + ["drop table"])
        if choice == "drop table":
            table = _pick(rng, tables)
            _try(con, f"DROP TABLE {table}")
            return f"drop table {table}"
        if choice in edits:
            _try(con, edits[choice], (mid,))
            return f"{choice} {mid}"
        _try(con, topics[choice])
        return choice
    finally:
        con.commit()
        con.close()


def _try(con, sql: str, args=()) -> None:
    try:
        con.execute(sql, args)
    except sqlite3.Error:  # a table the seed lacks (older bag versions): the edit is a no-op
        pass


# MCAP: magic, then records (opcode u8, length u64, content); a chunk (0x06) holds records too:
# start u64, end u64, uncompressed size u64, crc u32, compression (u32 length + text), records
# (u64 length + bytes). A message (0x05): channel u16, sequence u32, log time u64, publish time
# u64, data.
_MAGIC = 8


def _records(data: bytes | bytearray, start: int, end: int) -> list[tuple[int, int, int]]:
    """(offset, opcode, length) of the well-formed records in [start, end)."""
    out, pos = [], start
    while pos + 9 <= end:
        op, n = data[pos], struct.unpack_from("<Q", data, pos + 1)[0]
        if pos + 9 + n > end:
            break
        out.append((pos, op, n))
        pos += 9 + n
    return out


def _chunk_records(data, at: int) -> tuple[int, int]:
    """(start, end) of the records inside the chunk record at `at`."""
    c = at + 9
    name_len = struct.unpack_from("<I", data, c + 28)[0]
    rec_len_at = c + 32 + name_len
    start = rec_len_at + 8
    return start, start + struct.unpack_from("<Q", data, rec_len_at)[0]


def _mcap_edit(data: bytearray, rng: np.random.Generator) -> str:
    top = _records(data, _MAGIC, len(data) - _MAGIC)
    if not top:
        return "(no records)"
    chunks = [r for r in top if r[1] == 0x06]
    inner = chunks and rng.random() < 0.5
    if inner:
        chunk = _pick(rng, chunks)
        a, b = _chunk_records(data, chunk[0])
        records = _records(data, a, b) or [chunk]
        struct.pack_into("<I", data, chunk[0] + 9 + 24, 0)  # CRC 0: the edit is not caught by it
    else:
        records = top
    at, op, n = _pick(rng, records)
    what = _pick(rng, ["length", "opcode", "delete", "duplicate", "field", "chunk header"]
                 if not inner and op == 0x06 else ["length", "opcode", "delete", "duplicate", "field"])
    where = f"{'inner ' if inner else ''}record 0x{op:02x}@{at}"
    if what == "length":
        value = _pick(rng, [0, 1, n - 1, n + 1, 2**32, 2**63, 2**64 - 1])
        struct.pack_into("<Q", data, at + 1, value % 2**64)
        return f"{where} length {n}->{value}"
    if what == "opcode":
        value = int(rng.integers(0, 256))
        data[at] = value
        return f"{where} opcode -> 0x{value:02x}"
    if what == "delete":
        del data[at:at + 9 + n]
        return f"{where} deleted"
    if what == "duplicate":
        data[at:at] = data[at:at + 9 + n]
        return f"{where} duplicated"
    if what == "chunk header":
        offset = _pick(rng, [0, 8, 16, 28])  # start, end, uncompressed size, compression length
        size = 4 if offset == 28 else 8
        value = _pick(rng, [0, 1, 2**32 - 1, 2**63 - 1]) % 2**(8 * size)
        data[at + 9 + offset:at + 9 + offset + size] = value.to_bytes(size, "little")
        return f"{where} header +{offset}={value}"
    if n == 0:
        return f"{where} (empty)"
    offset = int(rng.integers(0, min(n, 32)))
    size = min(_pick(rng, [1, 2, 4, 8]), n - offset)
    value = _pick(rng, [0, 0xFF, 0x7F, 0x80]) * size
    data[at + 9 + offset:at + 9 + offset + size] = bytes([value % 256]) * size
    return f"{where} field +{offset}:{size}={value % 256:#x}"


def _message_edit(messages: list[tuple], level: str, rng: np.random.Generator) -> str:
    """One message's CDR (its fields, or its bytes) or its codec payload edited."""
    from evaedge.events.rosbag import EVENT_PACKET, typestore

    i = int(rng.integers(0, len(messages)))
    topic, msgtype, stamp, raw = messages[i]
    if level == "cdr" and rng.random() < 0.4:
        data = bytearray(raw)
        done = BYTE_EDITS[_pick(rng, ["flip", "overwrite", "field", "truncate"])](data, rng)
        messages[i] = (topic, msgtype, stamp, bytes(data))
        return f"cdr bytes of message {i}: {done}"
    store = typestore()
    msg = store.deserialize_cdr(raw, EVENT_PACKET)
    if level == "cdr":
        msg, done = _field_edit(msg, rng)
    else:
        payload = bytearray(bytes(msg.events))
        done = _codec_edit(msg.encoding, payload, rng)
        msg = dataclasses.replace(msg, events=np.frombuffer(bytes(payload), np.uint8))
    messages[i] = (topic, msgtype, stamp, bytes(store.serialize_cdr(msg, EVENT_PACKET)))
    return f"{level} of message {i}: {done}"


def _field_edit(msg, rng: np.random.Generator):
    name = _pick(rng, ["width", "height", "seq", "time_base", "encoding", "is_bigendian", "stamp"])
    if name == "encoding":
        value = _pick(rng, ["", "mono8", "evt3", "libcaer", "libcaer_cmp", "evt2", "EVT3"])
        return dataclasses.replace(msg, encoding=value), f"encoding={value!r}"
    if name == "is_bigendian":
        return dataclasses.replace(msg, is_bigendian=True), "is_bigendian=True"
    if name == "stamp":
        sec = _pick(rng, [0, -1, 2**31 - 1, -2**31])
        stamp = dataclasses.replace(msg.header.stamp, sec=sec)
        return dataclasses.replace(msg, header=dataclasses.replace(msg.header, stamp=stamp)), f"sec={sec}"
    bits = 32 if name in ("width", "height") else 64
    value = _pick(rng, [0, 1, 7, 65535, 65536, 2**31, 2**bits - 1, 2**(bits - 1) - 1]) % 2**bits
    return dataclasses.replace(msg, **{name: value}), f"{name}={value}"


def _codec_edit(encoding: str, payload: bytearray, rng: np.random.Generator) -> str:
    """Words of the message's own codec set to chosen codes and extreme values."""
    if rng.random() < 0.2 or len(payload) < 8:
        cut = int(rng.integers(0, len(payload) + 1))
        extra = b"\x01" if rng.random() < 0.5 else b""
        payload[cut:] = extra
        return f"payload cut at {cut}{' + 1 byte' if extra else ''}"
    if encoding == "libcaer":
        rec = int(rng.integers(0, len(payload) // 8))
        part = _pick(rng, ["ts", "data"])
        value = _pick(rng, [0, 1, 2**31 - 1, 2**31, 2**32 - 1, 0x7FFF << 2 | 1, 0x7FFF << 17 | 1])
        struct.pack_into("<I", payload, rec * 8 + (4 if part == "ts" else 0), value)
        return f"libcaer record {rec} {part}={value:#x}"
    codes = {"evt3": [0x0, 0x2, 0x3, 0x4, 0x5, 0x6, 0x8, 0xA, 0xE, 0xF], "libcaer_cmp": range(16)}
    words = []
    for _ in range(int(rng.integers(1, 6))):
        at = int(rng.integers(0, len(payload) // 2))
        code = _pick(rng, list(codes.get(encoding, range(16))))
        value = _pick(rng, [0, 1, 0x7FF, 0x800, 0xFFF, int(rng.integers(0, 4096))])
        struct.pack_into("<H", payload, at * 2, (code << 12) | value)
        words.append(f"{at}={code:x}:{value:#x}")
    return f"{encoding} words " + ",".join(words)


def _messages_edit(messages: list[tuple], rng: np.random.Generator) -> str:
    i = int(rng.integers(0, len(messages)))
    what = _pick(rng, ["drop", "duplicate", "swap", "stamp"])
    if what == "drop" and len(messages) > 1:
        del messages[i]
    elif what == "duplicate":
        messages.insert(i, messages[i])
    elif what == "swap":
        j = int(rng.integers(0, len(messages)))
        messages[i], messages[j] = messages[j], messages[i]
        return f"messages {i} and {j} swapped"
    elif what == "stamp":
        value = _pick(rng, [0, 2**63 - 1, 1])
        topic, msgtype, _, raw = messages[i]
        messages[i] = (topic, msgtype, value, raw)
        return f"message {i} log time {value}"
    return f"message {i} {what}"


register(Kind("rosbag", make_bag_seeds, mutate_bag, check_events, preload_readers))
