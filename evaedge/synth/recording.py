"""Synthetic event recordings with time-dense ground-truth flow (`evaedge synth`).

A layered scene of dead-leaves or photo textures (synth_scene, synth_photos) moves by a closed-form
motion (synth_motion); it is rendered every τ/10 or finer (synth_render) and fed to an event-camera
model (synth_camera).
Ground truth is the exact forward displacement of the surface point seen at each pixel at the
window start, at every bin centre t_j = window_start + j·τ (j = 1..N−1); windows start at the
recording start t0 and every (N−1)·τ after, as `evaedge run` lays them out.

    rec = generate(seconds=0.2, motion="curved", seed=3)      # in memory: events + flow frames
    synthesize("out/", seconds=1.0, motion="mixed", seed=3)   # events.h5 + flow_gt.h5
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import os
import time
from dataclasses import asdict, dataclass, field
from typing import Callable, Iterator

import numpy as np

from evaedge.errors import EvaedgeError
from evaedge.events.array import EventArray
from evaedge.synth.camera import CameraConfig, EventCamera
from evaedge.synth.motion import (MOTIONS, Path, Trajectory, curved_shift, linear_shift, object_trajectory,
                           rotation_trajectory, shake_trajectory)
from evaedge.synth.photos import TEXTURES, photo_names, photo_patch, photo_texture, require
from evaedge.synth.render import Layer, Scene
from evaedge.synth.scene import dead_leaves, random_sprite

GT_MODES = ("all", "final", "none")
SHAKE_SHARE = 0.2  # share of --randomize draws that are camera shake


@dataclass(frozen=True)
class SynthConfig:
    """Everything that determines a recording; the same config gives byte-identical output."""

    seconds: float = 0.5  # rounded down to whole windows of ground truth; events run τ beyond
    height: int = 240
    width: int = 320
    seed: int = 0
    motion: str = "mixed"
    tau_us: int = 5000
    bins: int = 21
    t0_us: int = 0  # absolute start time (DSEC t_offset)
    speed_px_s: float | None = None  # typical peak speed; None: 0.5 × width per second
    objects: int | None = None  # sprites in "mixed"; None: 2..5 at random
    spin: float = 1.0  # scale of the objects' spin rates (0: objects translate and breathe only)
    max_step_us: float | None = None  # render step; None: τ/10
    contrast: float = 0.2  # mean event threshold (log intensity)
    contrast_std: float = 0.03
    refractory_us: float = 100.0
    noise_rate_hz: float = 0.1  # background events per pixel per second
    hot_pixel_fraction: float = 0.0  # share of hot pixels (fire on their own, one polarity each)
    hot_pixel_rate_hz: float = 100.0  # their typical rate
    texture_contrast: float = 0.6  # std of shape brightness (log units)
    texture_density: float = 1.5  # shape coverage of the texture
    # leaves: dead leaves; photo / photo-val: the train / held-out photographs (synth/photos.py),
    # background and sprites; mixed: each layer a train photo or dead leaves, at random
    texture: str = "leaves"

    def __post_init__(self):
        _validate(self)

    @property
    def window_us(self) -> int:
        return (self.bins - 1) * self.tau_us

    @property
    def num_windows(self) -> int:
        return int(round(self.seconds * 1e6)) // self.window_us

    @property
    def speed(self) -> float:
        return 0.5 * self.width if self.speed_px_s is None else float(self.speed_px_s)

    @property
    def substeps(self) -> int:
        """Render steps per τ (a whole number, so bin centres fall on render times)."""
        step = self.tau_us / 10
        if self.max_step_us is not None:
            step = min(step, self.max_step_us)
        return max(10, math.ceil(self.tau_us / step - 1e-9))

    def attrs(self) -> dict:
        return {"tau_us": self.tau_us, "bins_per_window": self.bins, "motion": self.motion,
                "seed": self.seed, "height": self.height, "width": self.width,
                "t0_us": self.t0_us, "synth_config": json.dumps(asdict(self))}


def randomized_config(seed: int, photo_share: float = 0.0, **fixed) -> SynthConfig:
    """A domain-randomised config for training data: motion, sensor (threshold, mismatch, noise,
    refractory), speed and texture statistics drawn from `seed`; a share `photo_share` of seeds
    get texture "photo" (train photographs); `fixed` fields override the draw (e.g. height,
    width, seconds, tau_us, bins)."""
    if not 0.0 <= photo_share <= 1.0:
        raise EvaedgeError(f"synth: photo_share must be in [0, 1] (got {photo_share})")
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0x5EED]))
    width = fixed.get("width", SynthConfig.width)
    draw = dict(
        seed=seed, motion=MOTIONS[rng.choice(5, p=[0.1, 0.2, 0.15, 0.25, 0.3])],
        contrast=rng.uniform(0.1, 0.45), contrast_std=rng.uniform(0.01, 0.08),
        noise_rate_hz=float(np.exp(rng.uniform(np.log(0.01), np.log(5.0)))),
        hot_pixel_fraction=float(np.exp(rng.uniform(np.log(1e-5), np.log(1e-3))))
        if rng.random() < 0.5 else 0.0,
        hot_pixel_rate_hz=float(np.exp(rng.uniform(np.log(20.0), np.log(500.0)))),
        refractory_us=rng.uniform(0.0, 500.0), speed_px_s=0.5 * width * rng.uniform(0.2, 1.6),
        texture_contrast=rng.uniform(0.3, 1.2), texture_density=rng.uniform(0.5, 2.5))
    # shake is decided on its own stream, after the draw above, so seeds that do not shake keep
    # exactly the configs (and recordings) they had before shake existed
    if np.random.default_rng(np.random.SeedSequence([seed, 0x5EED, 1])).random() < SHAKE_SHARE:
        draw["motion"] = "shake"
    # photos too on a stream of their own: with photo_share 0 every seed keeps its config
    if np.random.default_rng(np.random.SeedSequence([seed, 0x5EED, 2])).random() < photo_share:
        draw["texture"] = "photo"
    draw.update(fixed)
    return SynthConfig(**draw)


def _validate(cfg: SynthConfig) -> None:
    def bad(msg):
        raise EvaedgeError(f"synth: {msg}")
    if cfg.motion not in MOTIONS:
        bad(f"unknown motion {cfg.motion!r} (choose one of {', '.join(MOTIONS)})")
    if cfg.texture not in TEXTURES:
        bad(f"unknown texture {cfg.texture!r} (choose one of {', '.join(TEXTURES)})")
    if photo_names(cfg.texture):
        require()  # scikit-image, or one clear line on how to install it
    if not (8 <= cfg.height <= 4096 and 8 <= cfg.width <= 4096):
        bad(f"size {cfg.height}x{cfg.width} out of range (8..4096 per side)")
    if cfg.bins < 2:
        bad(f"bins must be at least 2 (got {cfg.bins})")
    if cfg.tau_us < 10:
        bad(f"tau must be at least 10us (got {cfg.tau_us}us)")
    if cfg.seconds <= 0 or cfg.num_windows < 1:
        bad(f"seconds={cfg.seconds} is shorter than one window ((bins-1)*tau = "
            f"{cfg.window_us / 1e6:g} s)")
    if cfg.seed < 0:
        bad(f"seed must be >= 0 (got {cfg.seed})")
    if cfg.contrast <= 0 or cfg.contrast_std < 0 or cfg.noise_rate_hz < 0 or cfg.refractory_us < 0:
        bad("contrast must be > 0; contrast_std, noise_rate and refractory must be >= 0")
    if cfg.speed < 0 or (cfg.objects is not None and cfg.objects < 0) or cfg.spin < 0:
        bad("speed, objects and spin must be >= 0")
    if not 0 <= cfg.hot_pixel_fraction <= 0.1 or cfg.hot_pixel_rate_hz < 0:
        bad("hot_pixel_fraction must be in [0, 0.1] and hot_pixel_rate_hz >= 0")


@dataclass
class FlowFrames:
    """Ground-truth frames: flow [K,2,H,W] float32, valid [K,H,W], t_us/window_start_us [K]."""

    flow: np.ndarray
    valid: np.ndarray
    t_us: np.ndarray
    window_start_us: np.ndarray


@dataclass
class SynthChunk:
    """One window's worth of render steps: its events and its ground-truth frames."""

    events: EventArray
    frames: list[tuple[int, int, np.ndarray, np.ndarray]]  # (t_us, window_start_us, flow, valid)


