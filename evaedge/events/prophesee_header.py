"""The ASCII `%` header of Prophesee RAW (EVT 2.0 / 3.0) and DAT files.

Lines that start with `%` until the first line that does not (newer files end it with `% end`).
Keys seen: `% evt 2.0|3.0`, `% format EVT3;height=720;width=1280`, `% geometry 1280x720`,
`% Width N` / `% Height N` (DAT), `% Version 2` (DAT), `% plugin_name hal_plugin_gen3_fx3`,
`% t0 N` (written by faery). Sources: aestream/faery `read_prophesee_header`.

A binary payload may itself start with the byte `%` (0x25). A "line" holding bytes that are not
printable ASCII, or longer than 1 KiB, is therefore taken as the start of the payload.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field

from evaedge.errors import EvaedgeError
from evaedge.events.limits import check_time_offset, parse_int

_MAX_HEADER_BYTES = 1 << 20
_MAX_LINE = 1024
_PRINTABLE = re.compile(rb"^[\x20-\x7e\t\r]*$")

# Sensor size implied by the HAL plugin name when the header gives no geometry (Metavision names:
# hal_plugin_gen3_fx3, hal_plugin_gen31_evk2, hal_plugin_gen41_evk3, hal_plugin_imx636_evk4, ...).
_PLUGIN_SIZES = [
    (re.compile(r"gen4|imx636|imx646"), (1280, 720)),
    (re.compile(r"genx320|imx320"), (320, 320)),
    (re.compile(r"gen3"), (640, 480)),
]


@dataclass
class PropheseeHeader:
    length: int  # bytes up to the first payload byte
    keys: dict[str, str] = field(default_factory=dict)  # first word after % -> rest of the line
    lines: list[str] = field(default_factory=list)

    @property
    def evt_version(self) -> str | None:
        """"2.0", "2.1", "3.0", "" (an empty `% evt` line) or None (no `% evt` / `% format`)."""
        if "evt" in self.keys:
            return _normalise_version((self.keys["evt"].split() or [""])[0])
        if "format" in self.keys:
            return _normalise_version(self.keys["format"].split(";")[0])
        return None

    @property
    def dat_version(self) -> int | None:
        text = (self.keys.get("Version") or "").strip()
        return int(text) if text.isascii() and text.isdigit() else None

    @property
    def geometry(self) -> tuple[int, int] | None:
        """(width, height) declared by the header itself, or None."""
        if "format" in self.keys:
            fields = dict(f.split("=", 1) for f in self.keys["format"].split(";") if "=" in f)
            if "width" in fields and "height" in fields:
                return _ints(fields["width"], fields["height"])
        if "geometry" in self.keys:
            parts = self.keys["geometry"].lower().split("x")
            if len(parts) == 2:
                return _ints(*parts)
        if "Width" in self.keys and "Height" in self.keys:
            return _ints(self.keys["Width"], self.keys["Height"])
        return None

    @property
    def plugin_geometry(self) -> tuple[int, int] | None:
        """Sensor size implied by `% plugin_name` (gen3 -> 640×480, gen41 -> 1280×720)."""
        name = self.keys.get("plugin_name", "").lower()
        for pattern, size in _PLUGIN_SIZES:
            if pattern.search(name):
                return size
        return None

    def t0_us(self, path: str) -> int:
        """Time origin added to every event (faery writes `% t0`); 0 when absent; an
        EvaedgeError when it is not an integer within ±2^62 µs."""
        text = self.keys.get("t0", self.keys.get("T0"))
        if text is None:
            return 0
        return check_time_offset(path, parse_int(path, text, "'% t0'"), "'% t0'")


def _ints(w: str, h: str) -> tuple[int, int] | None:
    """Two plain ASCII integers (int() would also take '١٢', '1_000' or ' +5')."""
    w, h = w.strip(), h.strip()
    if all(v.isascii() and v.isdigit() for v in (w, h)):
        return int(w), int(h)
    return None


def _normalise_version(text: str) -> str:
    text = text.strip().lower().removeprefix("evt")
    return {"2": "2.0", "3": "3.0"}.get(text, text)


def read_header(path: str, data: bytes | None = None) -> PropheseeHeader:
    """Parse the `%` header at the start of `path` (or of `data`, the file's first bytes)."""
    if data is None:
        with open(path, "rb") as f:
            data = f.read(_MAX_HEADER_BYTES)
    header = PropheseeHeader(0)
    pos = 0
    while pos < len(data) and data[pos:pos + 1] == b"%":
        end = data.find(b"\n", pos, pos + _MAX_LINE)
        if end < 0:
            if len(data) - pos < _MAX_LINE and _PRINTABLE.match(data[pos:]):
                raise EvaedgeError(f"{path}: truncated inside the '%' header (no payload)")
            break
        line = data[pos:end]
        if not _PRINTABLE.match(line):
            break  # a payload word that happens to start with 0x25
        pos = end + 1
        text = line[1:].decode("ascii").strip()
        header.lines.append(text)
        if text == "end":
            break
        words = text.split(None, 1)
        if words:
            header.keys.setdefault(words[0], words[1].strip() if len(words) > 1 else "")
    header.length = pos
    if pos and pos >= len(data) and len(data) < _MAX_HEADER_BYTES:
        raise EvaedgeError(f"{path}: only a '%' header, no event data (truncated?)")
    return header
