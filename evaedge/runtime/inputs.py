"""The steps a bin takes from the UVG builder to the model, and the flow's way back to the sensor.

- Rectification (a DSEC `Rectifier`, the distorted→rectified map): bins are built unnormalised at
  the distorted pixel, resampled into the rectified frame and only then normalised, as the
  official loader does.
- Padding: a model input larger than the sensor (a dynamic model's multiple of 32, or a fixed
  model larger than the sensor) gets the bin zero-padded at the bottom and right; the flow is
  cropped back to the sensor.
"""

from __future__ import annotations

from time import perf_counter

import numpy as np

from evaedge.errors import EvaedgeError
from evaedge.uvg import normalize_bin
from evaedge.runtime.timing import timer_or_null
from evaedge.runtime.window import StepModel


class RectifyBins:
    """A raw distorted-frame bin -> the rectified frame, normalised as the model expects; the
    time goes to `timer` as "rectify"."""

    def __init__(self, rectifier, sensor_size: tuple[int, int], normalization: str, timer=None):
        if (rectifier.height, rectifier.width) != sensor_size:
            raise EvaedgeError(f"{rectifier.path}: rectify map is {rectifier.width}x"
                               f"{rectifier.height} but the events are {sensor_size[1]}x{sensor_size[0]}")
        self.rectifier, self.normalization = rectifier, normalization
        self.timer = timer_or_null(timer)
        rectifier.prepare_bins()

    def __call__(self, b: np.ndarray) -> np.ndarray:
        t = perf_counter()
        b = self.rectifier.rectify_bin(b)
        if self.normalization == "bin":
            b = normalize_bin(b)
        self.timer.add("rectify", perf_counter() - t)
        return b


class PadToModel:
    """Bins of `sensor_size` (H, W) zero-padded to `model_size`; flows cropped back."""

    def __init__(self, sensor_size: tuple[int, int], model_size: tuple[int, int]):
        self.sensor_size, self.model_size = sensor_size, model_size
        self.padded = model_size != sensor_size
        self._buffer = np.zeros(model_size, np.float32) if self.padded else None

    def __call__(self, b: np.ndarray) -> np.ndarray:
        if self._buffer is None:
            return b
        h, w = self.sensor_size
        self._buffer[:h, :w] = b  # the padding stays zero, as an empty bin's
        return self._buffer

    def crop(self, flow: np.ndarray) -> np.ndarray:
        h, w = self.sensor_size
        return flow[:, :h, :w] if self.padded else flow


class InputSteps:
    """A sensor of height × width in front of `model`: rectified (with a `rectifier`), then padded
    to the model's input size. `builder_normalization` is what the UVG builder applies itself."""

    def __init__(self, model: StepModel, height: int, width: int, rectifier=None, timer=None):
        normalization = model.contract.normalization
        rectify = [] if rectifier is None else [RectifyBins(rectifier, (height, width), normalization, timer)]
        self.padding = PadToModel((height, width), model_size(model, height, width))
        self.model_size, self.padded = self.padding.model_size, self.padding.padded
        self.steps = [*rectify, self.padding]
        # a rectified bin is normalised after its resampling: the builder leaves it raw
        self.builder_normalization = "none" if rectify else normalization

    def bin(self, b: np.ndarray) -> np.ndarray:
        """A bin from the builder -> the model's input."""
        for step in self.steps:
            b = step(b)
        return b

    def flow(self, flow: np.ndarray) -> np.ndarray:
        """The model's flow -> the sensor's."""
        return self.padding.crop(flow)


def model_size(model: StepModel, height: int, width: int) -> tuple[int, int]:
    """Model input size for this sensor; a fixed model larger than the sensor is zero-padded."""
    c = model.contract
    if c.dynamic:
        return c.resolve_size(height, width)
    if height > c.height or width > c.width:
        raise EvaedgeError(
            f"{model.path}: fixed-size model is {c.height}x{c.width} (HxW) but the events are "
            f"{height}x{width}: crop or downscale the recording (evaedge convert IN OUT.h5 --crop ... "
            f"/ --downscale K) or export a model with --dynamic")
    return c.height, c.width

