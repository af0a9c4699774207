"""Motion models for synthetic scenes: each layer moves by an affine map that is a closed-form
function of time, so rendering (inverse warp) and ground-truth flow (forward map) are exact.

A layer point u (texture/object coordinates) is seen at image position
    x(t) = s(t) R(θ(t)) (u − anchor) + pivot + d(t),
with d(t) (px), θ(t) (rad) and log s(t) each a `Path`: a0 + a1·t + Σ amp·(sin(ω t + φ) − sin φ)
(t in seconds from the recording start). Sines give accelerating, turning trajectories whose
intermediate flows are not a linear interpolation of the final flow; they stay bounded for long
recordings (only the a1·t drift grows).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

MOTIONS = ("linear", "curved", "rotation", "mixed", "objects", "shake")
# "objects": a still camera (the background does not move, so it only gives noise events) and
# a few large textured objects moving in front of it — what a fixed camera sees in the real world
# "shake": camera shake (handheld, drone, rough road) — translation and rotation oscillating at
# several frequencies in 5..30 Hz, so the motion reverses inside a 50 ms window
SHAKE_HZ = (5.0, 30.0)


@dataclass(frozen=True)
class Path:
    """value(t) = offset + rate·t + Σ amp·(sin(ω t + φ) − sin φ); arrays broadcast over dims."""

    offset: np.ndarray
    rate: np.ndarray
    amp: np.ndarray = field(default_factory=lambda: np.zeros((0, 1)))  # [K, D]
    omega: np.ndarray = field(default_factory=lambda: np.zeros((0, 1)))  # [K, D] rad/s
    phase: np.ndarray = field(default_factory=lambda: np.zeros((0, 1)))  # [K, D]

    def __call__(self, t_s: float) -> np.ndarray:
        value = self.offset + self.rate * t_s
        if self.amp.size:
            value = value + (self.amp * (np.sin(self.omega * t_s + self.phase)
                                         - np.sin(self.phase))).sum(axis=0)
        return value

    @property
    def is_constant(self) -> bool:
        return not np.any(self.rate) and not np.any(self.amp)

    @classmethod
    def fixed(cls, value, dims: int = 1) -> "Path":
        return cls(np.broadcast_to(np.asarray(value, float), (dims,)).copy(), np.zeros(dims))


@dataclass(frozen=True)
class Pose:
    """A layer's affine map at one time: x = a u + b, u = ai x + c; scale = image px per unit."""

    a: np.ndarray
    b: np.ndarray
    ai: np.ndarray
    c: np.ndarray
    scale: float


@dataclass(frozen=True)
class Trajectory:
    """Affine pose of a layer over time: image x = A(t) u + b(t)."""

    anchor: np.ndarray  # [2] layer point at the pivot when d = 0
    pivot: np.ndarray  # [2] image point
    shift: Path  # d(t), 2 dims, px
    angle: Path = field(default_factory=lambda: Path.fixed(0.0))
    log_scale: Path = field(default_factory=lambda: Path.fixed(0.0))

    @property
    def pure_translation(self) -> bool:
        """A(t) == identity for all t: the renderer can use its fast shifted-slice path."""
        return (self.angle.is_constant and self.log_scale.is_constant
                and self.angle(0.0)[0] == 0.0 and self.log_scale(0.0)[0] == 0.0)

    def pose(self, t_s: float) -> "Pose":
        """The map at t_s, with its inverse in closed form (a similarity: s·R(θ))."""
        th, s = float(self.angle(t_s)[0]), math.exp(float(self.log_scale(t_s)[0]))
        cos, sin = math.cos(th), math.sin(th)
        a = np.array([[s * cos, -s * sin], [s * sin, s * cos]])
        ai = np.array([[cos / s, sin / s], [-sin / s, cos / s]])
        b = self.pivot + self.shift(t_s) - a @ self.anchor
        return Pose(a, b, ai, -ai @ b, s)


def _waves(rng, n: int, dims: int, omega_range, speed: float) -> tuple[np.ndarray, ...]:
    """n sine terms per dim whose peak speeds amp·ω add up to about `speed` (units/s)."""
    omega = rng.uniform(*omega_range, (n, dims))
    share = rng.dirichlet(np.ones(n), dims).T if n > 1 else np.ones((1, dims))
    amp = speed * share / omega * rng.choice([-1.0, 1.0], (n, dims))
    return amp, omega, rng.uniform(0, 2 * np.pi, (n, dims))


def _direction(rng) -> np.ndarray:
    a = rng.uniform(0, 2 * np.pi)
    return np.array([np.cos(a), np.sin(a)])


def linear_shift(rng, speed_px_s: float) -> Path:
    """Constant velocity, |v| uniform in [0.3, 1] × speed."""
    return Path(np.zeros(2), _direction(rng) * speed_px_s * rng.uniform(0.3, 1.0))


