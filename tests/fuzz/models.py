"""ONNX step graphs as a fuzz kind: the toy graphs of tests/fixtures/toy_onnx.py (fixed 32×64 and
dynamic) and the embedded edge model, mutated as bytes (flips, overwrites, truncations), as graphs
(nodes, inputs, outputs or initializers dropped: a truncated graph; inputs renamed, reshaped or
retyped; opset and IR version out of reach) and as metadata that lies (τ, bins per window, state
shapes and names, size, or a key dropped).

A case runs `evaedge inspect M`, `evaedge run --model M events.bin -o out.h5` (a 64×32 recording)
and, on CLI cases, `evaedge profile M --steps 2`: each must exit 0 or give one `error:` line
naming the model (or the recording); a run that exits 0 must leave a flows file whose frames
match the recording (shape, time order, window starts) - else `broken`; a failed run leaves no
output and no temporary file - else `cli`."""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np

from .cli import invoke, judge, leftovers
from .kinds import Kind, Outcome, register
from .mutate import byte_edit
from .seeds import random_events

EVENTS_NAME = "events-64x32.bin"  # beside the seeds: the recording every run case reads
_SIZE = (64, 32)  # width, height (the fixed toy graph is 32×64, H×W)
_LIES = {
    "tau_us": ["0", "-5000", "1", "7000", "10000000000", "abc", "5ms", "nan"],
    "bins_per_window": ["0", "1", "2", "1000", "-1", "x", "5.5"],
    "state_shapes": ["", "1,1,H,W", "1,1,H,W|1,1,1,1", "1,2,H,W|1,1,1,1|1,1,H/8,W/8",
                     "1,1,H/0,W|1,1,1,1|1,1,H/8,W/8", "a,b|c|d", "1,1,H,W|1,1,1,1|1,1,H/7,W/8"],
    "state_names": ["", "acc", "acc|cnt|cnt", "cnt|acc|coarse", "acc|cnt|nope", "a|b|c|d"],
    "height": ["0", "-32", "31", "64", "100000", "H"],
    "width": ["0", "63", "32", "abc"],
    "normalization": ["", "none", "bin2"],
    "precision": ["int8", "fp64", ""],
}


def make_model_seeds(folder: Path, real: bool) -> list[Path]:
    from evaedge.events.bindump import write_bindump
    from fixtures.toy_onnx import save_toy_model

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    write_bindump(folder / EVENTS_NAME, random_events(3000, _SIZE, seed=5, duration_us=60_000))
    seeds = [save_toy_model(folder / "toy-32x64.onnx", 32, 64),
             save_toy_model(folder / "toy-dynamic.onnx")]
    edge = Path(__file__).resolve().parents[2] / "evaedge" / "assets" / "edge.onnx"
    if real and edge.is_file():
        seeds.append(folder / "edge.onnx")
        seeds[-1].write_bytes(edge.read_bytes())
    return seeds


def mutate_model(seed: Path, out: Path, rng: np.random.Generator) -> str:
    events = out.parent / EVENTS_NAME  # the recording the case runs on lies beside it
    if not events.exists():
        events.write_bytes((seed.parent / EVENTS_NAME).read_bytes())
    level = str(rng.choice(["bytes", "graph", "metadata"], p=[0.35, 0.25, 0.4]))
    if level == "bytes":
        return byte_edit(seed, out, rng)
    import onnx

    model = onnx.load(str(seed))
    done = _graph_edit(model, rng) if level == "graph" else _metadata_edit(model, rng)
    out.write_bytes(model.SerializeToString())
    return done


def _pick(rng, options):
    return options[int(rng.integers(0, len(options)))]


def _metadata_edit(model, rng: np.random.Generator) -> str:
    props = {p.key: p for p in model.metadata_props}
    key = _pick(rng, list(_LIES))
    if key in ("state_shapes", "state_names") and key in props and rng.random() < 0.3:
        parts = props[key].value.split("|")  # a plausible lie: the real entries, reordered
        value = "|".join(parts[::-1])
    else:
        value = _pick(rng, _LIES[key])
    if key in props and rng.random() < 0.15:
        model.metadata_props.remove(props[key])
        return f"metadata {key} dropped"
    if key in props:
        props[key].value = value
    else:
        model.metadata_props.add(key=key, value=value)
    return f"metadata {key}={value!r}"


