"""Widen a trained model's SMR levels (hidden and head widths) without changing what it computes.

Why: a fine-tuning run can then add capacity to a model that has stopped improving, instead of
training the wider one from scratch (hours on a CPU). The old weights go into the leading
channels; every weight from a new channel into an old one is zero, so the old channels, the flow
and every output are exactly the old model's (tests/test_widen.py); the new channels' own weights
keep their fresh initialisation, so they carry signal and the zero weights get gradients.
"""

from __future__ import annotations

import numpy as np
import torch

from evaedge.errors import EvaedgeError
from evaedge.models.config import STRIDES, ModelConfig
from evaedge.models.evaflow import EvaFlow

WIDENABLE = ("hidden", "head")


def widen(old: EvaFlow, config: ModelConfig) -> EvaFlow:
    """A model of `config` (old.config with wider `hidden`/`head` widths) with old's flows."""
    _check_widening(old.config, config)
    new = EvaFlow(config)
    weights = {k: v.clone() for k, v in new.state_dict().items()}
    old_weights = old.state_dict()
    for key, value in old_weights.items():
        if not key.startswith("levels."):
            weights[key] = value.clone()
    for i in range(len(config.levels)):
        _widen_gru(weights, old_weights, f"levels.{i}.gru", _gru_inputs(old, i), _gru_inputs(new, i),
                   old.config.hidden[i], config.hidden[i])
        _widen_head(weights, old_weights, f"levels.{i}.head", old.config.hidden[i], config.hidden[i],
                    old.config.head[i], config.head[i])
    new.load_state_dict(weights, strict=True)
    new.meta = dict(old.meta)
    return new


def can_widen(old: ModelConfig, new: ModelConfig) -> bool:
    """Whether `widen` turns a model of `old` into one of `new`."""
    try:
        _check_widening(old, new)
    except EvaedgeError:
        return False
    return True


def _check_widening(old: ModelConfig, new: ModelConfig) -> None:
    def fixed(config: ModelConfig) -> dict:
        return {k: v for k, v in config.to_dict().items() if k not in WIDENABLE and k != "name"}

    if fixed(old) != fixed(new):
        raise EvaedgeError("widen: only the SMR levels' hidden and head widths may change")
    for name in WIDENABLE:
        if any(b < a for a, b in zip(getattr(old, name), getattr(new, name))):
            raise EvaedgeError(f"widen: {name} {getattr(new, name)} is narrower than {getattr(old, name)}")
    if new.upsample == "convex" and new.hidden[-1] != old.hidden[-1]:
        raise EvaedgeError("widen: the finest level feeds the convex upsampler; keep its hidden width")


def _gru_inputs(model: EvaFlow, i: int) -> list[tuple[str, int]]:
    """Level i's ConvGRU input channels in order, as (segment, width): the hidden state, the
    level's own parts (warped and reference features, flow, correlation), the coarser hidden
    state, the fine cue, the zero pad."""
    cfg, gru = model.config, model.levels[i].gru
    feat = cfg.enc_channels[STRIDES.index(cfg.levels[i])]
    corr = (2 * cfg.corr_radius + 1) ** 2 if cfg.corr_radius else 0
    coarser = cfg.hidden[i - 1] if i else 0
    total = gru.convq[0].in_channels if isinstance(gru.convq, torch.nn.Sequential) else gru.convq.in_channels
    extra = total - gru.pad - cfg.hidden[i] - (2 * feat + 2 + corr) - coarser
    return [("h", cfg.hidden[i]), ("own", 2 * feat + 2 + corr), ("coarser", coarser), ("extra", extra),
            ("pad", gru.pad)]


def _channel_map(old: list[tuple[str, int]], new: list[tuple[str, int]]):
    """(old indices, their new indices) for every old channel but the pad; the new indices of
    channels that the old model did not have."""
    src, dst, fresh, o0, n0 = [], [], [], 0, 0
    for (name, w_old), (_, w_new) in zip(old, new):
        if name != "pad":
            src += range(o0, o0 + w_old)
            dst += range(n0, n0 + w_old)
            fresh += range(n0 + w_old, n0 + w_new)
        else:
            fresh += range(n0, n0 + w_new)  # zero inputs: their weights matter for nothing
        o0, n0 = o0 + w_old, n0 + w_new
    return np.array(src), np.array(dst), np.array(fresh, dtype=np.int64)


def _copy_conv(weights, old_weights, key: str, out_src, out_dst, in_src, in_dst, in_fresh) -> None:
    """Conv `key` (a dense conv, or a separable one: key.0 depthwise, key.1 pointwise): old weights
    at the mapped channels, zero from the fresh input channels to the old output channels."""
    if f"{key}.0.weight" in old_weights:  # separable: the depthwise conv goes channel by channel
        weights[f"{key}.0.weight"][in_dst] = old_weights[f"{key}.0.weight"][in_src]
        key = f"{key}.1"
    w, old_w = weights[f"{key}.weight"], old_weights[f"{key}.weight"]
    w[np.ix_(out_dst, in_dst)] = old_w[np.ix_(out_src, in_src)]
    w[np.ix_(out_dst, in_fresh)] = 0.0
    if f"{key}.bias" in old_weights:
        weights[f"{key}.bias"][out_dst] = old_weights[f"{key}.bias"][out_src]


def _widen_gru(weights, old_weights, key: str, old_inputs, new_inputs, h_old: int, h_new: int) -> None:
    in_src, in_dst, in_fresh = _channel_map(old_inputs, new_inputs)
    own = np.arange(h_old)
    # convzr's outputs are [z | r], each h wide
    _copy_conv(weights, old_weights, f"{key}.convzr", np.concatenate([own, h_old + own]),
               np.concatenate([own, h_new + own]), in_src, in_dst, in_fresh)
    _copy_conv(weights, old_weights, f"{key}.convq", own, own, in_src, in_dst, in_fresh)


def _widen_head(weights, old_weights, key: str, h_old: int, h_new: int, mid_old: int, mid_new: int) -> None:
    h, mid = np.arange(h_old), np.arange(mid_old)
    _copy_conv(weights, old_weights, f"{key}.conv1", mid, mid, h, h, np.arange(h_old, h_new))
    _copy_conv(weights, old_weights, f"{key}.conv2", np.arange(2), np.arange(2), mid, mid,
               np.arange(mid_old, mid_new))
