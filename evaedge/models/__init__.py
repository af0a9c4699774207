"""PyTorch EVA-Flow (needs the `train` or `export` extra): config presets, network, checkpoints."""

from evaedge.models.checkpoint import load_checkpoint, save_checkpoint
from evaedge.models.config import PRESETS, ModelConfig, get_preset
from evaedge.models.evaflow import STATE_NAMES, EvaFlow
from evaedge.models.macs import count_macs, count_params

__all__ = ["PRESETS", "STATE_NAMES", "EvaFlow", "ModelConfig", "count_macs", "count_params",
           "get_preset", "load_checkpoint", "save_checkpoint"]
