"""A layered synthetic scene: rendering by inverse warping and exact forward flow with validity.

Layers are in depth order (0 = background, which covers the whole plane; the others are sprites).
Rendering samples each layer's rasters at the layer coordinates of every pixel (bilinear, periodic
wrap) and composites front over back (premultiplied alpha). Ground truth maps the surface point
seen at each pixel at the window start forward with the same closed-form motion; it is invalid
where that point is covered by a nearer layer at the bin centre, leaves the frame, or sits on an
antialiased sprite edge at the window start.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from evaedge.synth.motion import Pose, Trajectory
from evaedge.synth.scene import Sprite

_COVER, _CLEAR = 0.99, 0.01  # alpha above: opaque; below: transparent (for the validity mask)


class Texture:
    """Periodic size×size rasters (size a power of two), padded by one texel so that the
    bilinear neighbours of a wrapped texel are its +1/+row neighbours in the flat array."""

    def __init__(self, *rasters: np.ndarray):
        self.size = rasters[0].shape[0]
        self.flat = [np.pad(r.astype(np.float32), ((0, 1), (0, 1)), mode="wrap").ravel()
                     for r in rasters]

    def sample(self, ux: np.ndarray, uy: np.ndarray, channels=None) -> list[np.ndarray]:
        """Bilinear samples at float32 coordinates (ux, uy are overwritten)."""
        fx, fy = np.floor(ux), np.floor(uy)
        ux -= fx
        uy -= fy
        x0 = fx.astype(np.int64)
        x0 &= self.size - 1
        i = fy.astype(np.int64)
        i &= self.size - 1
        i *= self.size + 1
        i += x0  # top-left; +1 top-right, +size+1 bottom-left, +size+2 bottom-right
        stride = self.size + 1
        out = []
        for flat in (self.flat if channels is None else [self.flat[c] for c in channels]):
            top, bottom = _lerp(flat, i, 0, ux), _lerp(flat, i, stride, ux)
            bottom -= top
            bottom *= uy
            bottom += top
            out.append(bottom)
        return out


def _lerp(flat, i, offset, ax):
    left = np.take(flat, i + offset if offset else i)
    right = np.take(flat, i + (offset + 1))
    right -= left
    right *= ax
    right += left
    return right


def _coords(pose: Pose, xs: np.ndarray, ys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Layer coordinates u = ai x + c over the grid xs [1,w] × ys [h,1] (float32)."""
    (a00, a01), (a10, a11) = pose.ai.astype(np.float32)
    c0, c1 = pose.c.astype(np.float32)
    return (a00 * xs + c0) + a01 * ys, (a10 * xs + c1) + a11 * ys


@dataclass
class Layer:
    texture: np.ndarray  # periodic log-intensity texture
    trajectory: Trajectory
    sprite: Sprite | None = None  # None: the background (covers everything)


