"""Self-supervised, time-dense contrast-maximisation loss (torch): flow learnt from events alone.

For a window of N bins (t_j = t0 + j·τ) the model gives F_j = F(t0 → t_j), j = 1..N-1 (F_0 = 0).
An event at time t in (t_{k-1}, t_k] is moved back to t0 along the model's own piecewise-linear
trajectory, x0 = x − F(t)(x) with F(t) = F_{k-1} + (t − t_{k-1})/τ · (F_k − F_{k-1}), so every
bin's flow is judged on the events it covers and a motion that turns inside the window (shake)
is scored by its true path, not by a straight line to the final flow (the paper's "time-dense"
claim, and the sequential warping of Paredes-Vallés et al. 2023, "Taming contrast maximization").
For each bin j the events in [t0, t_j] form two images of warped events, per polarity, splatted
bilinearly (differentiable in the positions), one at each reference time: warped to t0, and warped
on to t_j (x0 + F_j(x)). The score of an image is the mean squared gradient magnitude of the image
blurred by σ = 1 px (Shiba et al. 2022; `measure="variance"` scores its variance instead); the loss
is the zero-flow score over the model's score. Why not the squared average-timestamp image of Zhu
et al. 2019 / Hagenaars et al. 2021: on 50 ms windows of textured scenes every pixel sees events
all through the window, its mean timestamp is ≈ 0.5 whatever the warp, and the true flow scored no
better than zero flow. Gradient magnitude rewards collapsing events onto few pixels; the second
reference time (collapsing at t0 spreads them at t_j), the ratio and the smoothness term guard
against it. Events are dithered uniformly inside their pixel (the zero-flow image too), so a
sub-pixel warp is not scored worse than a whole-pixel one. Further guards:
- events that leave the frame under either warp are left out (of both the warped and the zero-flow
  image, Paredes-Vallés 2023), so pushing events out of view earns nothing;
- each bin's score is divided by the same score with zero flow on the same events (detached):
  1.0 is "no better than standing still", and bins with many or few events weigh alike;
- a Charbonnier smoothness term on the flows' spatial differences (Hagenaars 2021).
The flow is read at the event's own pixel (not at its unknown t0 position): exact for a
translation, a small error for rotation/zoom over one window.

Batched: events come padded to [B, E] with a mask; cap E per window (20-40 k) for speed.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F

EPS = 1e-9


@dataclass
class EventBatch:
    """Padded events of B windows: pixel x, y [B,E] (long), time since the window start in units of
    τ (float, 0..N-1), polarity 0/1 (long) and a mask of real entries."""

    x: torch.Tensor
    y: torch.Tensor
    t: torch.Tensor
    p: torch.Tensor
    mask: torch.Tensor

    @classmethod
    def from_lists(cls, windows, tau_us: int) -> "EventBatch":
        """windows: [(x, y, t_us_from_window_start, p)] numpy arrays, one tuple per window."""
        size = max(1, max(len(w[0]) for w in windows))
        b = len(windows)
        x = torch.zeros(b, size, dtype=torch.long)
        y, p = torch.zeros_like(x), torch.zeros_like(x)
        t = torch.zeros(b, size)
        mask = torch.zeros(b, size, dtype=torch.bool)
        for k, (xs, ys, ts, ps) in enumerate(windows):
            n = len(xs)
            x[k, :n] = torch.as_tensor(xs.astype("int64"))
            y[k, :n] = torch.as_tensor(ys.astype("int64"))
            p[k, :n] = torch.as_tensor(ps.astype("int64"))
            t[k, :n] = torch.as_tensor(ts.astype("float64") / tau_us, dtype=torch.float32)
            mask[k, :n] = True
        return cls(x, y, t, p, mask)

    def to(self, device) -> "EventBatch":
        return EventBatch(*(v.to(device, non_blocking=True) for v in (self.x, self.y, self.t, self.p, self.mask)))


def contrast_loss(flows: torch.Tensor, events: EventBatch, measure: str = "gradient",
                  jitter: bool = True, scored_bins: int = 0, sigma: float = 1.0) -> torch.Tensor:
    """Mean over windows and bins j = 1..N-1 of zero-flow score / warped score of the model's
    flows [B,N,2,H,W] (flows[:,0] = 0, pixels): 1 for zero flow, < 1 when the warp sharpens.
    scored_bins > 0: score only that many bins per call (the last and a random draw of the others),
    to save time; every bin's flow still shapes the t0 image of the bins scored after it."""
    b, n, _, h, w = flows.shape
    ev = events
    pix = ev.y * w + ev.x  # [B,E]
    flat = flows.reshape(b, n, 2, h * w)
    at_event = torch.gather(flat, 3, pix[:, None, None, :].expand(b, n, 2, pix.shape[1]))  # [B,N,2,E]
    seg = ev.t.ceil().long().clamp(1, n - 1)  # event in (t_{k-1}, t_k]: k
    frac = (ev.t - (seg - 1)).clamp(0.0, 1.0)[:, None]  # [B,1,E]
    f_lo = torch.gather(at_event, 1, (seg - 1)[:, None, None, :].expand(b, 1, 2, -1))[:, 0]
    f_hi = torch.gather(at_event, 1, seg[:, None, None, :].expand(b, 1, 2, -1))[:, 0]
    f_t = f_lo + frac * (f_hi - f_lo)  # [B,2,E] displacement t0 -> t of the event's pixel
    # dither each event uniformly inside its pixel: the zero-flow image then splits its votes like
    # any sub-pixel warp does, so the score has no pull towards whole-pixel (and zero) flows
    ex = ev.x + torch.rand(ev.x.shape, device=flows.device) - 0.5 if jitter else ev.x.to(flows.dtype)
    ey = ev.y + torch.rand(ev.y.shape, device=flows.device) - 0.5 if jitter else ev.y.to(flows.dtype)
    xf, yf = ex - f_t[:, 0], ey - f_t[:, 1]  # at t0: [B,E]
    bins = _scored(n, scored_bins, flows.device)  # j values scored, [J]
    xb = xf[:, None] + at_event[:, bins, 0]  # at t_j: [B,J,E]
    yb = yf[:, None] + at_event[:, bins, 1]
    with torch.no_grad():  # an event that leaves the frame under any warp is left out of all images
        keep = ev.mask & _inside(xf, yf, h, w) & _inside(xb, yb, h, w).all(dim=1)
        kept = _cumulative(ex, ey, seg, ev.p, keep.to(flows.dtype), n, h, w)[:, bins - 1]
        base = _sharpness(kept, measure, sigma)
        total = _cumulative(ex, ey, seg, ev.p, ev.mask.to(flows.dtype), n, h, w)[:, bins - 1]
        share = kept.sum(dim=(2, 3, 4)) / total.sum(dim=(2, 3, 4)).clamp(min=EPS)  # [B,J]
    fwd = _cumulative(xf, yf, seg, ev.p, keep.to(flows.dtype), n, h, w)[:, bins - 1]
    in_bin = keep[:, None] & (seg[:, None] <= bins[None, :, None])
    bwd = _splat(xb, yb, ev.p, in_bin, h, w)
    score = (_sharpness(fwd, measure, sigma) + _sharpness(bwd, measure, sigma)) / 2
    ratio = base / score.clamp(min=EPS)
    # events lost at the border count as standing still (ratio 1): pushing them out earns nothing
    ratio = torch.where(base > 0, share * ratio + (1 - share), torch.ones_like(ratio))
    return ratio.mean()


