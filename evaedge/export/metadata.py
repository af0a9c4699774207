"""The contract an exported step graph carries in its metadata_props (evaedge.contract.Contract)."""

from __future__ import annotations

import hashlib
from pathlib import Path

import onnx

from evaedge import __version__
from evaedge.contract import Contract


def file_sha256(path: str | Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def state_shapes(model, height: int | None, width: int | None) -> tuple[str, ...]:
    """Symbolic shapes from state_spec() for a dynamic graph, concrete ones for a fixed graph."""
    if height is None:
        return tuple(shape.replace(" ", "") for _, shape in model.state_spec())
    return tuple(",".join(str(d) for d in s.shape)
                 for s in model.initial_state(1, height, width))


def model_meta(model) -> dict:
    """The checkpoint's meta, with the config's values for anything it leaves out."""
    cfg = getattr(model, "config", None)
    base = {} if cfg is None else {
        "preset": cfg.name, "bins": cfg.bins, "tau_us": cfg.tau_us,
        "normalization": cfg.normalization, "height": cfg.height, "width": cfg.width}
    return {**base, **(getattr(model, "meta", None) or {})}


def build_contract(model, *, height: int, width: int, dynamic: bool, precision: str,
                   macs_per_step: int, checkpoint_sha256: str = "", extra: dict | None = None
                   ) -> Contract:
    """Everything a runtime needs, from the model's meta and what the export measured."""
    meta = model_meta(model)
    fixed_h, fixed_w = (None, None) if dynamic else (height, width)
    return Contract(
        height=fixed_h, width=fixed_w, tau_us=int(meta["tau_us"]),
        bins_per_window=int(meta["bins"]), normalization=str(meta["normalization"]),
        state_names=tuple(name for name, _ in model.state_spec()),
        state_shapes=state_shapes(model, fixed_h, fixed_w), precision=precision,
        macs_per_step=int(macs_per_step), macs_resolution=f"{height}x{width}",
        params=sum(p.numel() for p in model.parameters()), preset=str(meta.get("preset", "")),
        checkpoint_sha256=checkpoint_sha256, evaedge_version=__version__, extra=dict(extra or {}))


def write_metadata(model: onnx.ModelProto, contract: Contract) -> None:
    """Replace metadata_props with the contract (simplifiers may drop or keep stale entries)."""
    del model.metadata_props[:]
    for key, value in contract.to_metadata().items():
        model.metadata_props.add(key=key, value=value)
    model.producer_name = "evaedge"
    model.producer_version = __version__
