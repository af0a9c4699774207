"""`evaedge dsec-submit DSEC_ROOT --model M.onnx -o submission/`: the DSEC-Flow benchmark's
submission from an ONNX model, through the torch-free runtime, checked by reading it back."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from evaedge.fileio import check_output_dir
from evaedge.commands._progress import progress_bar


def dsec_submit(
    root: Annotated[Path, typer.Argument(help="DSEC root with test_events/<seq>/events/left/{events,"
                                         "rectify_map}.h5 and test_forward_flow_timestamps/<seq>.csv")],
    out: Annotated[Path, typer.Option("--out", "-o", help="submission folder: <seq>/<file_index:06d>.png, "
                                      "one 16-bit PNG per listed timestamp")],
    model: Annotated[Optional[Path], typer.Option(
        "--model", "-m", help="step model (.onnx or an embedded name) trained for DSEC's 100 ms "
        "windows; needed unless --check")] = None,
    check: Annotated[bool, typer.Option(help="only check an existing submission against the tree's "
                                        "timestamps (every listed PNG there, of the sensor's size)")] = False,
    threads: Annotated[Optional[int], typer.Option(min=1, help="onnxruntime intra-op threads")] = None,
) -> None:
    """Write (or --check) a DSEC-Flow benchmark submission: the flow at every listed test
    timestamp, rectified, encoded as DSEC's 16-bit PNGs (docs/training.md)."""
    # lazy: onnxruntime loads only when a model runs
    from evaedge.runtime.dsec_submission import check_submission, test_sequences, write_submission

    if not check:
        if model is None:
            raise typer.BadParameter("give --model M.onnx (or --check to check a submission)")
        from evaedge.runtime import Runtime, resolve_model_path

        check_output_dir(out, inputs=[root, model])
        total = sum(len(s.rows) for s in test_sequences(root))
        runtime = Runtime(resolve_model_path(model), threads=threads)
        with progress_bar("dsec-submit", total, unit="flows") as bar:
            done = {}

            def progress(name, k, _):
                done[name] = k
                bar.set(sum(done.values()))

            written = write_submission(runtime, root, out, progress)
        typer.echo(f"wrote {written} flow PNGs to {out}")
    flows = check_submission(root, out)
    count = sum(len(v) for v in flows.values())
    typer.echo(f"{out}: {count} PNGs in {len(flows)} sequence folder(s), every listed timestamp present")
