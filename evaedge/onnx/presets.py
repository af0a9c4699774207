"""The shipped preset figures, evaedge/assets/presets.json: each model preset's parameters and conv
MACs per bin step, measured with torch by scripts/measure_presets.py and read here without it (what
`evaedge models` prints).

The table: {"measured_by": MEASURE_COMMAND, "torch": version, "presets": [row, ...]}, a row per
preset: preset, params, height, width, macs_per_step, bins, tau_us, upsample, warp.
"""

from __future__ import annotations

import json
from pathlib import Path

from evaedge.errors import EvaedgeError
from evaedge.fileio import atomic_output
from evaedge.onnx.embedded import ASSETS_DIR

PRESET_TABLE = ASSETS_DIR / "presets.json"
MEASURE_COMMAND = "python scripts/measure_presets.py"


def read_table(path: Path = PRESET_TABLE) -> dict:
    try:
        table = json.loads(Path(path).read_text())
    except (OSError, ValueError) as exc:
        raise EvaedgeError(f"{path}: cannot read the preset figures ({exc}); measure them with "
                           f"`{MEASURE_COMMAND}`") from None
    if not isinstance(table, dict) or not isinstance(table.get("presets"), list):
        raise EvaedgeError(f"{path}: not a preset table; measure it again with `{MEASURE_COMMAND}`")
    return table


def write_table(path: Path, table: dict) -> None:
    with atomic_output(path) as tmp:
        Path(tmp).write_text(json.dumps(table, indent=2) + "\n")


def format_table(rows: list[dict]) -> str:
    """The rows as a text table: preset, parameters, GMAC per step, size, bins, τ."""
    lines = [f"{'preset':<8}{'params':>10}{'GMAC/step':>11}  {'at':<9}{'bins':>5}{'tau':>8}"]
    for r in rows:
        lines.append(f"{r['preset']:<8}{r['params'] / 1e6:>9.3f}M{r['macs_per_step'] / 1e9:>11.3f}  "
                     f"{r['height']}x{r['width']:<5}{r['bins']:>5}{r['tau_us'] / 1000:>6.0f}ms")
    return "\n".join(lines)