@dataclass
class SynthRecording:
    events: EventArray
    gt: FlowFrames
    config: SynthConfig


@dataclass
class SynthResult:
    events_path: str
    flow_path: str
    num_events: int
    num_frames: int
    duration_us: int
    wall_s: float
    config: SynthConfig = field(repr=False)

    @property
    def events_per_s(self) -> float:
        return self.num_events / max(self.wall_s, 1e-9)


def build_scene(cfg: SynthConfig, rng: np.random.Generator) -> Scene:
    """The layers for cfg.motion: a background texture, plus sprites for "mixed" and "objects"."""
    h, w, speed = cfg.height, cfg.width, cfg.speed
    size = 1 << max(8, math.ceil(math.log2(1.5 * max(h, w))))
    photos = photo_names(cfg.texture)

    def photo() -> bool:  # does this layer show a photograph? ("mixed": a coin flip per layer)
        return bool(photos) and (cfg.texture != "mixed" or rng.random() < 0.5)
    if photo():
        tex = photo_texture(rng, size, cfg.texture_contrast, photos)
    else:
        tex = dead_leaves(rng, size, density=cfg.texture_density, contrast=cfg.texture_contrast,
                          structured=cfg.texture == "blocks")
    anchor = rng.uniform(0, tex.shape[0], 2)
    pivot = np.array([w / 2, h / 2])
    if cfg.motion == "linear":
        traj = Trajectory(anchor, pivot, linear_shift(rng, speed))
    elif cfg.motion == "curved":
        traj = Trajectory(anchor, pivot, curved_shift(rng, speed))
    elif cfg.motion == "rotation":
        traj = rotation_trajectory(rng, h, w, anchor, speed)
    elif cfg.motion == "shake":
        traj = shake_trajectory(rng, h, w, anchor, speed)
    elif cfg.motion == "objects":  # a still camera
        traj = Trajectory(anchor, pivot, Path.fixed(0.0, 2))
    else:
        traj = Trajectory(anchor, pivot, curved_shift(rng, 0.5 * speed))
    layers = [Layer(tex, traj)]
    if cfg.motion in ("mixed", "objects"):
        big = cfg.motion == "objects"  # fewer, larger objects: a person, a car
        count = int(rng.integers(*((1, 4) if big else (2, 6)))) if cfg.objects is None else cfg.objects
        for _ in range(count):
            radius = min(h, w) * rng.uniform(*((0.12, 0.35) if big else (0.08, 0.2)))
            patch = functools.partial(photo_patch, names=photos) if photo() else None
            sprite = random_sprite(rng, radius, cfg.texture_contrast, patch)
            layers.append(Layer(sprite.texture, object_trajectory(rng, h, w, speed, cfg.spin),
                                sprite))
    return Scene(layers, h, w)


