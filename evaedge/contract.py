"""The ONNX step contract shared by the exporter, the Python runtime and the C runtime.

Inputs: `bin` float32 [1,1,H,W], `reset` float32 [1], `<state>_in` per state tensor.
Outputs: `flow` float32 [1,2,H,W], `<state>_out` per state tensor (same shape as its input).
Everything a runtime needs to build the zero state and check inputs is in `metadata_props`.

Metadata encoding (all values are strings):
- `height`, `width`: integers, or "dynamic" for a graph with symbolic H and W (any multiple of
  `size_multiple`, default 32).
- `state_names`: comma-separated; `state_shapes`: one shape per state, separated by ";", each a
  comma-separated list of dims; a dim is an integer or "H/k" / "W/k" (k an integer dividing the size).
- `macs_per_step`: conv multiply-accumulates per step at `macs_resolution` ("HxW"); MACs scale with
  H·W for this fully convolutional network.
"""

from __future__ import annotations

import re
from dataclasses import asdict, dataclass, field

from evaedge.errors import ContractError
from evaedge.units import MAX_TAU_US, MIN_TAU_US

CONTRACT_VERSION = "1"
CONTRACT_KEY = "evaedge.contract"

INPUT_BIN = "bin"
INPUT_RESET = "reset"
OUTPUT_FLOW = "flow"
STATE_IN_SUFFIX = "_in"
STATE_OUT_SUFFIX = "_out"
DYNAMIC = "dynamic"
DEFAULT_SIZE_MULTIPLE = 32

METADATA_KEYS = (
    CONTRACT_KEY, "height", "width", "tau_us", "bins_per_window", "normalization", "state_names",
    "state_shapes", "precision", "macs_per_step", "params", "preset", "checkpoint_sha256",
    "evaedge_version",
)
NORMALIZATIONS = ("none", "bin", "window")
PRECISIONS = ("fp32", "fp16", "int8")

_DIM = re.compile(r"^(?:(\d+)|([HW])(?:/(\d+))?)$")


def state_input_name(state: str) -> str:
    return state + STATE_IN_SUFFIX


def state_output_name(state: str) -> str:
    return state + STATE_OUT_SUFFIX


