"""Runtime: one onnxruntime session for an evaedge step graph, and its pure per-bin `step`.

Session options (measured by benchmarks/bench_runtime.py and benchmarks/bench_threads.py; the
thread and spin figures, with each run's CPU, are in docs/benchmarks.md): intra-op threads =
physical cores (no rule for fewer threads held on every CPU measured), sequential execution (the
parallel executor gains nothing on this chain-shaped graph), ORT_ENABLE_ALL (its NCHWc conv layout
beats EXTENDED), and no spinning between steps by default (`spin`): spinning was faster on an idle
machine but slower while other processes shared the cores, and it burns the cores between bins that
the UVG builder and the writer need.

A dynamic-size model is run by a session specialised to each input size it meets (onnxruntime's
free-dimension overrides fix H, W, H/8, ...): its shape arithmetic then folds to constants (fewer
nodes and a faster step: docs/benchmarks.md, "Graph forms of the `edge` step"), with the same
numbers (max difference 0.0 on the embedded models).
"""

from __future__ import annotations

import os

import numpy as np
import onnxruntime as ort

from evaedge.contract import (INPUT_BIN, INPUT_RESET, OUTPUT_FLOW, Contract, state_input_name,
                              state_output_name)
from evaedge.errors import ContractError, EvaedgeError
from evaedge.native.spin import SPIN_MODES, spin_mode  # noqa: F401 (re-exported)
from evaedge.runtime.stream import FlowStream

# what onnxruntime raises from InferenceSession.run (its classes derive from Exception only)
_ORT_ERRORS = tuple(getattr(ort.capi.onnxruntime_pybind11_state, name) for name in
                    ("Fail", "InvalidArgument", "RuntimeException", "NotImplemented", "EPFail",
                     "InvalidGraph"))

State = dict[str, np.ndarray]


def physical_cores() -> int:
    """Physical cores available to this process (hyper-threads do not help a conv graph)."""
    allowed = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else None
    cores, proc, phys = set(), None, "0"
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                key, _, value = line.partition(":")
                key, value = key.strip(), value.strip()
                if key == "processor":
                    proc = int(value)
                elif key == "physical id":
                    phys = value
                elif key == "core id" and (allowed is None or proc in allowed):
                    cores.add((phys, value))
    except OSError:
        pass
    return len(cores) or (len(allowed) if allowed else os.cpu_count() or 1)


def session_options(threads: int, spin: bool | str = False) -> ort.SessionOptions:
    mode = spin_mode(spin)
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = threads
    opts.inter_op_num_threads = 1
    opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    opts.add_session_config_entry("session.intra_op.allow_spinning", "0" if mode == "off" else "1")
    opts.add_session_config_entry("session.inter_op.allow_spinning", "0")
    opts.add_session_config_entry("session.force_spinning_stop", "1" if mode == "step" else "0")
    # fatal only: an error comes back as an exception, which the caller reports in one line;
    # onnxruntime's own log line on stderr would be a second one
    opts.log_severity_level = 4
    return opts


def _open_session(path: str, threads: int, spin: str,
                  dims: dict[str, int] | None = None) -> ort.InferenceSession:
    """A session on `path`; `dims` fixes the graph's named symbolic dimensions."""
    if not os.path.isfile(path):
        raise EvaedgeError(f"{path}: no such model file")
    opts = session_options(threads, spin)
    for name, value in (dims or {}).items():
        opts.add_free_dimension_override_by_name(name, value)
    try:
        return ort.InferenceSession(path, opts, providers=["CPUExecutionProvider"])
    except Exception as exc:  # onnxruntime's error classes derive from Exception only
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise EvaedgeError(f"{path}: not a loadable ONNX model ({first[:200]})") from None


