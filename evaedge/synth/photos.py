"""Photo textures for the synthetic event camera: the natural photographs scikit-image ships in its
wheel (nothing is downloaded), as periodic log-intensity textures beside the dead-leaves ones.

A photograph becomes grey, then log irradiance (sRGB decoded, a dark floor) at its own contrast
(scaled by texture_contrast as dead leaves are); the background is a crop mirrored into a torus (no seams, see
`photo_texture`), a sprite's texture a crop rolled so its edges fall outside the object
(`photo_patch`). The split into photographs to train on and held-out ones is fixed here.
"""

from __future__ import annotations

import functools

import numpy as np

from evaedge.errors import EvaedgeError, install_hint

# Natural photographs in scikit-image's wheel (skimage.data), split once: validation scenes use
# only VAL_PHOTOS, which no training scene ever shows. VAL holds one of each kind the train list
# has (a person outdoors, objects on a table, a nature texture, printed text). Left out:
# synthetic charts and masks (chessboard, colorwheel, logo, phantom, horse), the motorcycle's right
# stereo view (the left one's scene: it could only be on one side), clock_motion (motion blur would
# teach blur as texture), and the tiny or near-featureless cell, microaneurysms, retina (smooth
# inside a black mask: almost no events) and lfw_subset.
TRAIN_PHOTOS = ("astronaut", "brick", "chelsea", "coins", "grass", "hubble_deep_field",
                "immunohistochemistry", "moon", "motorcycle", "rocket", "text")
VAL_PHOTOS = ("camera", "coffee", "gravel", "page")

# mixed: each layer a train photo or leaves; blocks: man-made structure (scene.structured_shape)
TEXTURES = ("leaves", "photo", "photo-val", "mixed", "blocks")
# texture_contrast at which a photo keeps its own log contrast (SynthConfig's default): the photos'
# log std is 0.3-1.6 there (median 0.8), beside 0.45 for dead leaves, whose std is 0.74×contrast
NATIVE_CONTRAST = 0.6
DARK_FLOOR = 0.01  # of full-scale irradiance: a photoreceptor's dark current; hides JPEG shadow noise


def photo_names(texture: str) -> tuple[str, ...]:
    """The photographs a `texture` setting draws from (empty for "leaves" and "blocks")."""
    return {"photo": TRAIN_PHOTOS, "mixed": TRAIN_PHOTOS, "photo-val": VAL_PHOTOS}.get(texture, ())


def require() -> None:
    """One clear error line when scikit-image (the `train` extra) is not installed."""
    try:
        import skimage.data  # noqa: F401  (optional dependency: only photo textures need it)
        import skimage.transform  # noqa: F401
    except ImportError:
        raise EvaedgeError(f"synth: photo textures need scikit-image: {install_hint('train')} "
                           "(or pip install scikit-image)") from None


@functools.lru_cache(maxsize=None)
def log_photo(name: str) -> np.ndarray:
    """The photograph as log irradiance, mean 0 (float32)."""
    require()
    import skimage.color  # lazy: scikit-image is optional (the train extra), see require()
    import skimage.data

    image = skimage.data.stereo_motorcycle()[0] if name == "motorcycle" else \
        getattr(skimage.data, name)()
    grey = skimage.img_as_float(image)
    if grey.ndim == 3:
        grey = skimage.color.rgb2gray(grey[..., :3])
    log = np.log(grey ** 2.2 + DARK_FLOOR)  # sRGB value -> linear irradiance (γ ≈ 2.2) -> log
    return (log - log.mean()).astype(np.float32)


def _crop(rng: np.random.Generator, names: tuple[str, ...], size: int, zoom: tuple[float, float],
          contrast: float) -> np.ndarray:
    """A random square crop of a random photograph (flipped left-right half the time), resized
    to size×size, mean 0, its log contrast scaled by contrast / NATIVE_CONTRAST."""
    import skimage.transform  # lazy: optional dependency, see require()

    photo = log_photo(names[rng.integers(len(names))])
    h, w = photo.shape
    side = int(min(h, w, round(size * rng.uniform(*zoom))))
    y, x = rng.integers(0, h - side + 1), rng.integers(0, w - side + 1)
    crop = photo[y:y + side, x:x + side]
    if rng.random() < 0.5:
        crop = crop[:, ::-1]
    crop = skimage.transform.resize(crop, (size, size), order=1, mode="reflect",
                                    anti_aliasing=side > size)
    return ((crop - crop.mean()) * (contrast / NATIVE_CONTRAST)).astype(np.float32)


def photo_texture(rng: np.random.Generator, size: int, contrast: float,
                  names: tuple[str, ...] = TRAIN_PHOTOS) -> np.ndarray:
    """A periodic 2size×2size background: a size×size crop and its mirror images, tiled.

    Mirrored tiling (crop | flipped crop, then the same top to bottom) is periodic with period
    2·size and has no seam: at every tile border, and at the wrap, a texel meets its own mirror
    copy, so intensity is continuous there (the gradient across the border is zero), where
    wrapping a plain crop would add a straight edge across the whole scene — an edge that fires
    events and that no real scene has. The torus is twice the scene's texture size, so the view
    (at most 2/3 of a tile per side) crosses few mirror lines. The crop spans 0.6-1.2× the
    tile, up to the photo's shorter side (smaller photos are enlarged)."""
    tile = _crop(rng, names, size, (0.6, 1.2), contrast)
    half = np.concatenate([tile, tile[:, ::-1]], axis=1)
    return np.ascontiguousarray(np.concatenate([half, half[::-1]], axis=0))


def photo_patch(rng: np.random.Generator, size: int, contrast: float,
                names: tuple[str, ...] = TRAIN_PHOTOS) -> np.ndarray:
    """A sprite's size×size texture: a photo crop rolled by half its size, so the crop's centre
    sits at texel (0, 0), on the object, and its edges (the only seams) at ±size/2, outside it
    (a sprite raster keeps the shape 8 texels or more inside ±size/2)."""
    patch = _crop(rng, names, size, (0.7, 1.5), contrast)
    return np.roll(patch, (size // 2, size // 2), axis=(0, 1))
