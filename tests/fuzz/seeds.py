"""Small seed files of every format: our writers on random events, a hand-made AEDAT 4.0 file,
and prefixes of the real recordings of ../shared/data/real/ when they are present."""

from __future__ import annotations

import os
import struct
from pathlib import Path

import numpy as np

from evaedge.events.array import EventArray

FORMATS = ("evt2", "evt3", "dat", "aedat4", "ecd", "dsec", "mvsec", "bindump", "es")
REAL_DIR = Path(os.environ.get("EVAEDGE_REAL_DATA",
                               Path(__file__).resolve().parents[2].parent / "shared" / "data" / "real"))
# (format, file under REAL_DIR, bytes kept from its start: prefixes keep cases fast)
_REAL = [("evt2", "prophesee-gen3-evt2-faery/evt2.raw", 64 << 10),
         ("dat", "ncars-atis-dat-tonic/sample_ncars.dat", 64 << 10),
         ("aedat4", "dvxplorer-aedat4-tonic/sample.aedat4", 160 << 10)]


def random_events(n: int, sensor: tuple[int, int], seed: int, t0_us: int = 1_000_000,
                  duration_us: int = 50_000) -> EventArray:
    rng = np.random.default_rng(seed)
    t_us = np.sort(rng.integers(t0_us, t0_us + duration_us, n)).astype(np.int64)
    return EventArray(rng.integers(0, sensor[0], n).astype(np.uint16),
                      rng.integers(0, sensor[1], n).astype(np.uint16), t_us,
                      rng.integers(0, 2, n).astype(np.uint8), *sensor)


def aedat4_bytes(ev: EventArray, compression: int, packet_events: int = 300) -> bytes:
    """A minimal AEDAT 4.0 file written by hand (flatbuffers laid out explicitly); compression
    0 none, 1 LZ4, 3 zstd."""
    desc = (f'<dv version="2.0"><node name="outInfo" path="/mainloop/Recorder/outInfo/">'
            f'<node name="0" path="/mainloop/Recorder/outInfo/0/">'
            f'<attr key="typeIdentifier" type="string">EVTS</attr>'
            f'<node name="info" path="/mainloop/Recorder/outInfo/0/info/">'
            f'<attr key="sizeX" type="int">{ev.width}</attr>'
            f'<attr key="sizeY" type="int">{ev.height}</attr></node></node></node></dv>').encode()
    header = (struct.pack("<I4s", 24, b"IOHE") + struct.pack("<5H", 10, 20, 4, 8, 16) + b"\0" * 6
              + struct.pack("<iiqI", 16, compression, -1, 4) + struct.pack("<I", len(desc))
              + desc + b"\0")
    out = [b"#!AER-DAT4.0\r\n", struct.pack("<I", len(header)), header]
    compress = {0: lambda b: b, 1: __import__("lz4.frame").frame.compress,
                3: __import__("zstandard").ZstdCompressor().compress}[compression]
    rec = np.zeros(len(ev), [("t", "<i8"), ("x", "<i2"), ("y", "<i2"), ("on", "u1"), ("_", "V3")])
    rec["t"], rec["x"], rec["y"], rec["on"] = ev.t_us, ev.x, ev.y, ev.p
    for i in range(0, len(ev), packet_events):
        part = rec[i:i + packet_events]
        body = (struct.pack("<I4s", 16, b"EVTS") + struct.pack("<3H", 6, 8, 4) + b"\0" * 2
                + struct.pack("<iI", 8, 8) + b"\0" * 4 + struct.pack("<I", len(part))
                + part.tobytes())
        payload = compress(struct.pack("<I", len(body)) + body)
        out += [struct.pack("<iI", 0, len(payload)), payload]
    return b"".join(out)


def make_seeds(folder: str | os.PathLike, real: bool = True) -> dict[str, list[Path]]:
    """Write the seed files into `folder`; {format: [paths]}."""
    from evaedge.events.bindump import write_bindump
    from evaedge.events.dat import write_dat
    from evaedge.events.dsec import write_dsec
    from evaedge.events.ecd import write_ecd
    from evaedge.events.mvsec import write_mvsec
    from evaedge.events.raw import write_raw
    from fixtures.es_files import es_bytes

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    ev = random_events(600, (64, 48), seed=1)
    seeds: dict[str, list[Path]] = {f: [] for f in FORMATS}

    def add(fmt: str, name: str, write) -> None:
        path = folder / name
        write(path)
        seeds[fmt].append(path)

    add("evt2", "a.evt2.raw", lambda p: write_raw(p, ev, evt="2.0"))
    add("evt3", "a.evt3.raw", lambda p: write_raw(p, ev, evt="3.0"))
    add("evt3", "b.evt3.raw", lambda p: write_raw(p, ev, evt="3.0", geometry=False,
                                                  plugin_name="hal_plugin_gen3_fx3"))
    add("dat", "a.dat", lambda p: write_dat(p, ev))
    add("aedat4", "a.aedat4", lambda p: p.write_bytes(aedat4_bytes(ev, 0, 200)))
    add("aedat4", "b.aedat4", lambda p: p.write_bytes(aedat4_bytes(ev, 1, 200)))
    add("aedat4", "c.aedat4", lambda p: p.write_bytes(aedat4_bytes(ev, 3, 200)))
    add("ecd", "a.txt", lambda p: write_ecd(p, ev))
    add("dsec", "a.h5", lambda p: write_dsec(p, ev))
    t_s = ev.t_us / 1e6 + 1.5e9
    add("mvsec", "a.hdf5", lambda p: write_mvsec(p, ev.x, ev.y, t_s, ev.p.astype(np.int8) * 2 - 1))
    add("bindump", "a.bin", lambda p: write_bindump(p, ev))
    ev0 = EventArray(ev.x, ev.y, ev.t_us - ev.t_us[0] + 300, ev.p, ev.width, ev.height)  # .es: from 0
    add("es", "a.es", lambda p: p.write_bytes(es_bytes(ev0, "dvs", resets=3)))
    add("es", "b.es", lambda p: p.write_bytes(es_bytes(ev0, "atis", resets=3, crossings=100)))
    if real:
        for fmt, rel, keep in _REAL:
            src = REAL_DIR / rel
            if src.is_file():
                with open(src, "rb") as f:
                    add(fmt, f"real-{src.name}", lambda p, data=f.read(keep): p.write_bytes(data))
    return seeds