class Runtime:
    """An evaedge step graph in onnxruntime; the contract comes from the model's metadata alone.

    `spin=True` (= "always") lets the worker threads busy-wait instead of sleeping between the
    step's parallel nodes and between steps: faster on an otherwise idle machine, about 2x slower
    while other work shares the cores, and a core stays busy between bins. `spin="step"` spins
    only while a step runs (fewer cores busy between bins, a step between the two: docs/edge.md).
    Off by default. `self.spin_mode` is the mode, `self.spin` whether it spins at all.

    `specialize=True` (the default) runs a dynamic-size model by one session per input size,
    its symbolic dimensions fixed (see the module's notes); `self.session` is the generic one."""

    def __init__(self, model_path: str | os.PathLike, threads: int | None = None,
                 spin: bool | str = False, specialize: bool = True):
        self.path = os.fspath(model_path)
        self.threads = int(threads) if threads else physical_cores()
        if self.threads < 1:
            raise ValueError("threads must be >= 1")
        self.spin_mode, self.specialize = spin_mode(spin), specialize
        self.spin = self.spin_mode != "off"
        self.session = _open_session(self.path, self.threads, self.spin_mode)
        try:
            meta = self.session.get_modelmeta().custom_metadata_map
            self.contract: Contract = Contract.from_metadata(meta, self.path)
            self.state_names = self.contract.state_names
            _check_graph(self.session, self.contract, self.path)
        except UnicodeDecodeError:  # onnxruntime decodes the file's strings as it hands them out
            raise ContractError(f"{self.path}: metadata or graph names are not valid UTF-8 "
                                f"(corrupt model?)") from None
        self._outputs = [OUTPUT_FLOW] + [state_output_name(s) for s in self.state_names]
        self._shapes: dict[tuple[int, int], dict[str, tuple]] = {}
        self._sized: dict[tuple[int, int], ort.InferenceSession] = {}

    def input_size(self, height: int | None = None, width: int | None = None) -> tuple[int, int]:
        """The model input size (H, W); a dynamic model needs a size that is a multiple of 32."""
        c = self.contract
        if not c.dynamic:
            if height is not None and (height, width) != (c.height, c.width):
                raise ValueError(f"{self.path}: fixed-size model is {c.height}x{c.width}, "
                                 f"not {height}x{width}")
            return c.height, c.width
        if height is None or width is None:
            raise ValueError(f"{self.path}: dynamic model: give height and width")
        if height % c.size_multiple or width % c.size_multiple or height <= 0 or width <= 0:
            raise ValueError(f"{self.path}: dynamic model needs H and W multiples of "
                             f"{c.size_multiple}, got {height}x{width} (pad the bin)")
        return height, width

    def state_shapes(self, height: int | None = None, width: int | None = None):
        size = self.input_size(height, width)
        if size not in self._shapes:
            self._shapes[size] = {s: self.contract.state_shape(s, *size) for s in self.state_names}
        return self._shapes[size]

    def initial_state(self, height: int | None = None, width: int | None = None) -> State:
        """The zero state (dict name -> float32 array) at the model's (or the given) input size."""
        return {s: np.zeros(shape, np.float32) for s, shape in self.state_shapes(height, width).items()}

    def step(self, bin: np.ndarray, state: State, reset: bool | float = False):
        """One bin: `bin` float32 [H,W], [1,H,W] or [1,1,H,W] -> (flow float32 [2,H,W], new state).

        Pure: `bin` and `state` are never modified; the returned state arrays are onnxruntime's
        outputs, meant to be passed straight back in (no copies)."""
        return self.step_feeds(self.feeds(bin, state, reset))

    def step_feeds(self, feeds: dict[str, np.ndarray]):
        """`step` on inputs already checked by `feeds` -> (flow float32 [2,H,W], new state)."""
        session = self.session_for(feeds[INPUT_BIN].shape[2:])
        try:
            outs = session.run(self._outputs, feeds)
        except _ORT_ERRORS as exc:  # a graph that loads but cannot run (a corrupt weight, an index)
            first = str(exc).strip().splitlines()[0][:300] if str(exc).strip() else type(exc).__name__
            raise EvaedgeError(f"{self.path}: the model fails while running a step ({first})") from None
        return outs[0][0], dict(zip(self.state_names, outs[1:]))

    def session_for(self, size: tuple[int, int]) -> ort.InferenceSession:
        """The session that runs bins of `size` (H, W): the generic one for a fixed-size model
        (or specialize=False), else one made for that size on first use (a fraction of a second)."""
        if not (self.contract.dynamic and self.specialize):
            return self.session
        size = tuple(size)
        if size not in self._sized:
            self._sized[size] = _open_session(self.path, self.threads, self.spin_mode,
                                              self._symbolic_dims(size))
        return self._sized[size]

    def _symbolic_dims(self, size: tuple[int, int]) -> dict[str, int]:
        """Each symbolic dimension name of the graph's inputs -> its value at input size `size`."""
        shapes = {INPUT_BIN: (1, 1, *size), INPUT_RESET: (1,)}
        shapes.update({state_input_name(s): shape for s, shape in self.state_shapes(*size).items()})
        dims = {}
        for arg in self.session.get_inputs():
            for dim, value in zip(arg.shape, shapes[arg.name]):
                if isinstance(dim, str) and dim:
                    dims[dim] = int(value)
        return dims

    def feeds(self, bin: np.ndarray, state: State, reset: bool | float = False) -> dict[str, np.ndarray]:
        """The checked onnxruntime inputs of one `step` (int8 calibration records them)."""
        b = self._check_bin(bin)
        shapes = self.state_shapes(b.shape[2], b.shape[3])
        feeds = {INPUT_BIN: b, INPUT_RESET: np.full(1, 1.0 if reset else 0.0, np.float32)}
        for name, shape in shapes.items():
            feeds[state_input_name(name)] = self._check_state(state, name, shape)
        return feeds

    def stream(self, t0_us: int | None = None, height: int | None = None, width: int | None = None,
               **options):
        """A FlowStream on this runtime (events in, flow frames out); see FlowStream."""
        return FlowStream(self, t0_us, height, width, **options)

    def _check_bin(self, bin) -> np.ndarray:
        if not isinstance(bin, np.ndarray) or bin.dtype != np.float32:
            raise ValueError(f"bin must be a float32 numpy array of shape [1,1,H,W], "
                             f"got {getattr(bin, 'dtype', type(bin).__name__)}")
        if bin.ndim < 2 or bin.ndim > 4 or any(d != 1 for d in bin.shape[:-2]):
            raise ValueError(f"bin must have shape [1,1,H,W] (or [H,W]), got {list(bin.shape)}")
        b = bin.reshape(1, 1, *bin.shape[-2:])
        c = self.contract
        if not c.dynamic and b.shape[2:] != (c.height, c.width):
            raise ValueError(f"bin must have shape [1,1,{c.height},{c.width}], got {list(bin.shape)}")
        self.input_size(*b.shape[2:])  # dynamic: multiple-of-32 check
        return np.ascontiguousarray(b)

    @staticmethod
    def _check_state(state: State, name: str, shape: tuple) -> np.ndarray:
        if name not in state:
            raise ValueError(f"state is missing '{name}' (expected float32 {list(shape)})")
        value = state[name]
        if not isinstance(value, np.ndarray) or value.dtype != np.float32 or value.shape != shape:
            got = (f"{value.dtype} {list(value.shape)}" if isinstance(value, np.ndarray)
                   else type(value).__name__)
            raise ValueError(f"state '{name}' must be float32 {list(shape)}, got {got}")
        return np.ascontiguousarray(value)

    def __repr__(self) -> str:
        c = self.contract
        size = "dynamic" if c.dynamic else f"{c.height}x{c.width}"
        return (f"Runtime({self.path!r}, {size}, tau={c.tau_us}us, N={c.bins_per_window}, "
                f"threads={self.threads}{f', spin={self.spin_mode}' if self.spin else ''})")