def _seeds(cfg: SynthConfig):
    """Independent streams for the scene and the camera (changing one never shifts the other)."""
    return np.random.SeedSequence(cfg.seed).spawn(2)


def scene_for(cfg: SynthConfig) -> Scene:
    """The scene a recording with this config is rendered from (for tests and visualisation)."""
    return build_scene(cfg, np.random.default_rng(_seeds(cfg)[0]))


def iter_chunks(cfg: SynthConfig, gt: str = "all") -> Iterator[SynthChunk]:
    """The recording window by window (memory bounded): events in time order and the ground
    truth of that window (`gt`: "all" bin centres j = 1..N−1, only the "final" one, or "none")."""
    if gt not in GT_MODES:
        raise EvaedgeError(f"synth: unknown gt mode {gt!r} (choose one of {', '.join(GT_MODES)})")
    scene, camera_rng = scene_for(cfg), np.random.default_rng(_seeds(cfg)[1])
    n_sub, n_bins = cfg.substeps, cfg.bins - 1
    dt_us = cfg.tau_us / n_sub
    camera = EventCamera(scene.render(0.0), 0.0, CameraConfig(
        cfg.contrast, cfg.contrast_std, cfg.refractory_us, cfg.noise_rate_hz,
        cfg.hot_pixel_fraction, cfg.hot_pixel_rate_hz), camera_rng)
    total_steps = (cfg.num_windows * n_bins + 1) * n_sub
    step, window = 0, 0
    while step < total_steps:
        last = min(step + n_bins * n_sub, total_steps)
        want_gt = gt != "none" and window < cfg.num_windows
        flow_window = scene.window(window * cfg.window_us * 1e-6) if want_gt else None
        parts, frames = [], []
        for k in range(step + 1, last + 1):
            t_rel_us = k * dt_us
            parts.append(camera.step(scene.render(t_rel_us * 1e-6), t_rel_us))
            j = (k - step) // n_sub
            if flow_window is not None and (k - step) % n_sub == 0 and (gt == "all" or j == n_bins):
                flow, valid = flow_window.at(t_rel_us * 1e-6)
                start = cfg.t0_us + window * cfg.window_us
                frames.append((start + j * cfg.tau_us, start, flow, valid))
        yield SynthChunk(_to_events(parts, cfg), frames)
        step, window = last, window + 1


