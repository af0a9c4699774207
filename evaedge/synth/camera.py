"""An event-camera model (in the spirit of ESIM/v2e), vectorised over pixels.

Each pixel keeps a reference log intensity; whenever the log intensity moves by its own contrast
threshold (ON and OFF thresholds drawn per pixel, mismatch like a real sensor) from the reference,
it fires, possibly several events in one render step. Event times are interpolated linearly
between the two render steps; during the refractory period after an event the pixel stays in
reset (its reference follows the signal, the event is lost). Background-activity noise events
arrive as a Poisson process, uniform over pixels; hot pixels (a random few, each with its own
rate around `hot_pixel_rate_hz` and one polarity) fire on their own, as on real sensors.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class CameraConfig:
    contrast: float = 0.2  # mean contrast threshold (log intensity)
    contrast_std: float = 0.03  # pixel-to-pixel mismatch (std of the threshold)
    refractory_us: float = 100.0
    noise_rate_hz: float = 0.1  # background events per pixel per second
    hot_pixel_fraction: float = 0.0  # share of pixels that fire on their own at a high rate
    hot_pixel_rate_hz: float = 100.0  # typical rate of a hot pixel (log-normal spread)


class EventCamera:
    """Stateful sensor: feed it successive log-intensity frames with `step`."""

    def __init__(self, log_frame: np.ndarray, t_us: float, config: CameraConfig,
                 rng: np.random.Generator):
        h, w = log_frame.shape
        self.config, self.rng, self.shape = config, rng, (h, w)
        lo = max(0.25 * config.contrast, 0.01)  # a threshold near 0 would fire every step
        self.c_on = np.maximum(rng.normal(config.contrast, config.contrast_std, h * w), lo)
        self.c_off = np.maximum(rng.normal(config.contrast, config.contrast_std, h * w), lo)
        self.c_on, self.c_off = self.c_on.astype(np.float32), self.c_off.astype(np.float32)
        self.neg_c_off = -self.c_off
        # a random start inside the dead band, so equal intensities do not fire in lockstep
        start = rng.uniform(-0.5, 0.5, h * w).astype(np.float32) * np.minimum(self.c_on, self.c_off)
        self.ref = log_frame.ravel().astype(np.float32) + start
        self.last_t_us = np.full(h * w, -np.inf)
        self.prev, self.t_us = log_frame.ravel().astype(np.float32), float(t_us)
        self._diff = np.empty(h * w, np.float32)
        self.hot_pix, self.hot_rate_hz, self.hot_pol = _hot_pixels(h * w, config, rng)

    def step(self, log_frame: np.ndarray, t_us: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Events between the previous frame and this one: (pixel index int64, t_us float64, p
        uint8), sorted by time."""
        cur = log_frame.ravel()
        d = np.subtract(cur, self.ref, out=self._diff)
        idx = np.flatnonzero((d >= self.c_on) | (d <= self.neg_c_off))
        pix, t, p = self._fire(idx, d[idx], cur[idx], t_us)
        pix, t, p = self._add_noise(pix, t, p, t_us)
        pix, t, p = self._add_hot(pix, t, p, t_us)
        self.prev, self.t_us = cur, float(t_us)  # the caller hands over a fresh frame
        order = np.argsort(t, kind="stable")
        return pix[order], t[order], p[order]

    def _fire(self, idx, d, cur, t_us):
        on = d > 0
        c = np.where(on, self.c_on[idx], self.c_off[idx])
        n = np.floor(np.abs(d) / c).astype(np.int64)
        sign = np.where(on, np.float32(1), np.float32(-1))
        prev, ref = self.prev[idx], self.ref[idx]
        span = cur - prev
        span = np.where(np.abs(span) < 1e-9, np.float32(1e-9), span)
        dt = t_us - self.t_us
        out_pix, out_t, out_p = [], [], []
        for i in range(1, int(n.max(initial=0)) + 1):  # i-th crossing of every firing pixel
            sel = np.flatnonzero(n >= i)
            level = ref[sel] + sign[sel] * i * c[sel]
            frac = np.clip((level - prev[sel]) / span[sel], 0.0, 1.0)
            t = self.t_us + frac.astype(np.float64) * dt
            px = idx[sel]
            ok = t >= self.last_t_us[px] + self.config.refractory_us
            px, t = px[ok], t[ok]
            self.last_t_us[px] = t
            out_pix.append(px), out_t.append(t), out_p.append(on[sel][ok].astype(np.uint8))
        self.ref[idx] = ref + sign * n * c
        if not out_pix:
            return np.zeros(0, np.int64), np.zeros(0), np.zeros(0, np.uint8)
        return np.concatenate(out_pix), np.concatenate(out_t), np.concatenate(out_p)

    def _add_noise(self, pix, t, p, t_us):
        h, w = self.shape
        lam = self.config.noise_rate_hz * h * w * (t_us - self.t_us) * 1e-6
        k = int(self.rng.poisson(lam)) if lam > 0 else 0
        if k == 0:
            return pix, t, p
        npix = self.rng.integers(0, h * w, k)
        nt = self.t_us + self.rng.random(k) * (t_us - self.t_us)
        npol = self.rng.integers(0, 2, k).astype(np.uint8)
        return np.concatenate([pix, npix]), np.concatenate([t, nt]), np.concatenate([p, npol])

    def _add_hot(self, pix, t, p, t_us):
        if not self.hot_pix.size:
            return pix, t, p
        counts = self.rng.poisson(self.hot_rate_hz * (t_us - self.t_us) * 1e-6)
        if not counts.any():
            return pix, t, p
        hp = np.repeat(self.hot_pix, counts)
        ht = self.t_us + self.rng.random(hp.size) * (t_us - self.t_us)
        return (np.concatenate([pix, hp]), np.concatenate([t, ht]),
                np.concatenate([p, np.repeat(self.hot_pol, counts)]))


def _hot_pixels(n: int, config: CameraConfig, rng: np.random.Generator):
    """(pixel index, rate Hz, polarity) of the hot pixels; none drawn (no rng use) when off."""
    k = int(round(config.hot_pixel_fraction * n))
    if k == 0:
        return np.zeros(0, np.int64), np.zeros(0), np.zeros(0, np.uint8)
    pix = rng.choice(n, k, replace=False).astype(np.int64)
    rate = config.hot_pixel_rate_hz * np.exp(rng.normal(0.0, 0.7, k))
    return pix, rate, rng.integers(0, 2, k).astype(np.uint8)