def _check_graph(session: ort.InferenceSession, contract: Contract, path: str) -> None:
    """The graph's I/O must be exactly what the metadata promises (names, float32, fixed dims)."""
    inputs = {i.name: i for i in session.get_inputs()}
    outputs = {o.name: o for o in session.get_outputs()}
    want_in = [INPUT_BIN, INPUT_RESET] + [state_input_name(s) for s in contract.state_names]
    want_out = [OUTPUT_FLOW] + [state_output_name(s) for s in contract.state_names]
    missing = [n for n in want_in if n not in inputs] + [n for n in want_out if n not in outputs]
    extra = [n for n in inputs if n not in want_in]
    if missing or extra:
        what = "; ".join(([f"missing {', '.join(missing)}"] if missing else [])
                         + ([f"unexpected inputs {', '.join(extra)}"] if extra else []))
        raise ContractError(f"{path}: graph I/O does not match its contract ({what})")
    for name in want_in + want_out:
        arg = inputs.get(name) or outputs[name]
        if arg.type != "tensor(float)":
            raise ContractError(f"{path}: '{name}' is {arg.type}, the contract says float32")
    if contract.dynamic:
        _check_dynamic_states(inputs, outputs, contract, path)
        return
    H, W = contract.height, contract.width
    expected = {INPUT_BIN: (1, 1, H, W), INPUT_RESET: (1,), OUTPUT_FLOW: (1, 2, H, W)}
    for s in contract.state_names:
        expected[state_input_name(s)] = expected[state_output_name(s)] = contract.state_shape(s)
    for name, shape in expected.items():
        dims = tuple((inputs.get(name) or outputs[name]).shape)
        if len(dims) != len(shape) or any(isinstance(d, int) and d != e for d, e in zip(dims, shape)):
            raise ContractError(f"{path}: '{name}' has shape {list(dims)} in the graph but "
                                f"{list(shape)} by its contract metadata")


def _check_dynamic_states(inputs, outputs, contract: Contract, path: str) -> None:
    """A dynamic model's states: the graph's rank and fixed dims must match the metadata's (the
    first step would otherwise fail inside onnxruntime)."""
    for s in contract.state_names:
        meta = contract.state_shapes[contract.state_names.index(s)].split(",")
        for name in (state_input_name(s), state_output_name(s)):
            dims = tuple((inputs.get(name) or outputs[name]).shape)
            fixed = [(d, m) for d, m in zip(dims, meta) if isinstance(d, int) and m.strip().isdigit()]
            if len(dims) != len(meta) or any(d != int(m) for d, m in fixed):
                raise ContractError(f"{path}: '{name}' has shape {list(dims)} in the graph but "
                                    f"[{', '.join(meta)}] by its contract metadata")
