"""What the jAER-era AEDAT files (2.0, 3.1) share: the `#`-line text header and the sensors their
chip classes and source names stand for.

A header line starts with `#` and ends with `\\n` (CRLF in the spec); the header ends at the first
line that does not start with `#`, at `#!END-HEADER` (3.1), or at a `#` line that is not text (the
first event's address byte can be 0x23, '#'). It is read up to MAX_HEADER_BYTES (jAER dumps its
preferences into it: tens of kB), never by what the file declares.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from evaedge.errors import EvaedgeError

MAX_HEADER_BYTES = 16 << 20
END_HEADER = b"#!END-HEADER"

# jAER sensor names (AEChip class, 3.1 source description, --sensor) -> (layout, width, height).
# Longest names first: "davis346" must win over "davis34".
SENSORS = {
    "dvs128": ("dvs128", 128, 128),
    "davis128": ("davis", 128, 128),
    "davis208": ("davis", 208, 192),
    "davis240": ("davis", 240, 180),
    "dvs240": ("davis", 240, 180),
    "davis346": ("davis", 346, 260),
    "davis640": ("davis", 640, 480),
}
SENSOR_CHOICES = ("dvs128", "davis240", "davis346", "davis640")


@dataclass(frozen=True)
class Sensor:
    layout: str  # "dvs128" or "davis": how a 2.0 address is laid out
    width: int
    height: int
    name: str


def sensor_named(text: str) -> Sensor | None:
    """The sensor a chip class or source name stands for ("eu.seebetter.ini.chips.davis.
    Davis346B" -> DAVIS346), None if it names none we know."""
    leaf = re.sub(r"[^a-z0-9]", "", text.rsplit(".", 1)[-1].lower())
    for name in sorted(SENSORS, key=len, reverse=True):
        if name in leaf:
            layout, w, h = SENSORS[name]
            return Sensor(layout, w, h, name.upper())
    return None


def given_sensor(path: str, name: str) -> Sensor:
    """--sensor NAME; an EvaedgeError for a name we do not know."""
    sensor = sensor_named(name)
    if sensor is None:
        raise EvaedgeError(f"{path}: --sensor {name!r} is not one of {', '.join(SENSOR_CHOICES)}")
    return sensor


def read_header_lines(path: str, magic: bytes) -> tuple[list[str], int]:
    """(header lines without '#' and line ends, byte offset of the data); the first line must
    be `magic`."""
    with open(path, "rb") as f:
        head = f.read(MAX_HEADER_BYTES)
    if not head.startswith(magic):
        raise EvaedgeError(f"{path}: not an {magic[3:].decode()} file (bad version line)")
    lines, pos = [], 0
    while pos < len(head) and head[pos:pos + 1] == b"#":
        end = head.find(b"\n", pos)
        if end < 0:
            if len(head) == MAX_HEADER_BYTES:
                raise EvaedgeError(f"{path}: header longer than {MAX_HEADER_BYTES >> 20} MB")
            break  # a '#' line without an end: the data starts with a '#' byte
        raw = head[pos:end + 1]
        if not _is_text(raw):
            break
        pos = end + 1
        lines.append(raw.rstrip(b"\r\n").decode("utf-8", "replace")[1:])
        if raw.startswith(END_HEADER):
            break
    return lines, pos


def header_value(lines: list[str], key: str) -> str | None:
    """The value of ` key: value` among the header lines (first match), else None."""
    for line in lines:
        name, sep, value = line.strip().partition(":")
        if sep and name.strip().lower() == key.lower():
            return value.strip()
    return None


def _is_text(line: bytes) -> bool:
    try:
        text = line.decode("utf-8")
    except UnicodeDecodeError:
        return False
    return all(c.isprintable() or c in "\t\r\n" for c in text)
