"""The nine event-file formats as fuzz kinds (seeds.py, mutate.py) and the check every event
input shares (the ROS 2 bag kind too): decode whole and in chunks, every invariant holding, and on
every k-th case `evaedge convert FILE OUT` over an existing OUT."""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np

from .cli import invoke, judge, leftovers
from .kinds import Kind, Outcome, error_outcome, register

SENTINEL = b"previous output, must survive"


def check_decode(path: str) -> str | None:
    """Read `path` whole and in chunks; None if every invariant holds, else what broke."""
    from evaedge.events import open_events, read_events
    from evaedge.events.limits import MAX_SENSOR_SIDE

    whole = read_events(path)
    with open_events(path) as src:
        w, h = src.width, src.height
        checks = [
            (whole.x.dtype == np.uint16 and whole.y.dtype == np.uint16, "x/y dtype"),
            (whole.t_us.dtype == np.int64 and whole.p.dtype == np.uint8, "t/p dtype"),
            (1 <= w <= MAX_SENSOR_SIDE and 1 <= h <= MAX_SENSOR_SIDE, f"sensor {w}x{h}"),
            (len(whole) == src.num_events, f"{len(whole)} events read, {src.num_events} announced"),
            (bool(np.all(whole.t_us[1:] >= whole.t_us[:-1])), "time decreases"),
            (len(whole) == 0 or int(whole.p.max()) <= 1, "p not in {0, 1}"),
            (len(whole) == 0 or (int(whole.x.max()) < w and int(whole.y.max()) < h), "outside the sensor"),
            (len(whole) == 0 or (src.t_start_us <= int(whole.t_us[0])
                                 and int(whole.t_us[-1]) < src.t_end_us), "outside [t_start, t_end)"),
        ]
        for good, what in checks:
            if not good:
                return what
        span = max(src.t_end_us - src.t_start_us, 1)
        parts = list(src.chunks(span // 5 + 1))
    got = {f: np.concatenate([getattr(c, f) for c in parts]) if parts else np.zeros(0)
           for f in ("x", "y", "t_us", "p")}
    if any(not np.array_equal(got[f], getattr(whole, f)) for f in got):
        return "chunks() differ from the whole read"
    return None


def check_cli(path: str, work: Path) -> str | None:
    """`evaedge convert path OUT` over an existing OUT: exit 0, or exit 1 with one clean line
    naming the file and OUT unchanged; never a temporary file left behind."""
    out = work / "out.h5"
    out.write_bytes(SENTINEL)
    outcome = judge(invoke(["convert", path, str(out)]), [path, str(out)])
    if leftovers(work):
        return f"temporary files left: {leftovers(work)}"
    if outcome.kind in ("cli", "traceback"):
        return outcome.detail
    if outcome.kind == "error" and out.read_bytes() != SENTINEL:
        return "the existing output was changed by a failed run"
    return None


def check_events(path: str, cli: bool) -> Outcome:
    """The decode check, then (cli) the convert check, which runs after a clean refusal too."""
    from evaedge.errors import EvaedgeError

    try:
        broken = check_decode(path)
        outcome = Outcome("broken", broken) if broken else Outcome("ok")
    except EvaedgeError as exc:
        outcome = error_outcome(path, exc)
    if cli:
        # in the run's folder: what a killed case leaves goes with it
        with tempfile.TemporaryDirectory(dir=Path(path).parent) as work:
            bad = check_cli(path, Path(work))
        if bad:
            return Outcome("cli", bad)
    return outcome


def preload_readers(cli: bool = True) -> None:
    """Readers (imported lazily by the registry) and the CLI, imported once before forking."""
    import importlib

    from evaedge.events.registry import READERS

    for module, _ in READERS.values():
        importlib.import_module(f"evaedge.events.{module}")
    import typer.testing  # noqa: F401

    import evaedge.cli  # noqa: F401


def _register_formats() -> None:
    from .mutate import mutate
    from .seeds import FORMATS, make_seeds

    seeds_of: dict[tuple[str, bool], dict] = {}

    def seeds(fmt: str):
        def make(folder: Path, real: bool) -> list[Path]:
            key = (str(folder), real)  # one make_seeds for the nine kinds
            if key not in seeds_of:
                seeds_of[key] = make_seeds(folder, real=real)
            return seeds_of[key][fmt]
        return make

    for fmt in FORMATS:
        register(Kind(fmt, seeds(fmt), lambda seed, out, rng, fmt=fmt: mutate(fmt, seed, out, rng),
                      lambda path, cli: check_events(path, cli), preload_readers))


_register_formats()