def padded_size(size: int, multiple: int = DEFAULT_SIZE_MULTIPLE) -> int:
    """`size` rounded up to a multiple: the zero-padded input a dynamic model is run at."""
    return -(-size // multiple) * multiple


def resolve_dim(dim: str, height: int, width: int) -> int:
    """'H/8' at height 240 -> 30; '64' -> 64. Raises ContractError if the size does not divide."""
    match = _DIM.match(dim.strip())
    if not match:
        raise ContractError(f"bad state dimension {dim!r} in the model metadata")
    if match.group(1):
        return int(match.group(1))
    size = height if match.group(2) == "H" else width
    divisor = int(match.group(3) or 1)
    if divisor < 1:
        raise ContractError(f"bad state dimension {dim!r} in the model metadata (divides by 0)")
    if size % divisor:
        raise ContractError(f"size {size} is not divisible by {divisor} (state dim {dim})")
    return size // divisor


def format_shape(dims) -> str:
    return ",".join(str(d) for d in dims)


@dataclass(frozen=True)
class Contract:
    """The step contract as read from (or written to) an ONNX file's metadata_props."""

    height: int | None  # None: dynamic
    width: int | None
    tau_us: int
    bins_per_window: int
    normalization: str
    state_names: tuple[str, ...]
    state_shapes: tuple[str, ...]  # symbolic, e.g. "1,64,H/8,W/8" or "1,64,30,40"
    precision: str = "fp32"
    macs_per_step: int = 0
    macs_resolution: str = ""
    params: int = 0
    preset: str = ""
    checkpoint_sha256: str = ""
    evaedge_version: str = ""
    size_multiple: int = DEFAULT_SIZE_MULTIPLE
    contract_version: str = CONTRACT_VERSION
    extra: dict = field(default_factory=dict, compare=False)

    @property
    def dynamic(self) -> bool:
        return self.height is None

    def resolve_size(self, height: int, width: int) -> tuple[int, int]:
        """The model's input size for a sensor of height × width (padded up for dynamic models)."""
        if not self.dynamic:
            return self.height, self.width
        return padded_size(height, self.size_multiple), padded_size(width, self.size_multiple)

    def state_shape(self, name: str, height: int | None = None, width: int | None = None):
        """Concrete shape of state `name` at the given (or the fixed) input size."""
        height = self.height if height is None else height
        width = self.width if width is None else width
        if height is None or width is None:
            raise ContractError("a dynamic model needs a height and width to size its state")
        text = self.state_shapes[self.state_names.index(name)]
        return tuple(resolve_dim(d, height, width) for d in text.split(","))

    def macs_at(self, height: int, width: int) -> int:
        """MACs per step at another resolution, scaled by area from `macs_resolution`."""
        if not self.macs_resolution:
            return self.macs_per_step
        ref_h, ref_w = (int(v) for v in self.macs_resolution.split("x"))
        return round(self.macs_per_step * (height * width) / (ref_h * ref_w))

    def to_metadata(self) -> dict[str, str]:
        values = asdict(self)
        values.pop("extra")
        meta = {CONTRACT_KEY: values.pop("contract_version")}
        for key in ("height", "width"):
            meta[key] = DYNAMIC if values[key] is None else str(values[key])
            values.pop(key)
        meta["state_names"] = ",".join(values.pop("state_names"))
        meta["state_shapes"] = ";".join(values.pop("state_shapes"))
        meta.update({k: str(v) for k, v in values.items()})
        meta.update({k: str(v) for k, v in self.extra.items()})
        return meta

    @classmethod
    def from_metadata(cls, meta: dict[str, str], source: str = "model") -> "Contract":
        """Parse and validate; raises ContractError naming `source` when something is missing."""
        if CONTRACT_KEY not in meta:
            raise ContractError(f"{source}: not an evaedge step graph (no '{CONTRACT_KEY}' metadata)")
        if meta[CONTRACT_KEY] != CONTRACT_VERSION:
            raise ContractError(
                f"{source}: contract version {meta[CONTRACT_KEY]} (this evaedge reads {CONTRACT_VERSION})")
        missing = [k for k in METADATA_KEYS if k not in meta]
        if missing:
            raise ContractError(f"{source}: metadata is missing {', '.join(missing)}")
        with_nul = [k for k, v in meta.items() if "\0" in k or "\0" in str(v)]
        if with_nul:  # no text holds one; HDF5 attributes (the flows file's copy) cannot
            raise ContractError(f"{source}: metadata {with_nul[0]!r} holds a NUL character "
                                f"(corrupt model?)")
        try:
            contract = cls._parse(meta)
        except ValueError as exc:
            raise ContractError(f"{source}: bad contract metadata ({exc})") from None
        contract._validate(source)
        return contract

    @classmethod
    def _parse(cls, meta: dict[str, str]) -> "Contract":
        size = {k: None if meta[k] == DYNAMIC else int(meta[k]) for k in ("height", "width")}
        known = set(METADATA_KEYS) | {"macs_resolution", "size_multiple"}
        return cls(
            height=size["height"], width=size["width"], tau_us=int(meta["tau_us"]),
            bins_per_window=int(meta["bins_per_window"]), normalization=meta["normalization"],
            state_names=tuple(n for n in meta["state_names"].split(",") if n),
            state_shapes=tuple(s for s in meta["state_shapes"].split(";") if s),
            precision=meta["precision"], macs_per_step=int(meta["macs_per_step"]),
            macs_resolution=meta.get("macs_resolution", ""), params=int(meta["params"]),
            preset=meta["preset"], checkpoint_sha256=meta["checkpoint_sha256"],
            evaedge_version=meta["evaedge_version"],
            size_multiple=int(meta.get("size_multiple", DEFAULT_SIZE_MULTIPLE)),
            contract_version=meta[CONTRACT_KEY],
            extra={k: v for k, v in meta.items() if k not in known},
        )

    def _validate(self, source: str) -> None:
        if (self.height is None) != (self.width is None):
            raise ContractError(f"{source}: height and width must both be fixed or both dynamic")
        if len(self.state_names) != len(self.state_shapes):
            raise ContractError(f"{source}: {len(self.state_names)} state names but "
                                f"{len(self.state_shapes)} state shapes")
        if self.normalization not in NORMALIZATIONS:
            raise ContractError(f"{source}: unknown normalization {self.normalization!r}")
        if not MIN_TAU_US <= self.tau_us <= MAX_TAU_US or self.bins_per_window < 2:
            raise ContractError(f"{source}: needs {MIN_TAU_US} <= tau_us <= {MAX_TAU_US} and "
                                f"bins_per_window >= 2 "
                                f"(got {self.tau_us}, {self.bins_per_window})")
        if not 1 <= self.size_multiple <= 1024:
            raise ContractError(f"{source}: size_multiple {self.size_multiple} is not in 1..1024")
        if not self.dynamic and not (0 < self.height <= 8192 and 0 < self.width <= 8192):
            raise ContractError(f"{source}: input size {self.height}x{self.width} is not in 1..8192")
        for name, shape in zip(self.state_names, self.state_shapes):
            self._validate_state(source, name, shape)

    def _validate_state(self, source: str, name: str, shape: str) -> None:
        """Every dim parses; a dynamic model's H/k needs k to divide size_multiple (so that every
        padded size works); errors name the model file."""
        for dim in shape.split(","):
            match = _DIM.match(dim.strip())
            divisor = int(match.group(3) or 1) if match and match.group(2) else 1
            if not match or divisor < 1 or (match.group(1) and int(match.group(1)) < 1):
                raise ContractError(f"{source}: bad dimension {dim!r} in the shape of state '{name}'")
            if self.dynamic and self.size_multiple % divisor:
                raise ContractError(f"{source}: state '{name}' dim {dim} does not divide the size "
                                    f"multiple {self.size_multiple}")
        try:
            self.state_shape(name, self.height or self.size_multiple, self.width or self.size_multiple)
        except ContractError as exc:
            raise ContractError(f"{source}: {exc}") from None