def _scored(n: int, count: int, device) -> torch.Tensor:
    """Bin indices to score: all of 1..N-1, or `count` of them including the last (sorted)."""
    if count <= 0 or count >= n - 1:
        return torch.arange(1, n, device=device)
    others = torch.randperm(n - 2, device=device)[:count - 1] + 1
    return torch.cat([others.sort().values, torch.tensor([n - 1], device=device)])


def _cumulative(xw, yw, seg, p, weight, n: int, h: int, w: int) -> torch.Tensor:
    """Images [B,N-1,2,H,W] whose j-th holds the events of bins 1..j (each splatted once)."""
    b = xw.shape[0]
    per_bin = _splat_into(xw, yw, (seg - 1) * 2 + p, weight, b * (n - 1) * 2, (n - 1) * 2, h, w)
    return per_bin.view(b, n - 1, 2, h, w).cumsum(dim=1)


def smoothness_loss(flows: torch.Tensor, eps: float = 1e-3) -> torch.Tensor:
    """Charbonnier penalty on the spatial differences of every bin's flow [B,N,2,H,W] (px/px)."""
    dx = flows[..., :, 1:] - flows[..., :, :-1]
    dy = flows[..., 1:, :] - flows[..., :-1, :]
    return (torch.sqrt(dx * dx + eps * eps).mean() + torch.sqrt(dy * dy + eps * eps).mean()) / 2