def curved_shift(rng, speed_px_s: float, omega_range=(8.0, 30.0)) -> Path:
    """A drift plus two fast sines per axis: velocity turns by radians within 100 ms."""
    drift = _direction(rng) * speed_px_s * rng.uniform(0.0, 0.5)
    amp, omega, phase = _waves(rng, 2, 2, omega_range, speed_px_s * rng.uniform(0.4, 0.7))
    return Path(np.zeros(2), drift, amp, omega, phase)


def rotation_trajectory(rng, height: int, width: int, anchor, speed_px_s: float) -> Trajectory:
    """Camera rotation and zoom about a point near the image centre (plus a slow drift)."""
    pivot = np.array([width, height]) * (0.5 + rng.uniform(-0.2, 0.2, 2))
    reach = float(np.hypot(width, height)) * 0.6  # distance of a far pixel from the pivot
    spin = speed_px_s / reach * rng.uniform(0.3, 0.8) * rng.choice([-1, 1])
    a_amp, a_om, a_ph = _waves(rng, 1, 1, (4.0, 15.0), speed_px_s / reach * rng.uniform(0.1, 0.4))
    z_amp, z_om, z_ph = _waves(rng, 1, 1, (3.0, 12.0), speed_px_s / reach * rng.uniform(0.2, 0.5))
    shift = Path(np.zeros(2), _direction(rng) * speed_px_s * rng.uniform(0.0, 0.15))
    return Trajectory(np.asarray(anchor, float), pivot, shift,
                      Path(np.zeros(1), np.array([spin]), a_amp, a_om, a_ph),
                      Path(np.zeros(1), np.zeros(1), z_amp, z_om, z_ph))


def object_trajectory(rng, height: int, width: int, speed_px_s: float,
                      spin_scale: float = 1.0) -> Trajectory:
    """An object wandering over the frame (slow large sines) along a wiggly, turning path,
    spinning (rates × spin_scale) and breathing a little; its origin starts somewhere in the frame."""
    start = rng.uniform([0.1 * width, 0.1 * height], [0.9 * width, 0.9 * height])
    wander = np.array([width, height]) * rng.uniform(0.15, 0.35, 2)
    w_om = rng.uniform(0.4, 1.5, (1, 2))
    w_amp = (wander * rng.choice([-1, 1], 2))[None, :]
    f_amp, f_om, f_ph = _waves(rng, 1, 2, (8.0, 25.0), speed_px_s * rng.uniform(0.2, 0.5))
    amp = np.concatenate([w_amp, f_amp])
    omega = np.concatenate([np.minimum(w_om, speed_px_s * 0.6 / wander), f_om])
    phase = np.concatenate([rng.uniform(0, 2 * np.pi, (1, 2)), f_ph])
    spin = Path(np.array([rng.uniform(0, 2 * np.pi)]), np.array([rng.normal(0, 1.0) * spin_scale]),
                *_waves(rng, 1, 1, (3.0, 10.0), rng.uniform(0.0, 2.0) * spin_scale))
    breathe = Path(np.zeros(1), np.zeros(1), *_waves(rng, 1, 1, (2.0, 8.0), rng.uniform(0.0, 0.6)))
    return Trajectory(np.zeros(2), start, Path(np.zeros(2), np.zeros(2), amp, omega, phase),
                      spin, breathe)


def shake_trajectory(rng, height: int, width: int, anchor, speed_px_s: float) -> Trajectory:
    """Camera shake: translation (three sines per axis) and rotation (two sines) at 5..30 Hz about a
    point near the centre, over an optional slow drift. The first, dominant translation wave is
    at 12..30 Hz (a half period ≤ 42 ms), so the image moves several px and turns back inside a
    50 ms window; peak shake speeds are 1.5..3 × speed_px_s."""
    lo, hi = (2 * np.pi * f for f in SHAKE_HZ)
    omega = np.concatenate([rng.uniform(2 * np.pi * 12.0, hi, (1, 2)), rng.uniform(lo, hi, (2, 2))])
    share = rng.dirichlet([3.0, 1.0, 1.0], 2).T  # [3, 2]: the fast wave carries most of the speed
    peak = speed_px_s * rng.uniform(1.5, 3.0)
    amp = peak * share / omega * rng.choice([-1.0, 1.0], (3, 2))
    phase = rng.uniform(0, 2 * np.pi, (3, 2))
    drift = _direction(rng) * speed_px_s * rng.uniform(0.0, 0.3) if rng.random() < 0.5 else np.zeros(2)
    pivot = np.array([width, height]) * (0.5 + rng.uniform(-0.15, 0.15, 2))
    reach = float(np.hypot(width, height)) * 0.6  # distance of a far pixel from the pivot
    roll = _waves(rng, 2, 1, (lo, hi), peak / reach * rng.uniform(0.1, 0.5))
    return Trajectory(np.asarray(anchor, float), pivot, Path(np.zeros(2), drift, amp, omega, phase),
                      Path(np.zeros(1), np.zeros(1), *roll))
