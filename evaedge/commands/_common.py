"""Small helpers shared by the commands."""

from __future__ import annotations

import importlib
from typing import Annotated, Optional

import typer

from evaedge.contract import DEFAULT_SIZE_MULTIPLE
from evaedge.errors import install_hint
from evaedge.units import parse_duration

# --topic of the commands that read recordings (run, convert, adapt): a ROS 2 bag's EventPacket topic
TopicOption = Annotated[Optional[str], typer.Option(
    "--topic", help="ROS 2 bag: the event_camera_msgs/EventPacket topic (default: the only one).")]

# --size of the commands that read recordings: the sensor of a format that does not carry it
SizeOption = Annotated[Optional[str], typer.Option(
    "--size", metavar="WxH",
    help="Sensor size for a recording that does not carry it (ECD text, DAT without geometry, AEDAT 3.1 of an "
         "unknown source), e.g. 128x128; checked against the events' coordinates.")]

# --sensor of the commands that read recordings: the chip of an AEDAT 2.0 file without an AEChip line
SensorOption = Annotated[Optional[str], typer.Option(
    "--sensor", metavar="CHIP",
    help="AEDAT 2.0 whose header names no chip class: its address layout and size, one of dvs128, davis240, "
         "davis346, davis640.")]

# --spin of the commands that step a model (run, profile): Runtime(spin=True), i.e. spin="always"
SpinOption = Annotated[bool, typer.Option(
    "--spin", help="Let onnxruntime's worker threads busy-wait between steps: a faster, steadier step on a "
                   "machine that does nothing else, about 2x slower when other work shares the cores "
                   "(figures: docs/edge.md).")]


def duration_us(text: str) -> int:
    """typer parser for durations: "5ms" -> 5000."""
    try:
        return parse_duration(text)
    except ValueError as exc:
        raise typer.BadParameter(str(exc)) from None


def sensor_size(text: str | None) -> tuple[int, int] | None:
    """--size "128x128" -> (width, height) = (128, 128); None stays None."""
    if text is None:
        return None
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise typer.BadParameter(f"{text!r}: expected WxH, e.g. 346x260", param_hint="--size") from None
    if w <= 0 or h <= 0:
        raise typer.BadParameter(f"{text!r}: width and height must be positive", param_hint="--size")
    return w, h


def reader_options(topic: str | None = None, size: str | None = None,
                   sensor: str | None = None) -> dict:
    """open_events' keywords from --topic, --size and --sensor (only those given)."""
    options = {"topic": topic, "size": sensor_size(size), "sensor": sensor}
    return {k: v for k, v in options.items() if v is not None}


def open_recording(events: str, topic: str | None = None, size: str | None = None,
                   wait_us: int | None = None, sensor: str | None = None):
    """The source behind a command's EVENTS argument: a recording (open_events, with --topic,
    --size and --sensor) or a live dv:// stream (events.dvstream.DvStream, with --wait)."""
    # lazy: the readers (numpy) load when the command runs, not at every CLI start
    from evaedge.events import open_events
    from evaedge.events.dvstream import DvStream, is_stream_url

    if is_stream_url(events):
        given = [name for name, v in (("--topic", topic), ("--size", size), ("--sensor", sensor)) if v]
        if given:
            raise typer.BadParameter("a live stream declares its sensor and has no topics",
                                     param_hint=given[0])
        return DvStream(events, wait_s=(wait_us or 0) / 1e6)
    if wait_us is not None:
        raise typer.BadParameter("applies to a live dv:// stream", param_hint="--wait")
    return open_events(events, **reader_options(topic, size, sensor))


def pixels(text: str) -> float:
    """typer parser for a length in pixels: "5px" or "5" -> 5.0 (positive)."""
    value = text.strip().lower().removesuffix("px").strip()
    try:
        px = float(value)
    except ValueError:
        raise typer.BadParameter(f"{text!r} is not a length in pixels, e.g. 5px") from None
    if not px > 0:
        raise typer.BadParameter(f"{text!r}: the scale must be positive")
    return px


# what each extra must bring for a command to start (the simplifier is checked where it loads)
EXTRA_MODULES = {"train": (("torch", "PyTorch"),), "export": (("torch", "PyTorch"), ("onnx", "onnx"))}


def require_extra(extra: str):
    """Import guard for torch-backed commands: one line that says what to install."""
    for module, name in EXTRA_MODULES.get(extra, (("torch", "PyTorch"),)):
        try:
            importlib.import_module(module)
        except ImportError:
            typer.echo(f"error: this command needs {name}: {install_hint(extra)}", err=True)
            raise typer.Exit(1) from None


def parse_crop(text: str) -> tuple[int, int]:
    """--crop of train and adapt: "128x160" -> (128, 160), multiples of the model's 32."""
    try:
        h, w = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise typer.BadParameter(f"{text!r}: expected HxW, e.g. 128x160") from None
    m = DEFAULT_SIZE_MULTIPLE
    if h <= 0 or w <= 0 or h % m or w % m:
        raise typer.BadParameter(f"{text!r}: crop height and width must be positive multiples of {m}")
    return h, w


def parse_time_scale(text: str) -> tuple[float, float]:
    """'0.4:1.6' -> (0.4, 1.6); one number: that scale only."""
    try:
        parts = [float(v) for v in text.split(":")]
    except ValueError:
        parts = []
    if len(parts) == 1:
        parts *= 2
    if len(parts) != 2 or not 0 < parts[0] <= parts[1]:
        raise typer.BadParameter(f"time scale {text!r}: give S0:S1 with 0 < S0 <= S1, e.g. 0.4:1.6")
    return parts[0], parts[1]


def self_supervised_data(recordings, weight, start, end, reader_kwargs=None, *, split=None,
                         augment=True, time_scale="0.4:1.6", batch=0):
    """The self-supervised side of a train or adapt run, from their options: a
    models.selfsup_train.SelfSupData, or None without recordings."""
    if not recordings:
        return None
    # lazy: torch (the train extra) loads only when a command trains, not at every CLI start
    from evaedge.models.realpool import AugmentPolicy
    from evaedge.models.selfsup_train import SelfSupData

    if split is not None and end:
        raise typer.BadParameter("give --ssl-split or an end time, not both")
    start_us = duration_us(start) if start else None
    end_us = duration_us(end) if end else None
    paths = tuple(str(p) for p in recordings)
    policy = AugmentPolicy(time_scale=parse_time_scale(time_scale)) if augment else AugmentPolicy.none()
    return SelfSupData(paths, start_us, end_us,
                       heldout=paths if (end_us is not None or split is not None) else (),
                       heldout_start_us=end_us, split=split, weight=weight, batch=batch,
                       reader_kwargs=reader_kwargs, policy=policy)
