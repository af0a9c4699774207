"""`evaedge demo`: synth recording -> the embedded model -> accuracy, latency and pictures."""

from __future__ import annotations

from pathlib import Path
from time import perf_counter
from typing import Annotated, Optional

import typer

from evaedge.fileio import check_output_dir


def demo(
    out: Annotated[Path, typer.Option(
        "--out", help="Folder for the recording, flows.h5 and PNGs.")] = Path("evaedge-demo"),
    model: Annotated[Optional[Path], typer.Option(
        "--model", "-m", help="Step model: an .onnx path or an embedded model's name (edge, default; "
        "see `evaedge models`); default: the embedded default.")] = None,
    seconds: Annotated[float, typer.Option("--seconds", help="Length of the synthetic recording.")] = 0.4,
    height: Annotated[int, typer.Option(
        "--height", help="Sensor height of the synthetic recording (dynamic models).")] = 240,
    width: Annotated[int, typer.Option(
        "--width", help="Sensor width of the synthetic recording (dynamic models).")] = 320,
    threads: Annotated[Optional[int], typer.Option(
        "--threads", min=1, help="onnxruntime intra-op threads.")] = None,
) -> None:
    """Make a short synthetic recording, run the model over it bin by bin, print EPE (final and
    intermediate bins), RFWL, latency and GMAC per step, and write flow PNGs and a side-by-side
    picture (events | predicted flow | ground truth | colour key)."""
    # lazy: the runtime (numpy, onnxruntime) loads when the command runs, not at every CLI start
    from evaedge.runtime import Runtime, resolve_model_path
    from evaedge.runtime.demo import run_demo

    check_output_dir(out, inputs=[model])
    started = perf_counter()
    runtime = Runtime(resolve_model_path(model), threads=threads)
    r = run_demo(runtime, out, seconds=seconds, height=height, width=width, log=typer.echo)
    n = runtime.contract.bins_per_window
    typer.echo(f"EPE final bin (F 0->{n - 1}): {r.epe_final:.3f} px   (zero flow: "
               f"{r.epe_zero_final:.3f} px)")
    typer.echo(f"EPE intermediate bins 1..{n - 2}: {r.epe_intermediate:.3f} px   per bin: "
               + " ".join(f"{b}:{v:.2f}" for b, v in sorted(r.per_bin_epe.items())))
    typer.echo(f"RFWL of the final flows: {r.rfwl_final:.3f}   (1 = no sharper than no motion)")
    typer.echo(f"latency after a bin's last event: p50 {r.latency_ms['p50']:.1f} ms, p99 "
               f"{r.latency_ms['p99']:.1f} ms (step p50 {r.inference_ms['p50']:.1f} ms), "
               f"{r.gmacs_per_step:.2f} GMAC per step, threads {runtime.threads}")
    typer.echo(f"{r.frames} frames; pictures: {r.pngs[0]} (events | predicted | ground truth | "
               f"colour key) and {len(r.pngs) - 1} flow PNGs in {r.out_dir}")
    typer.echo(f"done in {perf_counter() - started:.1f} s")
