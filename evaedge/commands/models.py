"""`evaedge models`: the model presets with measured parameters and MACs per step.

Measuring needs torch (4–10 s to import and count on a small machine), so the figures are measured
by the code below, run by scripts/measure_presets.py into evaedge/assets/presets.json, and read back
from that asset; `--measure` measures them again. Only bool options here: typer coerces any other
value through pydantic, which would add about a second to the start.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer

from evaedge.errors import EvaedgeError
from evaedge.fileio import atomic_output
from evaedge.onnx.embedded import ASSETS_DIR, embedded_models
from evaedge.commands._common import require_extra

PRESET_TABLE = ASSETS_DIR / "presets.json"
MEASURE_COMMAND = "python scripts/measure_presets.py"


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


def format_table(rows: list[dict]) -> str:
    lines = [f"{'preset':<8}{'params':>10}{'GMAC/step':>11}  {'at':<9}{'bins':>5}{'tau':>8}"]
    for r in rows:
        lines.append(f"{r['preset']:<8}{r['params'] / 1e6:>9.3f}M{r['macs_per_step'] / 1e9:>11.3f}  "
                     f"{r['height']}x{r['width']:<5}{r['bins']:>5}{r['tau_us'] / 1000:>6.0f}ms")
    return "\n".join(lines)


def measure_table() -> dict:
    """Build every preset with torch and count its parameters and MACs per step."""
    require_extra("train")
    # lazy: torch is the train extra; the CLI starts without it
    import torch

    from evaedge.models import PRESETS

    return {"measured_by": MEASURE_COMMAND, "torch": torch.__version__.split("+")[0],
            "presets": [measure_preset(name) for name in PRESETS]}


def measure_preset(name: str) -> dict:
    """One preset's row: its shape and timing settings, parameters and conv MACs per step."""
    from evaedge.models import EvaFlow, count_macs, count_params, get_preset  # lazy: torch, as above

    cfg = get_preset(name)
    model = EvaFlow(cfg)
    return {"preset": name, "params": count_params(model), "height": cfg.height, "width": cfg.width,
            "macs_per_step": count_macs(model, cfg.height, cfg.width), "bins": cfg.bins,
            "tau_us": cfg.tau_us, "upsample": cfg.upsample, "warp": cfg.warp}


def read_table(path: Path) -> dict:
    try:
        table = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise EvaedgeError(f"{path}: cannot read the preset figures ({exc}); measure them with "
                           f"`{MEASURE_COMMAND}`") from None
    if not isinstance(table, dict) or not isinstance(table.get("presets"), list):
        raise EvaedgeError(f"{path}: not a preset table; measure it again with `{MEASURE_COMMAND}`")
    return table


def write_table(path: Path, table: dict) -> None:
    with atomic_output(path) as tmp:
        Path(tmp).write_text(json.dumps(table, indent=2) + "\n")
