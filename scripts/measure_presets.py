"""Measure every model preset (parameters, conv MACs per step) with PyTorch and write the figures
`evaedge models` prints: evaedge/assets/presets.json. Rerun after changing a preset (a test holds the
asset to a fresh measurement). Needs the 'train' extra: python scripts/measure_presets.py"""

from evaedge.models.preset_figures import measure_table
from evaedge.onnx.presets import PRESET_TABLE, format_table, write_table

if __name__ == "__main__":
    table = measure_table()
    write_table(PRESET_TABLE, table)
    print(format_table(table["presets"]))
    print(f"wrote {PRESET_TABLE}")
