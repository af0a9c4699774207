"""The machine line every benchmark prints beside its speed figures: CPU model, SIMD flags, load."""

from __future__ import annotations

import os
import platform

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
