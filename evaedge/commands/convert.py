"""`evaedge convert`: any supported recording to the DSEC layout (or the C runtime's bindump)."""

from __future__ import annotations

import contextlib
from pathlib import Path
from typing import Annotated, Optional

import typer

from evaedge.errors import EvaedgeError
from evaedge.fileio import check_output
from evaedge.commands._common import SensorOption, SizeOption, TopicOption, duration_us, open_recording
from evaedge.commands._progress import progress_bar


def convert(
    source: Annotated[str, typer.Argument(
        help="Event recording in any supported format (RAW EVT 2/3, DAT, AEDAT 4, AEDAT 2.0/3.1, Event Stream .es, "
             "ECD events.txt, MVSEC, DSEC layout, ROS 2 bag), or a live stream dv://HOST:PORT (recorded until it ends, Ctrl-C, "
             "SIGTERM or --end).")],
    out: Annotated[Path, typer.Argument(
        help="Output file: DSEC-layout .h5, or a bindump with --to bin (the default for a .bin name).")],
    crop: Annotated[Optional[str], typer.Option(
        "--crop", metavar="X,Y,W,H",
        help="Keep the W×H window at (X, Y) of the sensor, shifted to the origin.")] = None,
    downscale: Annotated[int, typer.Option(
        "--downscale", min=1,
        help="Integer factor K: x // K, y // K on a ceil(W/K)×ceil(H/K) sensor (after --crop).")] = 1,
    to: Annotated[Optional[str], typer.Option(
        "--to",
        help="Output format: h5 (DSEC layout) or bin (bindump for the C runtime); default from OUT's "
             "extension.")] = None,
    chunk_us: Annotated[int, typer.Option(
        "--chunk", parser=duration_us, metavar="DURATION",
        help="Events are converted in slices of this length (memory bound), e.g. 1s.")] = 1_000_000,
    start_us: Annotated[Optional[int], typer.Option(
        "--start", parser=duration_us, metavar="DURATION",
        help="Keep events from this time on, counted from the first event (e.g. 1s).")] = None,
    end_us: Annotated[Optional[int], typer.Option(
        "--end", parser=duration_us, metavar="DURATION",
        help="Keep events before this time, counted from the first event (e.g. 2.5s).")] = None,
    topic: TopicOption = None,
    size: SizeOption = None,
    sensor: SensorOption = None,
    wait: Annotated[Optional[int], typer.Option(
        "--wait", parser=duration_us, metavar="DURATION",
        help="dv://: keep trying to connect for this long, e.g. 10s (default: fail at once).")] = None,
) -> None:
    """Convert SOURCE to OUT chunk by chunk (memory stays bounded). The DSEC layout gets
    ms_to_idx and t_offset (kept from a DSEC source, else the first event's time) and the sensor
    size as width/height attributes."""
    # lazy: the readers (numpy) load when the command runs, not at every CLI start
    from evaedge.events.dvstream import is_stream_url
    from evaedge.events.transform import SpatialTransform, parse_crop

    kind = _output_kind(out, to)
    live = is_stream_url(source)
    check_output(out, [] if live else [Path(source)])
    if live and start_us is not None:
        raise typer.BadParameter("a live stream starts at its first event", param_hint="--start")
    try:
        window = parse_crop(crop) if crop else None
    except ValueError as exc:
        raise typer.BadParameter(str(exc), param_hint="--crop") from None
    with open_recording(source, topic=topic, size=size, wait_us=wait, sensor=sensor) as src:
        transform = SpatialTransform(src.width, src.height, window, downscale)
        width, height = transform.out_size
        if live:
            _record_stream(src, out, kind, transform, end_us)
            return
        t_offset = getattr(src, "t_offset_us", src.t_start_us)
        span = time_span(src, start_us, end_us)
        written = _write(src, out, kind, transform, width, height, t_offset, chunk_us, span)
    span_ms = (src.t_end_us - src.t_start_us) / 1e3
    typer.echo(f"wrote {out}: {written} of {src.num_events} events, {width}x{height} "
               f"(from {src.width}x{src.height}), {span_ms:.1f} ms from {src.t_start_us} µs"
               + (f", t_offset {t_offset} µs" if kind == "h5" else ""))


def _writer(out, kind: str, width: int, height: int, t_offset: int | None):
    # lazy: the writers (numpy, h5py) load when the command runs, not at every CLI start
    from evaedge.events.bindump import BinDumpWriter
    from evaedge.events.dsec import DsecWriter

    return DsecWriter(out, width, height, t_offset) if kind == "h5" \
        else BinDumpWriter(out, width, height)


def _record_stream(src, out, kind: str, transform, end_us: int | None) -> None:
    """A live stream into OUT until it ends, Ctrl-C, SIGTERM or --end (from its first event)."""
    # lazy: the live loop (numpy) loads when the command runs
    from evaedge.runtime.live_run import StopFlag, record_stream, stop_on_signals

    width, height = transform.out_size
    with stop_on_signals(StopFlag()) as stop, _writer(out, kind, width, height, None) as writer, \
            progress_bar("convert", None if end_us is None else end_us / 1e3) as bar:
        reason, error = record_stream(src, lambda chunk: writer.append(transform(chunk)), end_us,
                                      stop, on_progress=lambda t_us: bar.set((t_us - src.t_start_us) / 1e3))
    typer.echo(f"wrote {out}: {writer.count} events, {width}x{height} (from {src.width}x{src.height}), "
               f"{(src.t_end_us - src.t_start_us) / 1e3:.1f} ms from {src.t_start_us} µs; live stream: "
               f"{reason}")
    if error:
        raise EvaedgeError(f"{error} (the events before it are kept in {out})")


def _output_kind(out: Path, to: str | None) -> str:
    kind = to or ("bin" if out.suffix.lower() == ".bin" else "h5")
    if kind not in ("h5", "bin"):
        raise typer.BadParameter(f"--to must be h5 or bin, got {to!r}", param_hint="--to")
    return kind


def time_span(src, start_us: int | None, end_us: int | None) -> tuple[int, int]:
    """Absolute [t0, t1) for --start/--end (durations from the first event); EvaedgeError if empty."""
    t0 = src.t_start_us + (start_us or 0)
    t1 = src.t_end_us if end_us is None else min(src.t_end_us, src.t_start_us + end_us)
    if t1 <= t0:
        raise EvaedgeError(f"{src.path}: --start/--end select no time (the recording spans "
                           f"{(src.t_end_us - src.t_start_us) / 1e6:g} s)")
    return t0, t1


def _write(src, out, kind, transform, width, height, t_offset, chunk_us, span=None) -> int:
    writer = _writer(out, kind, width, height, t_offset)
    t0, t1 = span or (src.t_start_us, src.t_end_us)
    with writer, _progress(t1 - t0) as advance:
        for chunk in src.chunks(chunk_us, t0, t1):
            writer.append(transform(chunk))
            advance(chunk_us)
    return writer.count


@contextlib.contextmanager
def _progress(total_us: int):
    """A progress bar over recording time; yields advance(step_us)."""
    with progress_bar("convert", max(1, int(total_us))) as bar:
        yield bar.advance
