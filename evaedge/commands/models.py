"""`evaedge models`: the model presets with measured parameters and MACs per step.

Measuring needs torch (4–10 s to import and count on a small machine), so the figures are measured
by the code below, run by scripts/measure_presets.py into evaedge/assets/presets.json, and read back
from that asset (evaedge/onnx/presets.py); `--measure` measures them again. Only bool options here: typer coerces any other
value through pydantic, which would add about a second to the start.
"""

from __future__ import annotations

import json
from typing import Annotated

import typer

from evaedge.onnx.embedded import embedded_models
from evaedge.onnx.presets import MEASURE_COMMAND, PRESET_TABLE, format_table, read_table
from evaedge.commands._common import require_extra


def models(
    json_out: Annotated[bool, typer.Option("--json", help="print JSON instead of a table")] = False,
    measure: Annotated[bool, typer.Option("--measure", help="measure now with PyTorch (extra 'train') "
                                                            "instead of reading the shipped figures")] = False,
) -> None:
    """List the presets: parameters and conv MACs per bin step (measured) at their resolution."""
    table = measure_table() if measure else read_table(PRESET_TABLE)
    if json_out:
        typer.echo(json.dumps(table["presets"], indent=2))
        return
    typer.echo(format_table(table["presets"]))
    source = "measured now" if measure else f"measured by `{table['measured_by']}`, torch {table['torch']}"
    typer.echo(f"MACs: conv multiply-accumulates per bin step (encoder for one bin + SMR levels + "
               f"upsampling), bias excluded; sizes not divisible by 32 are counted padded up. "
               f"Figures {source}.")
    typer.echo(f"embedded (evaedge run --model NAME): {', '.join(embedded_models()) or 'none in this build'}")


def measure_table() -> dict:
    """Every preset measured with torch (evaedge/models/preset_figures.py)."""
    require_extra("train")
    # lazy: torch is the train extra; the CLI starts without it
    from evaedge.models.preset_figures import measure_table as measure

    return measure()
