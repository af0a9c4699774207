"""How onnxruntime's idle worker threads wait between parallel nodes: the spin modes shared by
the Python session and the C runtime."""

from __future__ import annotations

# How onnxruntime's idle worker threads wait: "off" sleeps (woken for each parallel node),
# "always" busy-waits, also for a while after a step (the next step finds them awake, at a busy
# core's cost), "step" only while a step runs (force_spinning_stop). The index is the C runtime's
# allow_spinning.
SPIN_MODES = ("off", "always", "step")


def spin_mode(spin: bool | str | None) -> str:
    """False/None -> "off", True -> "always", or one of SPIN_MODES as given."""
    if spin is None or spin is False:
        return "off"
    if spin is True:
        return "always"
    if spin in SPIN_MODES:
        return spin
    raise ValueError(f"spin must be a bool or one of {', '.join(SPIN_MODES)}, got {spin!r}")
