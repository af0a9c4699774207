"""`evaedge synth`: a synthetic event recording with time-dense ground-truth flow."""

from __future__ import annotations

import contextlib
from pathlib import Path
from typing import Annotated, Optional

import typer

from evaedge.fileio import check_output_dir
from evaedge.onnx.metadata import default_window
from evaedge.units import format_duration
from evaedge.commands._common import duration_us
from evaedge.commands._progress import progress_bar

MOTION_HELP = ("linear: constant camera translation; curved: accelerating, turning translation; "
               "rotation: camera rotation and zoom about a point; mixed: independent objects "
               "over a moving background, with occlusion; objects: a still camera (the background gives only "
               "noise) and a few large objects moving in front of it; shake: camera shake, translation "
               "and rotation oscillating at 5-30 Hz (the motion turns back inside a window), over an "
               "optional slow drift.")


def synth(
    out_dir: Annotated[Path, typer.Argument(help="Output folder: events.h5 and flow_gt.h5 are written here.")],
    seconds: Annotated[float, typer.Option(
        "--seconds",
        help="Length to cover with ground-truth windows, rounded down to whole windows (events run τ beyond, "
             "to complete the last bin).")] = 0.5,
    height: Annotated[int, typer.Option("--height", help="Sensor height (px).")] = 240,
    width: Annotated[int, typer.Option("--width", help="Sensor width (px).")] = 320,
    seed: Annotated[int, typer.Option(
        "--seed", help="Random seed: the same seed and options give identical files.")] = 0,
    motion: Annotated[Optional[str], typer.Option(
        "--motion", metavar="linear|curved|rotation|mixed|objects|shake",
        help=MOTION_HELP + " Default: mixed.")] = None,
    tau_us: Annotated[Optional[int], typer.Option(
        "--tau", parser=duration_us, metavar="DURATION",
        help="Bin spacing τ, e.g. 5ms (default: the embedded default model's, as `evaedge run` uses).")] = None,
    bins: Annotated[Optional[int], typer.Option(
        "--bins", help="Bins per window N (window = (N−1)·τ; default: the embedded default model's).")] = None,
    speed: Annotated[Optional[float], typer.Option(
        "--speed", help="Typical peak image speed, px/s (default: half the width per second).")] = None,
    spin: Annotated[Optional[float], typer.Option(
        "--spin", help="Scale of the objects' spin rates (0: no spin; default 1).")] = None,
    objects: Annotated[Optional[int], typer.Option(
        "--objects", help="Moving objects in --motion mixed / objects (default: 2 to 5 / 1 to 3 at random).")] = None,
    noise_rate: Annotated[float, typer.Option(
        "--noise-rate", help="Background-activity noise, events per pixel per second.")] = 0.1,
    hot_pixels: Annotated[float, typer.Option(
        "--hot-pixels", help="Share of hot pixels (fire on their own, one polarity each), e.g. 1e-4.")] = 0.0,
    hot_pixel_rate: Annotated[float, typer.Option(
        "--hot-pixel-rate", help="Typical hot-pixel rate, events per second.")] = 100.0,
    contrast: Annotated[float, typer.Option("--contrast", help="Mean contrast threshold (log intensity).")] = 0.2,
    contrast_std: Annotated[float, typer.Option(
        "--contrast-std", help="Pixel-to-pixel threshold mismatch (std).")] = 0.03,
    refractory_us: Annotated[int, typer.Option(
        "--refractory", parser=duration_us, metavar="DURATION",
        help="Refractory period after an event, e.g. 100us.")] = "100us",
    t0_us: Annotated[int, typer.Option("--t0-us", help="Absolute start time in µs (the DSEC t_offset).")] = 0,
    texture: Annotated[Optional[str], typer.Option(
        "--texture", metavar="leaves|photo|photo-val|mixed|blocks",
        help="Scene textures. leaves: dead leaves (default); photo: photographs (the training list, from "
             "scikit-image, in the train extra); photo-val: the held-out photographs, for "
             "validation recordings; mixed: each layer a training photo or dead leaves; blocks: man-made "
             "structure, rectangles and long bars squared to one orientation (long straight edges, "
             "whose motion along themselves shows only at corners).")] = None,
    photo_share: Annotated[float, typer.Option(
        "--photo-share", help="With --randomize: the share of seeds that draw photo textures (0 to 1; "
                              "default 0, dead leaves).")] = 0.0,
    randomize: Annotated[bool, typer.Option(
        "--randomize",
        help="Draw motion, sensor (thresholds, mismatch, noise, hot pixels, refractory), speed and texture "
             "from --seed (domain randomisation for training data); --motion, --speed and --spin, when "
             "given, override the draw (--texture too); the other sensor options do not apply.")] = False,
) -> None:
    """Render a moving textured scene, simulate an event camera on it, and write OUT_DIR/events.h5
    (DSEC layout) and OUT_DIR/flow_gt.h5 (flow from each window start to every bin centre, with a
    validity mask). Windows start at --t0-us and every (N−1)·τ after, as `evaedge run` lays them out."""
    # lazy: the simulator (numpy) loads when the command runs, not at every CLI start
    from evaedge.synth.recording import SynthConfig, randomized_config, synthesize

    check_output_dir(out_dir, ["events.h5", "flow_gt.h5"])

    tau_us, bins = _window_or_default_model(tau_us, bins)
    shape = dict(seconds=seconds, height=height, width=width, seed=seed, tau_us=tau_us, bins=bins,
                 t0_us=t0_us)
    given = {k: v for k, v in (("motion", motion), ("speed_px_s", speed), ("spin", spin),
                                ("texture", texture)) if v is not None}
    if randomize:
        config = randomized_config(**shape, photo_share=photo_share, **given)
    else:
        config = SynthConfig(**shape, **{"motion": "mixed", **given}, objects=objects,
                             contrast=contrast, contrast_std=contrast_std,
                             refractory_us=float(refractory_us), noise_rate_hz=noise_rate,
                             hot_pixel_fraction=hot_pixels, hot_pixel_rate_hz=hot_pixel_rate)
    motion = config.motion
    with _progress(config.num_windows + 1) as on_progress:
        result = synthesize(out_dir, config, progress=on_progress)
    covered_s = result.duration_us / 1e6
    typer.echo(f"wrote {result.events_path}: {result.num_events} events over {covered_s:.3f} s "
               f"({width}x{height}, motion {motion}, texture {config.texture}, seed {seed})")
    typer.echo(f"wrote {result.flow_path}: {result.num_frames} flow frames, τ = "
               f"{format_duration(tau_us)}, {bins} bins per window")
    typer.echo(f"{result.wall_s:.2f} s: {result.events_per_s / 1e6:.2f} M events/s, "
               f"{covered_s / result.wall_s:.2f} s of recording per second")


def _window_or_default_model(tau_us: int | None, bins: int | None) -> tuple[int, int]:
    """The given τ and bins, else the default model's, so `synth` → `run` → `eval` lines up."""
    if tau_us is not None and bins is not None:
        return tau_us, bins
    model_tau_us, model_bins = default_window()
    return (model_tau_us if tau_us is None else tau_us), (model_bins if bins is None else bins)


@contextlib.contextmanager
def _progress(total: int):
    """A progress bar over windows; yields synthesize's progress callback."""
    with progress_bar("synth", total, unit="windows") as bar:
        yield lambda done, total: bar.set(done)
