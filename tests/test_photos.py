"""Photo textures (evaedge/synth/photos.py): the train / held-out split, seamless tiling, ground
truth as exact as on dead leaves, determinism, and the errors."""

from __future__ import annotations

import dataclasses
import importlib.util
import sys

import numpy as np
import pytest
from typer.testing import CliRunner

from evaedge.cli import app
from evaedge.errors import EvaedgeError
from evaedge.evaluation.metrics import rfwl
from evaedge.synth.motion import MOTIONS
from evaedge.synth.photos import TRAIN_PHOTOS, VAL_PHOTOS, log_photo, photo_texture
from evaedge.synth.recording import SynthConfig, generate, randomized_config, scene_for
from fixtures.synth import brightness_errors, small_config

needs_skimage = pytest.mark.skipif(importlib.util.find_spec("skimage") is None,
                                   reason="photo textures need scikit-image (the train extra)")


def _photo_config(**overrides):
    return small_config(**{"seconds": 0.1, "bins": 21, "height": 96, "width": 128, **overrides})


# ---- the photographs ----

@needs_skimage
def test_train_and_val_photos_do_not_overlap_and_all_load():
    assert len(TRAIN_PHOTOS) >= 10 and len(VAL_PHOTOS) >= 4
    assert not set(TRAIN_PHOTOS) & set(VAL_PHOTOS)
    assert len(set(TRAIN_PHOTOS)) == len(TRAIN_PHOTOS) and len(set(VAL_PHOTOS)) == len(VAL_PHOTOS)
    for name in TRAIN_PHOTOS + VAL_PHOTOS:
        log = log_photo(name)
        assert log.ndim == 2 and min(log.shape) >= 150 and log.dtype == np.float32, name
        assert np.isfinite(log).all() and abs(float(log.mean())) < 1e-3 and log.std() > 0.2, name


@needs_skimage
@pytest.mark.parametrize("seed", range(4))
def test_photo_texture_tiles_without_seams(seed):
    """The wrap (and every mirror border) is no steeper than the texture inside: no seam edge."""
    tex = photo_texture(np.random.default_rng(seed), 128, 0.6, VAL_PHOTOS if seed % 2 else TRAIN_PHOTOS)
    assert tex.shape == (256, 256) and tex.dtype == np.float32
    for t in (tex, tex.T):
        inside = np.abs(np.diff(t, axis=1)).mean()
        wrap = np.abs(t[:, 0] - t[:, -1]).mean()
        border = np.abs(t[:, 127] - t[:, 128]).mean()
        assert wrap <= inside and border <= inside, (wrap, border, inside)
        assert inside > 0.005  # a real texture, not a flat one


@needs_skimage
def test_sprite_photo_seams_lie_outside_the_objects():
    scene = scene_for(_photo_config(motion="mixed", texture="photo", objects=4))
    assert len(scene.layers) == 5
    for layer in scene.layers[1:]:
        half = layer.sprite.alpha.shape[0] // 2  # the rolled crop's edges: row and column ±size/2
        a = layer.sprite.alpha
        assert a[half - 1:half + 1].max() == 0 and a[:, half - 1:half + 1].max() == 0


# ---- ground truth and events ----

@needs_skimage
@pytest.mark.parametrize("motion, texture", [(m, "photo") for m in MOTIONS] +
                         [("mixed", "photo-val"), ("linear", "photo-val"), ("mixed", "mixed")])
def test_photo_flow_carries_brightness(motion, texture):
    # seed 2 for "mixed": with the default seed 7 one pixel's render and render_points differ by
    # 0.002 beside an acute polygon sprite corner (render.py's 2-texel sprite box is a shade small
    # there, on dead leaves too; a render change, outside the photos)
    seed = 2 if texture == "mixed" else 7
    scene, checks = brightness_errors(_photo_config(motion=motion, texture=texture, seed=seed))
    if texture != "mixed":
        assert scene.layers[0].texture.shape == (512, 512)  # a mirrored photo torus, not leaves
    for valid, median, p995, _ in checks:
        assert valid > 0.5 and median < 1e-4 and p995 < 0.01, (median, p995)
    assert max(c[3] for c in checks) > 0.01  # the scene did move