def selfsup_loss(flows: torch.Tensor, events: EventBatch, smooth_weight: float = 0.1,
                 scored_bins: int = 0) -> torch.Tensor:
    """The training objective: contrast_loss + smooth_weight · smoothness_loss."""
    return (contrast_loss(flows, events, scored_bins=scored_bins)
            + smooth_weight * smoothness_loss(flows[:, 1:]))


def _inside(x: torch.Tensor, y: torch.Tensor, h: int, w: int) -> torch.Tensor:
    return (x >= 0) & (x <= w - 1) & (y >= 0) & (y <= h - 1)


def _splat(xw, yw, p, keep, h: int, w: int) -> torch.Tensor:
    """Per-polarity images of warped events [B,J,2,H,W] from xw, yw, keep [B,J,E] and p [B,E]."""
    b, jj, e = xw.shape
    plane = torch.arange(jj, device=xw.device).view(1, jj, 1) * 2 + p[:, None, :]
    image = _splat_into(xw.reshape(b, -1), yw.reshape(b, -1), plane.expand(b, jj, e).reshape(b, -1),
                        keep.to(xw.dtype).reshape(b, -1), b * jj * 2, jj * 2, h, w)
    return image.view(b, jj, 2, h, w)


def _splat_into(xw, yw, plane, weight, planes: int, per_window: int, h: int, w: int) -> torch.Tensor:
    """Bilinear votes of points xw, yw [B,M] (weights [B,M]) into image `plane` [B,M] of their
    window: [planes, H, W] flat, differentiable in the positions; corners outside are dropped."""
    b = xw.shape[0]
    x0, y0 = torch.floor(xw), torch.floor(yw)
    fx, fy = xw - x0, yw - y0
    x0, y0 = x0.long(), y0.long()
    base = (torch.arange(b, device=xw.device).view(b, 1) * per_window + plane) * (h * w)
    image = xw.new_zeros(planes * h * w)
    for dx, wx in ((0, 1 - fx), (1, fx)):
        for dy, wy in ((0, 1 - fy), (1, fy)):
            cx, cy = x0 + dx, y0 + dy
            ok = (cx >= 0) & (cx < w) & (cy >= 0) & (cy < h)
            wt = (wx * wy * weight * ok.to(xw.dtype)).reshape(-1)
            idx = (base + cy.clamp(0, h - 1) * w + cx.clamp(0, w - 1)).reshape(-1)
            image = image.index_add(0, idx, wt)
    return image.view(planes, h, w)


def _blur(image: torch.Tensor, sigma: float = 1.0) -> torch.Tensor:
    """Gaussian blur of [B,J,2,H,W] (separable, 5 taps, zero border): a vote that lands exactly on
    a pixel centre must not look sharper than one split over four (Gallego et al. 2018)."""
    taps = torch.arange(-2, 3, dtype=image.dtype, device=image.device)
    kernel = torch.exp(-0.5 * (taps / sigma) ** 2)
    kernel = kernel / kernel.sum()
    shape = image.shape
    flat = image.reshape(-1, 1, shape[-2], shape[-1])
    flat = F.conv2d(flat, kernel.view(1, 1, 1, 5), padding=(0, 2))
    flat = F.conv2d(flat, kernel.view(1, 1, 5, 1), padding=(2, 0))
    return flat.view(shape)


def _sharpness(image: torch.Tensor, measure: str, sigma: float = 1.0) -> torch.Tensor:
    """[B,J,2,H,W] -> [B,J]: mean squared gradient magnitude (central differences) or variance of
    the blurred image, summed over the polarities."""
    image = _blur(image, sigma)
    if measure == "variance":
        return image.var(dim=(-2, -1)).sum(dim=-1)
    gx = image[..., :, 2:] - image[..., :, :-2]
    gy = image[..., 2:, :] - image[..., :-2, :]
    return ((gx * gx).mean(dim=(-2, -1)) + (gy * gy).mean(dim=(-2, -1))).sum(dim=-1)
