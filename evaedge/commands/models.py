"""`evaedge models`: the model presets with measured parameters and MACs per step (torch)."""

from __future__ import annotations

from typing import Annotated

import typer

from ._common import require_extra


def models(
    json_out: Annotated[bool, typer.Option("--json", help="print JSON instead of a table")] = False,
) -> None:
    """List the presets: parameters and conv MACs per bin step (measured) at their resolution."""
    require_extra("train")
    import json

    from ..models import PRESETS, EvaFlow, count_macs, count_params

    rows = []
    for name, cfg in PRESETS.items():
        model = EvaFlow(cfg)
        rows.append({"preset": name, "params": count_params(model), "height": cfg.height,
                     "width": cfg.width, "macs_per_step": count_macs(model, cfg.height, cfg.width),
                     "bins": cfg.bins, "tau_us": cfg.tau_us, "upsample": cfg.upsample,
                     "warp": cfg.warp})
    if json_out:
        typer.echo(json.dumps(rows, indent=2))
        return
    typer.echo(f"{'preset':<8}{'params':>10}{'GMAC/step':>11}  {'at':<9}{'bins':>5}{'tau':>8}")
    for r in rows:
        typer.echo(f"{r['preset']:<8}{r['params'] / 1e6:>9.3f}M{r['macs_per_step'] / 1e9:>11.3f}  "
                   f"{r['height']}x{r['width']:<5}{r['bins']:>5}{r['tau_us'] / 1000:>6.0f}ms")
    typer.echo("MACs: conv multiply-accumulates per bin step (encoder for one bin + SMR levels + "
               "upsampling), bias excluded; sizes not divisible by 32 are counted padded up.")
    from ..embedded import embedded_models

    typer.echo(f"embedded (evaedge run --model NAME): {', '.join(embedded_models()) or 'none in this build'}")
