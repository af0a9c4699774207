"""`evaedge inspect M.onnx`: the step graph's contract, read with onnxruntime alone (no torch)."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Annotated

import typer

from evaedge.contract import INPUT_BIN, INPUT_RESET, OUTPUT_FLOW, state_input_name, state_output_name
from evaedge.units import format_macs


def _dims(shape) -> str:
    return "[" + ",".join(str(d) for d in shape) + "]"


def describe(path: str | os.PathLike) -> dict:
    """The contract as plain data; EvaedgeError (one line) for a file that is not a step graph."""
    # lazy: the runtime (numpy, onnxruntime) loads when the command runs, not at every CLI start
    from evaedge.runtime import Runtime

    rt = Runtime(path, threads=1)  # checks the metadata and the graph's I/O against it
    c = rt.contract
    io = {a.name: (a.type.removeprefix("tensor(").rstrip(")"), a.shape)
          for a in rt.session.get_inputs() + rt.session.get_outputs()}
    names_in = [INPUT_BIN, INPUT_RESET] + [state_input_name(s) for s in c.state_names]
    names_out = [OUTPUT_FLOW] + [state_output_name(s) for s in c.state_names]
    return {
        "path": os.fspath(path), "bytes": Path(path).stat().st_size,
        "size": "dynamic" if c.dynamic else f"{c.height}x{c.width}",
        "inputs": {n: {"type": io[n][0], "shape": io[n][1]} for n in names_in},
        "outputs": {n: {"type": io[n][0], "shape": io[n][1]} for n in names_out},
        "states": dict(zip(c.state_names, c.state_shapes)),
        "metadata": dict(rt.session.get_modelmeta().custom_metadata_map),
    }


def contract_lines(info: dict) -> list[str]:
    """Human-readable lines for `describe(...)`."""
    meta = info["metadata"]
    macs = int(meta.get("macs_per_step", 0))
    lines = [
        f"{info['path']}: evaedge step graph, contract {meta.get('evaedge.contract')}, "
        f"{meta.get('precision')}, {info['bytes'] / 1e6:.2f} MB",
        f"  size      {info['size']}" + (f" (any multiple of {meta.get('size_multiple', 32)})"
                                         if info["size"] == "dynamic" else ""),
        f"  window    {meta.get('bins_per_window')} bins of tau {meta.get('tau_us')} us, "
        f"normalization {meta.get('normalization')}",
        f"  model     preset {meta.get('preset')}, {int(meta.get('params', 0)):,} params, "
        f"{format_macs(macs)}/step at {meta.get('macs_resolution') or info['size']}",
        "  inputs",
    ]
    width = max(len(n) for n in list(info["inputs"]) + list(info["outputs"]))
    lines += [f"    {n:<{width}}  {v['type']} {_dims(v['shape'])}" for n, v in info["inputs"].items()]
    lines.append("  outputs")
    lines += [f"    {n:<{width}}  {v['type']} {_dims(v['shape'])}" for n, v in info["outputs"].items()]
    lines.append("  states (<name>_in -> <name>_out, zeros at a window start)")
    lines += [f"    {n:<{width}}  [{s}]" for n, s in info["states"].items()]
    lines.append("  metadata")
    lines += [f"    {k} = {v}" for k, v in sorted(meta.items())]
    return lines


def inspect(
    model: Annotated[Path, typer.Argument(help="An ONNX step graph written by `evaedge export`.")],
    as_json: Annotated[bool, typer.Option("--json", help="Print the contract as JSON.")] = False,
) -> None:
    """Print a step graph's contract: inputs, outputs, states with shapes, and its metadata.

    Reads the file with onnxruntime only (no torch). A file that is not an evaedge step graph is
    refused with one line and exit code 1.
    """
    info = describe(model)
    typer.echo(json.dumps(info, indent=2) if as_json else "\n".join(contract_lines(info)))