def _graph_edit(model, rng: np.random.Generator) -> str:
    g = model.graph
    what = _pick(rng, ["drop nodes", "drop output", "drop input", "drop initializer", "rename",
                       "reshape", "retype", "opset", "ir"])
    if what == "drop nodes" and len(g.node):
        k = int(rng.integers(1, len(g.node) + 1))
        del g.node[len(g.node) - k:]
        return f"graph: last {k} nodes dropped"
    for field, name in (("output", "drop output"), ("input", "drop input"),
                        ("initializer", "drop initializer")):
        items = getattr(g, field)
        if what == name and len(items):
            i = int(rng.integers(0, len(items)))
            dropped = items[i].name
            del items[i]
            return f"graph: {field} {dropped} dropped"
    values = list(g.input) + list(g.output)
    v = _pick(rng, values)
    if what == "rename":
        old, v.name = v.name, _pick(rng, ["x", "", v.name + "_", "bin" if v.name != "bin" else "reset"])
        return f"graph: {old} renamed {v.name!r}"
    if what == "reshape":
        dims = v.type.tensor_type.shape.dim
        if len(dims):
            d = dims[int(rng.integers(0, len(dims)))]
            size = _pick(rng, [0, 2, 3, 33, -1])
            d.dim_value = size
            return f"graph: {v.name} dim -> {size}"
    if what == "retype":
        v.type.tensor_type.elem_type = _pick(rng, [7, 11, 10, 9])  # int64, double, float16, bool
        return f"graph: {v.name} elem type {v.type.tensor_type.elem_type}"
    if what == "opset":
        model.opset_import[0].version = _pick(rng, [1, 99, 0])
        return f"opset {model.opset_import[0].version}"
    model.ir_version = _pick(rng, [1, 99, 0])
    return f"ir_version {model.ir_version}"


def check_model(path: str, cli: bool) -> Outcome:
    events = str(Path(path).parent / EVENTS_NAME)
    # in the run's folder: what a killed case leaves goes with it
    with tempfile.TemporaryDirectory(dir=Path(path).parent) as work:
        out = Path(work) / "out.h5"
        steps = [(["inspect", path], None),
                 (["run", "--model", path, events, "-o", str(out)], out)]
        if cli:
            steps.append((["profile", path, "--steps", "2", "--height", "32", "--width", "64"], None))
        results = []
        for args, output in steps:
            outcome = judge(invoke(args), [path, events])
            if outcome.kind == "ok" and output is not None:
                bad = _flows_garbage(output)
                outcome = Outcome("broken", bad) if bad else outcome
            elif outcome.kind == "error" and (out.exists() or leftovers(Path(work))):
                outcome = Outcome("cli", f"a failed run left {sorted(p.name for p in Path(work).iterdir())}")
            if outcome.kind not in ("ok", "error"):
                return Outcome(outcome.kind, f"{args[0]}: {outcome.detail}")
            results.append(outcome)
    errors = [r for r in results if r.kind == "error"]
    return errors[0] if errors else Outcome("ok")


def _flows_garbage(path: Path) -> str | None:
    """What is wrong with the flows of a run that exited 0 (None: nothing)."""
    from evaedge.io.flowio import read_flow_file

    flows = read_flow_file(path)
    n = len(flows.t_us)
    if flows.flow.shape != (n, 2, _SIZE[1], _SIZE[0]):
        return f"flow shape {flows.flow.shape} for {n} frames of a {_SIZE[0]}x{_SIZE[1]} recording"
    if n == 0:
        return "no frames from a 60 ms recording"
    t, start = np.asarray(flows.t_us), np.asarray(flows.window_start_us)
    if np.any(t[1:] <= t[:-1]) or np.any(start > t):
        return "frame times not increasing, or a window starting after its frame"
    tau, bins = int(flows.attrs["tau_us"]), int(flows.attrs["bins_per_window"])
    if np.any((t - start) % tau) or np.any(t - start > (bins - 1) * tau):
        return f"frames off the τ = {tau} µs grid of their windows, or beyond {bins} bins"
    return None


def preload_models() -> None:
    import onnx  # noqa: F401
    import onnxruntime  # noqa: F401
    import typer.testing  # noqa: F401

    import evaedge.cli  # noqa: F401
    import evaedge.io.flowio  # noqa: F401


register(Kind("onnx", make_model_seeds, mutate_model, check_model, preload_models))
