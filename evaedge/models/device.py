"""Where training runs and in what precision: `--device auto|cpu|cuda[:N]`, `--precision
fp32|bf16|fp16` (autocast; fp16 with a GradScaler), and the process group under torchrun (nccl on
GPUs, gloo on CPU, one GPU per local rank)."""

from __future__ import annotations

import contextlib
import os
import re

import torch

from evaedge.errors import EvaedgeError

PRECISIONS = {"fp32": None, "bf16": torch.bfloat16, "fp16": torch.float16}


def resolve_device(spec: str = "auto") -> torch.device:
    """auto: the GPU of this local rank if torch sees one, else the CPU; cuda without a GPU is an
    error (one line), not a silent fall-back."""
    if spec == "auto":
        spec = "cuda" if torch.cuda.is_available() else "cpu"
    if spec == "cpu":
        return torch.device("cpu")
    match = re.fullmatch(r"cuda(?::(\d+))?", spec)
    if match is None:
        raise EvaedgeError(f"--device {spec}: use auto, cpu, cuda or cuda:N")
    if not torch.cuda.is_available():
        raise EvaedgeError(f"--device {spec}: no CUDA GPU is visible to torch {torch.__version__} "
                           "(use --device cpu or auto)")
    index = int(match.group(1)) if match.group(1) else int(os.environ.get("LOCAL_RANK", "0"))
    if index >= torch.cuda.device_count():
        raise EvaedgeError(f"--device {spec}: GPU {index} asked for, torch sees "
                           f"{torch.cuda.device_count()}")
    torch.cuda.set_device(index)
    return torch.device("cuda", index)


def check_precision(precision: str, device: torch.device) -> None:
    if precision not in PRECISIONS:
        raise EvaedgeError(f"--precision {precision}: use one of {', '.join(PRECISIONS)}")
    if precision == "bf16" and device.type == "cuda" and not torch.cuda.is_bf16_supported():
        raise EvaedgeError(f"--precision bf16: {torch.cuda.get_device_name(device)} has no bfloat16")


def autocast(precision: str, device: torch.device):
    """The forward pass's autocast context (a no-op in fp32)."""
    dtype = PRECISIONS[precision]
    if dtype is None:
        return contextlib.nullcontext()
    return torch.autocast(device_type=device.type, dtype=dtype)


def grad_scaler(precision: str, device: torch.device) -> torch.amp.GradScaler:
    """Loss scaling for fp16 (a pass-through otherwise): small fp16 gradients would underflow."""
    return torch.amp.GradScaler(device.type, enabled=precision == "fp16")


def init_distributed(device: torch.device) -> tuple[int, int]:
    """Join the torchrun process group if launched by torchrun; (rank, world)."""
    if int(os.environ.get("WORLD_SIZE", "1")) <= 1:
        return 0, 1
    if not torch.distributed.is_initialized():
        backend = "nccl" if device.type == "cuda" else "gloo"
        torch.distributed.init_process_group(backend, device_id=device if device.type == "cuda" else None)
    return dist_info()


def dist_info() -> tuple[int, int]:
    if torch.distributed.is_available() and torch.distributed.is_initialized():
        return torch.distributed.get_rank(), torch.distributed.get_world_size()
    return 0, 1


def to_cpu(state):
    """A state dict (nested: optimizer, scaler) with every tensor moved to the CPU: checkpoints
    load anywhere."""
    if isinstance(state, torch.Tensor):
        return state.detach().cpu()
    if isinstance(state, dict):
        return {k: to_cpu(v) for k, v in state.items()}
    if isinstance(state, (list, tuple)):
        return type(state)(to_cpu(v) for v in state)
    return state