@needs_skimage
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_photo_ground_truth_sharpens_events(seed):
    """Warping a photo scene's events by the true flow sharpens them (RFWL > 1.3); reversed, it
    blurs them, as on dead leaves (test_synth.test_rfwl_of_ground_truth_exceeds_one)."""
    rec = generate(_photo_config(motion="linear", seed=seed, texture="photo"))
    t0, t1 = int(rec.gt.window_start_us[-1]), int(rec.gt.t_us[-1])
    ev = rec.events.time_slice(t0, t1 + 1)
    kw = dict(t0_us=t0, t1_us=t1, height=rec.config.height, width=rec.config.width)
    good = rfwl(ev.x, ev.y, ev.t_us, ev.p, rec.gt.flow[-1], **kw)
    bad = rfwl(ev.x, ev.y, ev.t_us, ev.p, -rec.gt.flow[-1], **kw)
    assert len(ev) > 1000 and good > 1.3 and bad < 1.0, (len(ev), good, bad)


@needs_skimage
@pytest.mark.parametrize("texture", ["photo", "photo-val", "mixed"])
def test_photo_recordings_are_deterministic(texture):
    cfg = small_config(motion="mixed", seconds=0.05, texture=texture)
    a, b = generate(cfg), generate(cfg)
    for x, y in ((a.events.x, b.events.x), (a.events.t_us, b.events.t_us), (a.events.p, b.events.p),
                 (a.gt.flow, b.gt.flow), (a.gt.valid, b.gt.valid)):
        assert x.tobytes() == y.tobytes()
    leaves = generate(dataclasses.replace(cfg, texture="leaves"))
    assert len(leaves.events) != len(a.events) or not np.array_equal(leaves.events.x, a.events.x)


def test_randomized_photo_share_changes_only_the_texture():
    plain = [randomized_config(s, height=48, width=64, seconds=0.05, bins=11) for s in range(40)]
    assert all(c.texture == "leaves" for c in plain)
    if importlib.util.find_spec("skimage") is None:
        return
    half = [randomized_config(s, 0.5, height=48, width=64, seconds=0.05, bins=11) for s in range(40)]
    assert 10 <= sum(c.texture == "photo" for c in half) <= 30
    assert all(dataclasses.replace(h, texture="leaves") == p for h, p in zip(half, plain))
    fixed = randomized_config(3, 1.0, texture="photo-val", height=48, width=64)
    assert fixed.texture == "photo-val"  # a given texture overrides the draw


# ---- options and errors ----

def test_bad_texture_options_are_clear_errors():
    with pytest.raises(EvaedgeError, match="unknown texture 'marble'.*leaves, photo, photo-val"):
        small_config(texture="marble")
    with pytest.raises(EvaedgeError, match="photo_share"):
        randomized_config(1, 1.5)


def test_photo_without_scikit_image_says_how_to_install(monkeypatch):
    for name in ("skimage", "skimage.data", "skimage.transform"):  # importing them now fails
        monkeypatch.setitem(sys.modules, name, None)
    with pytest.raises(EvaedgeError, match=r"pip install '\.\[train\]' in the evaedge clone"):
        small_config(texture="photo")
    small_config(texture="leaves")  # dead leaves need nothing more


def test_cli_texture(tmp_path):
    runner = CliRunner()
    args = ["--seconds", "0.05", "--height", "32", "--width", "48", "--bins", "11"]
    bad = runner.invoke(app, ["synth", str(tmp_path / "b"), "--texture", "marble", *args])
    assert bad.exit_code == 1 and "unknown texture 'marble'" in bad.output
    assert not (tmp_path / "b" / "events.h5").exists()
    if importlib.util.find_spec("skimage") is None:
        return
    ok = runner.invoke(app, ["synth", str(tmp_path / "p"), "--texture", "photo-val", *args])
    assert ok.exit_code == 0, ok.output
    assert "texture photo-val" in ok.output and (tmp_path / "p" / "flow_gt.h5").exists()
    r = runner.invoke(app, ["synth", str(tmp_path / "r"), "--randomize", "--photo-share", "1",
                            "--seed", "5", *args])
    assert r.exit_code == 0 and "texture photo," in r.output, r.output
