"""Procedural scenes for the synthetic event camera: periodic log-intensity textures and sprites.

Textures are "dead leaves" (random shapes painted over each other, with power-law sizes), the
classic model whose edge and scale statistics resemble natural images; event scenes are edge-rich
(photographs, the other kind, are in photos.py).
Values are log intensity (what the event camera model thresholds), on a torus of size T×T
(T a power of two) so a texture can be sampled at any coordinate with a bitwise wrap.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Callable

import numpy as np

SHAPE_KINDS = ("ellipse", "rect", "polygon", "bar")


@dataclass(frozen=True)
class Shape:
    """A convex shape centred at the origin; `sd(u, v)` is a signed distance (< 0 inside), in the
    shape's own units (approximate for ellipses and rectangle corners; exact at the boundary)."""

    kind: str
    a: float  # half extent along u (ellipse/rect/bar) or circumradius (polygon)
    b: float  # half extent along v
    angle: float
    normals: np.ndarray | None = None  # polygon: [K,2] unit normals
    offsets: np.ndarray | None = None  # polygon: [K] support distances
    bounds: tuple | None = None  # polygon: (u_min, u_max, v_min, v_max) in the shape's frame

    @property
    def radius(self) -> float:
        """Bounding-circle radius."""
        if self.kind in ("rect", "bar"):
            return float(np.hypot(self.a, self.b))
        return max(self.a, self.b)

    def corners(self, margin: float) -> np.ndarray:
        """[4,2] points (object coordinates) of a box holding the shape grown by `margin`."""
        u0, u1, v0, v1 = self.bounds or (-self.a, self.a, -self.b, self.b)
        box = np.array([[u0, v0], [u1, v0], [u1, v1], [u0, v1]]) + \
            np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]]) * margin
        c, s = np.cos(self.angle), np.sin(self.angle)
        return box @ np.array([[c, s], [-s, c]])  # shape frame -> object: u = c·ru − s·rv

    def sd(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        c, s = np.cos(self.angle), np.sin(self.angle)
        ru, rv = c * u + s * v, c * v - s * u
        if self.kind == "ellipse":
            rho = np.sqrt((ru / self.a) ** 2 + (rv / self.b) ** 2)
            return (rho - 1.0) * min(self.a, self.b)
        if self.kind in ("rect", "bar"):
            return np.maximum(np.abs(ru) - self.a, np.abs(rv) - self.b)
        dist = ru[..., None] * self.normals[:, 0] + rv[..., None] * self.normals[:, 1]
        return (dist - self.offsets).max(axis=-1)


def random_shape(rng: np.random.Generator, size: float, kind: str | None = None) -> Shape:
    """A random shape of typical radius `size` (px)."""
    kind = kind or SHAPE_KINDS[rng.choice(4, p=[0.3, 0.3, 0.25, 0.15])]
    angle = rng.uniform(0, np.pi)
    if kind == "bar":
        thickness = max(0.6, size * rng.uniform(0.04, 0.15))
        return Shape(kind, size * rng.uniform(1.0, 3.0), thickness, angle)
    if kind == "polygon":
        k = int(rng.integers(3, 7))
        # evenly spread angles (every gap < 1.4·2π/3 < π): the origin is inside, each support
        # offset > 0, and the edge half-planes bound a region inside the vertices' box
        phi = (np.arange(k) + rng.uniform(-0.2, 0.2, k)) * (2 * np.pi / k)
        vert = np.stack([np.cos(phi), np.sin(phi)], 1) * size * rng.uniform(0.6, 1.0, (k, 1))
        edge = np.roll(vert, -1, 0) - vert
        normals = np.stack([edge[:, 1], -edge[:, 0]], 1)
        normals /= np.linalg.norm(normals, axis=1, keepdims=True) + 1e-12
        offsets = (normals * vert).sum(1)
        bounds = (vert[:, 0].min(), vert[:, 0].max(), vert[:, 1].min(), vert[:, 1].max())
        return Shape(kind, size, size, angle, normals, offsets, bounds)
    aspect = rng.uniform(0.35, 1.0)
    return Shape(kind, size, size * aspect, angle)


def _smooth_noise(rng: np.random.Generator, size: int, scale_px: float, amplitude: float):
    """Periodic low-frequency noise (random Fourier modes below 1/scale_px), std = amplitude."""
    kmax = max(1, int(size / scale_px))
    spec = np.zeros((size, size // 2 + 1), np.complex128)
    k = np.arange(-kmax, kmax + 1)
    ky, kx = np.meshgrid(k % size, np.arange(kmax + 1), indexing="ij")
    r = np.hypot(np.where(k[:, None] > size // 2, k[:, None] - size, k[:, None]), kx) + 1.0
    spec[ky, kx] = (rng.standard_normal(ky.shape) + 1j * rng.standard_normal(ky.shape)) / r ** 1.5
    field = np.fft.irfft2(spec, s=(size, size))
    return (field * (amplitude / (field.std() + 1e-12))).astype(np.float32)


def _paint(tex: np.ndarray, cx: float, cy: float, shape: Shape, value: float, blur: float,
           fill_rng: np.random.Generator) -> None:
    """Composite one antialiased shape onto the torus `tex` (in place), with an optional fill
    pattern (gradient or stripes) so large shapes carry inner edges too."""
    size = tex.shape[0]
    r = int(np.ceil(shape.radius + 2 * blur)) + 1
    ix = np.arange(int(cx) - r, int(cx) + r + 1)
    iy = np.arange(int(cy) - r, int(cy) + r + 1)
    u = (ix - cx).astype(np.float32)[None, :]
    v = (iy - cy).astype(np.float32)[:, None]
    alpha = np.clip(0.5 - shape.sd(u, v) / blur, 0.0, 1.0)
    fill = np.float32(value)
    pattern = fill_rng.random()
    if pattern < 0.2:  # linear gradient across the shape
        g = fill_rng.normal(0, 0.4, 2) / max(shape.radius, 1.0)
        fill = value + g[0] * u + g[1] * v
    elif pattern < 0.35 and shape.radius > 6:  # stripes: a square wave, soft edges
        period = fill_rng.uniform(4, max(5, shape.radius / 1.5))
        th = fill_rng.uniform(0, np.pi)
        phase = (np.cos(th) * u + np.sin(th) * v) * (2 * np.pi / period)
        fill = value + fill_rng.uniform(0.2, 0.6) * np.tanh(3 * np.sin(phase))
    rows, cols = np.ix_(iy % size, ix % size)
    patch = tex[rows, cols]
    tex[rows, cols] = patch + alpha * (fill - patch)


def structured_shape(rng: np.random.Generator, size: float, square: float) -> Shape:
    """A rectangle or a long bar of typical radius `size`, at `square` or square + π/2 (± 3°)."""
    kind = "rect" if rng.random() < 0.6 else "bar"
    shape = random_shape(rng, size, kind)
    angle = square + np.pi / 2 * rng.integers(2) + rng.normal(0.0, np.radians(3.0))
    if kind == "bar":  # lines run long: edges of rooms, poles, lane markings
        return replace(shape, a=shape.a * rng.uniform(1.5, 4.0), angle=angle)
    return replace(shape, angle=angle)


def dead_leaves(rng: np.random.Generator, size: int, *, density: float = 1.0, r_min: float = 2.0,
                r_max: float | None = None, contrast: float = 0.6,
                grain: float = 0.01, structured: bool = False) -> np.ndarray:
    """A periodic size×size log-intensity texture (float32, mean about 0).

    Shape radii follow a power law between r_min and r_max (density ∝ r^-2.5: many small shapes,
    a few large ones); values are Normal(0, contrast) in log units; edges are 0.6–2 px soft.
    `density` scales the number of shapes (≈ coverage of the texture area by shape discs).
    `structured`: man-made structure (facades, shelves, tiles, markings): only rectangles and long
    bars, squared to one orientation of the texture within a few degrees, so long straight edges of
    two directions dominate and their motion along themselves shows only at corners and ends."""
    r_max = r_max or size / 6
    tex = _smooth_noise(rng, size, size / 4, 0.3 * contrast)
    # inverse-CDF sampling of p(r) ∝ r^-2.5 on [r_min, r_max]
    lo, hi = r_min ** -1.5, r_max ** -1.5
    mean_area = np.pi * 3 * (r_max ** 0.5 - r_min ** 0.5) / (lo - hi)  # E[π r²]
    count = int(density * size * size / mean_area)
    radii = (lo - rng.random(count) * (lo - hi)) ** (-1 / 1.5)
    centres = rng.uniform(0, size, (count, 2))
    values = rng.normal(0.0, contrast, count)
    blurs = rng.uniform(0.6, 2.0, count)
    fill_rng = np.random.default_rng(rng.integers(2 ** 63))
    square = rng.uniform(0, np.pi / 2) if structured else 0.0  # (drawn only here: leaves keep seeds)
    for k in range(count):
        shape = structured_shape(rng, radii[k], square) if structured else random_shape(rng, radii[k])
        _paint(tex, centres[k, 0], centres[k, 1], shape, values[k], blurs[k], fill_rng)
    if grain > 0:
        tex += rng.normal(0, grain, tex.shape).astype(np.float32)
    return tex - np.float32(tex.mean())


@dataclass(frozen=True)
class Sprite:
    """A textured object centred on its origin: `texture` and `alpha` (coverage) are periodic
    rasters of the same size, the shape sitting at texel (0, 0) and wrapping to negative
    coordinates; the raster is large enough that wrapped copies never overlap the shape."""

    texture: np.ndarray
    alpha: np.ndarray
    shape: Shape


def rasterize(shape: Shape, size: int, blur: float) -> np.ndarray:
    """Antialiased coverage of `shape` on a size×size torus, origin at texel (0, 0)."""
    c = np.arange(size, dtype=np.float32)
    c = np.where(c < size // 2, c, c - size)
    return np.clip(0.5 - shape.sd(c[None, :], c[:, None]) / blur, 0.0, 1.0).astype(np.float32)


def random_sprite(rng: np.random.Generator, radius: float, contrast: float,
                  patch: Callable | None = None) -> Sprite:
    """An object of bounding radius about `radius` px with its own texture and brightness;
    `patch(rng, size, contrast)` gives that texture (default: dead leaves)."""
    kind = ("ellipse", "rect", "polygon")[rng.integers(3)]
    shape = random_shape(rng, radius, kind)
    size = 1 << int(np.ceil(np.log2(2 * shape.radius + 16)))  # margin: copies stay off-box
    if patch is not None:
        tex = patch(rng, size, 0.7 * contrast)
    else:
        tex = dead_leaves(rng, size, density=0.8, r_min=1.5, r_max=max(3.0, radius / 2),
                          contrast=0.7 * contrast)
    tex += np.float32(rng.choice([-1, 1]) * rng.uniform(0.4, 1.2) * contrast)
    return Sprite(tex, rasterize(shape, size, float(rng.uniform(0.6, 1.2))), shape)