class Scene:
    """Layers over an H×W frame; times are seconds from the recording start."""

    def __init__(self, layers: list[Layer], height: int, width: int):
        self.layers, self.height, self.width = layers, height, width
        self.xs = np.arange(width, dtype=np.float32)[None, :]
        self.ys = np.arange(height, dtype=np.float32)[:, None]
        bg = layers[0]
        self._fast = bg.trajectory.pure_translation
        self._bg = Texture(bg.texture)
        if self._fast:  # a wrapped copy so every H+1 × W+1 window is one contiguous slice
            self._padded = np.pad(bg.texture, ((0, height + 1), (0, width + 1)), mode="wrap")
        # sprites: premultiplied intensity and coverage, sampled together
        self._sprites = [Texture(l.sprite.alpha * l.texture, l.sprite.alpha) for l in layers[1:]]
        # a box around each sprite's coverage (antialiasing + bilinear reach: 2 texels)
        self._corners = [l.sprite.shape.corners(2.0) for l in layers[1:]]

    def poses(self, t_s: float) -> list[Pose]:
        return [layer.trajectory.pose(t_s) for layer in self.layers]

    # ---- rendering ----
    def render(self, t_s: float) -> np.ndarray:
        """Log intensity [H,W] float32 at time t_s."""
        poses = self.poses(t_s)
        frame = self._background(poses[0])
        for k in range(1, len(self.layers)):
            box = self._box(k, poses[k])
            if box is not None:
                y0, y1, x0, x1 = box
                ux, uy = _coords(poses[k], self.xs[:, x0:x1], self.ys[y0:y1])
                paint, alpha = self._sprites[k - 1].sample(ux, uy)
                under = frame[y0:y1, x0:x1]
                alpha *= under
                under += paint
                under -= alpha  # under·(1 − α) + α·texture
        return frame

    def render_points(self, t_s: float, px: np.ndarray, py: np.ndarray) -> np.ndarray:
        """Log intensity at arbitrary image points (the continuous scene that `render` samples
        at pixel centres); for checks of the ground truth."""
        poses = self.poses(t_s)
        out = self._bg.sample(*self._points(poses[0], px, py))[0]
        for k in range(1, len(self.layers)):
            near = self._near(k, poses[k], px, py)  # the sprite rasters are periodic
            paint, alpha = self._sprites[k - 1].sample(*self._points(poses[k], px[near], py[near]))
            out[near] += paint - alpha * out[near]
        return out

    def _extent(self, k: int, pose: Pose) -> tuple[float, float, float, float]:
        """Image-space bounds (x0, x1, y0, y1) of sprite k's coverage."""
        pts = self._corners[k - 1] @ pose.a.T + pose.b
        return pts[:, 0].min(), pts[:, 0].max(), pts[:, 1].min(), pts[:, 1].max()

    def _near(self, k: int, pose: Pose, px, py) -> np.ndarray:
        """Indices of the points inside sprite k's bounds."""
        x0, x1, y0, y1 = self._extent(k, pose)
        return np.flatnonzero((px >= x0) & (px <= x1) & (py >= y0) & (py <= y1))

    @staticmethod
    def _points(pose: Pose, px, py):
        ux = pose.ai[0, 0] * px + pose.ai[0, 1] * py + pose.c[0]
        uy = pose.ai[1, 0] * px + pose.ai[1, 1] * py + pose.c[1]
        return ux.astype(np.float32), uy.astype(np.float32)

    def _background(self, pose: Pose) -> np.ndarray:
        if not self._fast:
            return self._bg.sample(*_coords(pose, self.xs, self.ys))[0]
        size = self.layers[0].texture.shape[0]
        ox, oy = -pose.b[0], -pose.b[1]  # u = x - b
        ix, iy = int(np.floor(ox)), int(np.floor(oy))
        ax, ay = np.float32(ox - ix), np.float32(oy - iy)
        x0, y0 = ix % size, iy % size
        win = self._padded[y0:y0 + self.height + 1, x0:x0 + self.width + 1]
        rows = win[:, 1:] - win[:, :-1]  # separable bilinear
        rows *= ax
        rows += win[:, :-1]
        out = rows[1:] - rows[:-1]
        out *= ay
        out += rows[:-1]
        return out

    def _box(self, k: int, pose: Pose):
        """Pixel bounding box (y0, y1, x0, x1) of sprite k, or None if off-frame."""
        fx0, fx1, fy0, fy1 = self._extent(k, pose)
        x0, x1 = max(0, math.floor(fx0)), min(self.width, math.ceil(fx1) + 1)
        y0, y1 = max(0, math.floor(fy0)), min(self.height, math.ceil(fy1) + 1)
        return None if x0 >= x1 or y0 >= y1 else (y0, y1, x0, x1)

    # ---- ground truth ----
    def alpha_maps(self, poses: list[Pose]) -> list[np.ndarray]:
        """Full-frame coverage of every sprite (index k-1 for layer k)."""
        maps = []
        for k in range(1, len(self.layers)):
            full = np.zeros((self.height, self.width), np.float32)
            box = self._box(k, poses[k])
            if box is not None:
                y0, y1, x0, x1 = box
                ux, uy = _coords(poses[k], self.xs[:, x0:x1], self.ys[y0:y1])
                full[y0:y1, x0:x1] = self._sprites[k - 1].sample(ux, uy, channels=[1])[0]
            maps.append(full)
        return maps

    def alpha_at(self, k: int, pose: Pose, px: np.ndarray, py: np.ndarray) -> np.ndarray:
        """Coverage of sprite k at image points (px, py) (float64, 1-D)."""
        near = self._near(k, pose, px, py)
        alpha = np.zeros(px.shape, np.float32)
        if near.size:
            ux, uy = self._points(pose, px[near], py[near])
            alpha[near] = self._sprites[k - 1].sample(ux, uy, channels=[1])[0]
        return alpha

    def window(self, t_start_s: float) -> "WindowFlow":
        return WindowFlow(self, t_start_s)


