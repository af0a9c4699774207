"""The machine line every benchmark prints beside its speed figures: CPU model, SIMD flags, load."""

from __future__ import annotations

import os
import platform
import sys

SIMD_FLAGS = ("avx2", "avx512f", "avx512bw", "avx512_vnni", "avx_vnni", "amx_tile", "amx_int8")


def cpu_line() -> str:
    model, flags = platform.processor() or "?", set()
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                key, _, value = line.partition(":")
                if key.strip() == "model name":
                    model = value.strip()
                elif key.strip() == "flags":
                    flags = set(value.split())
                    break
    except OSError:
        pass
    simd = [f for f in SIMD_FLAGS if f in flags]
    return (f"{model} ({', '.join(simd) or 'no avx2'}), {os.cpu_count()} logical CPUs, "
            f"load {os.getloadavg()[0]:.1f}")


def threads_from_argv(default: int = 2) -> str:
    """--threads N (or --threads=N) from the command line, before argparse runs."""
    argv = sys.argv[1:]
    for i, arg in enumerate(argv):
        if arg.startswith("--threads="):
            return arg.split("=", 1)[1]
        if arg == "--threads" and i + 1 < len(argv):
            return argv[i + 1]
    return str(default)


def pin_blas_threads(default: int = 2) -> None:
    """Give numpy's BLAS pool the --threads count (call before numpy loads), so that the matmul
    rate a step is compared with uses as many threads as the step."""
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = threads_from_argv(default)
