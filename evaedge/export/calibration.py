"""Real UVG bins for int8 calibration and evaluation: from a user's recording or a synth one."""

from __future__ import annotations

import numpy as np

from evaedge.contract import Contract
from evaedge.errors import EvaedgeError
from evaedge.events import open_events
from evaedge.synth.recording import generate
from evaedge.uvg import unified_voxel_grid

SYNTH_SEED = 7  # fixed: the same calibration data for every export of a model
STILL_SEED = 8  # the still-camera calibration recording (seeds 1000+ are kept for evaluation)


def recording_bins(path, contract: Contract, count: int, height: int, width: int) -> np.ndarray:
    """The first `count` bins of the recording at `path`, zero-padded or cropped to height × width."""
    tau = contract.tau_us
    with open_events(path) as source:
        t0 = source.t_start_us
        events = source.read(t0 - tau, t0 + count * tau)
    return _bins(events, t0, contract, count, height, width, str(path))


def synth_bins(contract: Contract, count: int, height: int, width: int) -> np.ndarray:
    """`count` bins of a synth recording (mixed motions, fixed seed) at height × width."""
    n = contract.bins_per_window
    windows = -(-(count - 1) // (n - 1))
    rec = generate(seconds=windows * (n - 1) * contract.tau_us / 1e6, height=height, width=width,
                   seed=SYNTH_SEED, motion="mixed", tau_us=contract.tau_us, bins=n, gt="none")
    return _bins(rec.events, rec.config.t0_us, contract, count, height, width, "synth")


def still_bins(contract: Contract, count: int, height: int, width: int) -> np.ndarray:
    """`count` bins of a still-camera synth recording (objects moving over a still background, whose
    pixels see noise events only): int8 ranges must cover what a still scene feeds the network."""
    n = contract.bins_per_window
    windows = -(-(count - 1) // (n - 1))
    rec = generate(seconds=windows * (n - 1) * contract.tau_us / 1e6, height=height, width=width,
                   seed=STILL_SEED, motion="objects", tau_us=contract.tau_us, bins=n, gt="none")
    return _bins(rec.events, rec.config.t0_us, contract, count, height, width, "synth")


def _bins(events, t0_us: int, contract: Contract, count: int, height: int, width: int,
          source: str) -> np.ndarray:
    if len(events.t_us) == 0:
        raise EvaedgeError(f"{source}: no events to calibrate on")
    bins = unified_voxel_grid(events.x, events.y, events.t_us, events.p, t0_us=t0_us,
                              tau_us=contract.tau_us, bins=count, height=events.height,
                              width=events.width, normalize=contract.normalization)
    if not np.any(bins[-1]):
        raise EvaedgeError(f"{source}: too short to calibrate on: needs {count} bins of "
                           f"{contract.tau_us} us with events")
    return _fit(bins, height, width)


def _fit(bins: np.ndarray, height: int, width: int) -> np.ndarray:
    """Zero-pad (bottom/right, as the runtime does) or crop to height × width."""
    out = np.zeros((len(bins), height, width), np.float32)
    h, w = min(height, bins.shape[1]), min(width, bins.shape[2])
    out[:, :h, :w] = bins[:, :h, :w]
    return out