class WindowFlow:
    """The surface seen at window start, mapped forward exactly to any later time."""

    def __init__(self, scene: Scene, t_start_s: float):
        self.scene = scene
        h, w = scene.height, scene.width
        self.poses = poses = scene.poses(t_start_s)
        top = np.zeros(h * w, np.int64)
        edge = np.zeros(h * w, bool)
        for k, alpha in enumerate(scene.alpha_maps(poses), start=1):
            alpha = alpha.ravel()
            cover = alpha >= 0.5
            top[cover] = k
            edge = np.where(cover, alpha < _COVER, edge | (alpha > _CLEAR))
        self.edge = edge
        ys, xs = np.divmod(np.arange(h * w), w)
        self.groups = []  # per visible layer: (k, flat pixel index or None = all, x, y, u, v)
        for k in np.unique(top):
            sel = None if k == 0 else np.flatnonzero(top == k)
            x, y = (xs, ys) if sel is None else (xs[sel], ys[sel])
            x, y = x.astype(np.float64), y.astype(np.float64)
            ai, c = poses[k].ai, poses[k].c
            self.groups.append((int(k), sel, x, y, ai[0, 0] * x + ai[0, 1] * y + c[0],
                                ai[1, 0] * x + ai[1, 1] * y + c[1]))

    def at(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        """(flow [2,H,W] float32 px, valid [H,W] bool) from the window start to t_s.
        Background pixels are computed densely first; sprite pixels overwrite theirs."""
        scene = self.scene
        h, w = scene.height, scene.width
        poses = scene.poses(t_s)
        flow = np.zeros((2, h * w), np.float32)
        valid = np.zeros(h * w, bool)
        for k, sel, x, y, u, v in self.groups:
            a, b = poses[k].a, poses[k].b
            px, py = a[0, 0] * u + a[0, 1] * v + b[0], a[1, 0] * u + a[1, 1] * v + b[1]
            ok = (px >= 0) & (px <= w - 1) & (py >= 0) & (py <= h - 1)
            for above in range(k + 1, len(scene.layers)):
                near = self._candidates(above, poses, px, py) if sel is None else None
                if near is None:
                    ok &= scene.alpha_at(above, poses[above], px, py) <= _CLEAR
                elif near.size:
                    ok[near] &= scene.alpha_at(above, poses[above], px[near], py[near]) <= _CLEAR
            if sel is None:
                flow[0], flow[1] = px - x, py - y
                valid[:] = ok
            else:
                flow[0, sel], flow[1, sel] = px - x, py - y
                valid[sel] = ok
        valid &= ~self.edge
        return flow.reshape(2, h, w), valid.reshape(h, w)

    def _candidates(self, k: int, poses, px, py) -> np.ndarray:
        """For the full-frame background group: the start pixels whose point can lie under
        sprite k now (the preimage of its bounds, a grid slice), instead of testing them all."""
        scene, h, w = self.scene, self.scene.height, self.scene.width
        x0, x1, y0, y1 = scene._extent(k, poses[k])
        corners = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])
        start = (corners @ poses[0].ai.T + poses[0].c) @ self.poses[0].a.T + self.poses[0].b
        gx0, gy0 = np.floor(start.min(axis=0)).astype(int) - 1
        gx1, gy1 = np.ceil(start.max(axis=0)).astype(int) + 2
        gx0, gy0, gx1, gy1 = max(gx0, 0), max(gy0, 0), min(gx1, w), min(gy1, h)
        if gx0 >= gx1 or gy0 >= gy1:
            return np.zeros(0, np.int64)
        idx = (np.arange(gy0, gy1)[:, None] * w + np.arange(gx0, gx1)[None, :]).ravel()
        return idx[scene._near(k, poses[k], px[idx], py[idx])]