def _config(config: SynthConfig | None, options: dict) -> SynthConfig:
    if config is None:
        return SynthConfig(**options)
    return dataclasses.replace(config, **options) if options else config


def _to_events(parts, cfg: SynthConfig) -> EventArray:
    pix = np.concatenate([p[0] for p in parts])
    t_us = np.floor(np.concatenate([p[1] for p in parts])).astype(np.int64) + cfg.t0_us
    pol = np.concatenate([p[2] for p in parts])
    x = (pix % cfg.width).astype(np.uint16)
    y = (pix // cfg.width).astype(np.uint16)
    return EventArray(x, y, t_us, pol, cfg.width, cfg.height)


def generate(config: SynthConfig | None = None, *, gt: str = "all", **options) -> SynthRecording:
    """A whole recording in memory (for training and tests). Options are SynthConfig fields
    (overriding those of `config` when both are given)."""
    cfg = _config(config, options)
    chunks = list(iter_chunks(cfg, gt))
    events = EventArray.concatenate([c.events for c in chunks], cfg.width, cfg.height)
    frames = [f for c in chunks for f in c.frames]
    h, w = cfg.height, cfg.width
    if frames:
        flow = np.stack([f[2] for f in frames])
        valid = np.stack([f[3] for f in frames])
    else:
        flow, valid = np.zeros((0, 2, h, w), np.float32), np.zeros((0, h, w), bool)
    t_us = np.array([f[0] for f in frames], np.int64)
    starts = np.array([f[1] for f in frames], np.int64)
    return SynthRecording(events, FlowFrames(flow, valid, t_us, starts), cfg)


def synthesize(out_dir, config: SynthConfig | None = None, *,
               progress: Callable[[int, int], None] | None = None, **options) -> SynthResult:
    """Write out_dir/events.h5 (DSEC layout, t_offset = t0) and out_dir/flow_gt.h5 (flowio layout
    with `valid`), streaming window by window; both appear atomically. `progress(done, total)`
    is called after each window."""
    # lazy: the file writers (h5py, rosbags) load only when a recording is written, not for generate()
    from evaedge.io.flowio import FlowWriter
    from evaedge.events.dsec import DsecWriter

    cfg = _config(config, options)
    out_dir = os.fspath(out_dir)
    if os.path.exists(out_dir) and not os.path.isdir(out_dir):
        raise EvaedgeError(f"{out_dir}: exists and is not a folder")
    os.makedirs(out_dir, exist_ok=True)
    events_path, flow_path = os.path.join(out_dir, "events.h5"), os.path.join(out_dir, "flow_gt.h5")
    started = time.perf_counter()
    total = cfg.num_windows + 1  # the last chunk is the τ tail that completes the last bin
    count = frames = 0
    with FlowWriter(flow_path, cfg.height, cfg.width, cfg.attrs(), with_valid=True) as flows, \
            DsecWriter(events_path, cfg.width, cfg.height, cfg.t0_us) as writer:
        for done, chunk in enumerate(iter_chunks(cfg, "all"), start=1):
            writer.append(chunk.events)
            count += len(chunk.events)
            for t_us, start, flow, valid in chunk.frames:
                flows.append(flow, t_us, start, valid)
                frames += 1
            if progress:
                progress(done, total)
    duration = cfg.num_windows * cfg.window_us + cfg.tau_us
    return SynthResult(events_path, flow_path, count, frames, duration,
                       time.perf_counter() - started, cfg)


def random_recording(path, *, height: int, width: int, duration_us: int, event_rate: float,
                     seed: int = 0) -> None:
    """A DSEC-layout file of uniform random events, for timing (compute does not depend on the content)."""
    from evaedge.events.dsec import write_dsec  # lazy: as in synthesize

    rng = np.random.default_rng(seed)
    n = max(int(event_rate * duration_us / 1e6), 1)
    t_us = np.sort(rng.integers(0, duration_us, n)).astype(np.int64)
    events = EventArray(rng.integers(0, width, n).astype(np.uint16),
                        rng.integers(0, height, n).astype(np.uint16), t_us,
                        rng.integers(0, 2, n).astype(np.uint8), width, height)
    write_dsec(path, events, t_offset_us=0)
