"""Unified Voxel Grid (EVA-Flow eq. 2): batch and streaming builders that give identical bins.

Bin j is centred at t_j = t0 + j·τ and takes every event with t_j − τ < t < t_j + τ, weighted by
the triangle 1 − |t − t_j|/τ; polarity p ∈ {0, 1} enters as s = −1/+1 (any p > 0 counts as ON).

The arithmetic, exactly (the C runtime reproduces it bit for bit):

1. d = t − t0 (int64 µs); j = floor(d / τ) (floor division, also for d < 0); r = d − j·τ ∈ [0, τ).
   The event lies between the centres t_j and t_{j+1}: it adds s·(τ − r) to bin j and s·r to bin
   j + 1 (r = 0 gives bin j + 1 nothing, matching the open support). Events with j < −1 or beyond
   the last bin fall outside every support.
2. Spatial weight q: integer coordinates go to their pixel with q = 1. Float (rectified)
   coordinates are splatted bilinearly with quantised weights: x0 = floor(x), qx = rint((x − x0)·256)
   (round half to even, in float32; multiplication by 256 is exact), corner weights
   (256 − qx, qx) × (256 − qy, qy), q = qx_w·qy_w / 65536; corners outside the image are dropped.
3. Each pixel accumulates A = Σ s·q·(τ − r or r) in float64. Every term is an integer (integer
   coordinates) or a multiple of 2^−16 (float coordinates), so every partial sum is exact while
   |A| < 2^53 (2^37 for float coordinates): the sum does not depend on the order of the events, and
   any chunking of a stream gives the same A as one batch call.
4. The bin value is float32(A / τ), the division done in float64 (C: `(float)(A / (double)tau)`).

Normalisation (`normalize_bin`, per bin, causal): over the n non-zero entries v,
mean = (Σ v)/n and var = (Σ (v − mean)²)/n, std = sqrt(var), all in float64; each non-zero entry
becomes float32((v − mean)/std), or float32(v − mean) if std == 0; zeros stay zero. Each Σ runs over
the row-major flat array in 64 interleaved lanes: lane l (l = 0..63) adds the terms of the flat
indices i ≡ l (mod 64) in increasing i, zeros adding nothing, and the lanes are then added in order
l = 0, 1, ..., 63 (C, runtime/src/uvg.c `lane_sum`: `double lane[64] = {0}`, `lane[i & 63] += v[i]`
over the bin copied unpadded and zero-filled to a multiple of 64, then `s += lane[l]` for
l = 0..63). `window` applies the same formula over the whole N×H×W window, flat index over all
three axes (batch only, offline comparison: it needs every bin before the first is usable).

Streaming: a bin j is emitted as soon as an event with t >= t_j + τ has arrived (`push`), or time
is declared to have passed (`advance_to`); `flush` emits the rest up to the last event.
"""

from __future__ import annotations

import math

import numpy as np

NORMALIZATIONS = ("none", "bin", "window")
SUBPIXEL = 256  # float coordinates: bilinear weights quantised to 1/256 pixel


# -- the shared kernel ---------------------------------------------------------------------------

def _split_time(t_us: np.ndarray, t0_us: int, tau_us: int) -> tuple[np.ndarray, np.ndarray]:
    """(j, r): the bin centre at or before each event and the µs since it."""
    d = t_us - np.int64(t0_us)
    j = d // tau_us
    return j, d - j * tau_us


def _is_integer(x, y) -> bool:
    return x.dtype.kind in "iu" and y.dtype.kind in "iu"  # np.issubdtype(.., np.integer), 20x cheaper


def spatial_check(x, y, height: int, width: int) -> None:
    """Integer coordinates must lie on the sensor (float ones may fall off: corners are dropped)."""
    if not (_is_integer(x, y) and x.size):
        return
    if int(x.max()) >= width or int(y.max()) >= height or (  # unsigned ones cannot be negative
            x.dtype.kind == "i" and int(x.min()) < 0) or (y.dtype.kind == "i" and int(y.min()) < 0):
        raise off_sensor(height, width)


def check_lengths(x: np.ndarray, y: np.ndarray, t_us: np.ndarray, p: np.ndarray) -> None:
    """A chunk's four arrays must be 1-D and of one length (C reads them by the length of t)."""
    shapes = [a.shape for a in (x, y, t_us, p)]
    if any(len(s) != 1 for s in shapes) or len({s[0] for s in shapes}) != 1:
        raise ValueError(f"x, y, t_us and p must be 1-D arrays of one length, got shapes "
                         f"{', '.join(str(list(s)) for s in shapes)}")


def off_sensor(height: int, width: int) -> ValueError:
    """The error for a chunk with integer coordinates off the sensor."""
    return ValueError(f"event coordinates outside the {width}x{height} sensor")


def _spatial_terms(x, y, height: int, width: int, check: bool = True):
    """[(flat pixel index, weight or None)]: one term for integer coordinates, four for float."""
    x, y = np.asarray(x), np.asarray(y)
    if check:
        spatial_check(x, y, height, width)
    if _is_integer(x, y):
        pix = np.multiply(y, width, dtype=np.int64)
        pix += x
        return [(pix, None)]
    return _bilinear_terms(x.astype(np.float32), y.astype(np.float32), height, width)


def _bilinear_terms(x: np.ndarray, y: np.ndarray, height: int, width: int):
    x0, y0 = np.floor(x), np.floor(y)
    qx = np.rint((x - x0) * np.float32(SUBPIXEL)).astype(np.int64)
    qy = np.rint((y - y0) * np.float32(SUBPIXEL)).astype(np.int64)
    x0, y0 = x0.astype(np.int64), y0.astype(np.int64)
    terms = []
    for dx, wx in ((0, SUBPIXEL - qx), (1, qx)):
        for dy, wy in ((0, SUBPIXEL - qy), (1, qy)):
            xc, yc = x0 + dx, y0 + dy
            inside = (xc >= 0) & (xc < width) & (yc >= 0) & (yc < height)
            q = np.where(inside, (wx * wy).astype(np.float64) / SUBPIXEL ** 2, 0.0)
            terms.append((np.where(inside, yc * width + xc, 0), q))
    return terms


def _accumulate(slot: np.ndarray, r: np.ndarray, x, y, p, *, tau_us: int, height: int,
                width: int, slots: int) -> np.ndarray:
    """A contributions, float64 [slots + 1, H·W]: an event in `slot` gives s·q·(τ − r) to that slot
    and s·q·r to the next. slot must lie in [0, slots)."""
    hw = height * width
    size = (slots + 1) * hw
    acc = np.zeros(size, np.float64)
    base = slot * hw
    sign = (np.asarray(p) > 0) * 2.0 - 1.0
    w_hi = r * sign  # float64: r < τ is exact
    w_lo = tau_us * sign - w_hi
    for pix, q in _spatial_terms(x, y, height, width):
        flat = base + pix
        lo, hi = (w_lo, w_hi) if q is None else (w_lo * q, w_hi * q)
        acc += np.bincount(flat, lo, size)
        acc[hw:] += np.bincount(flat, hi, size - hw)
    return acc.reshape(slots + 1, hw)


# -- normalisation -------------------------------------------------------------------------------

LANES = 64  # normalisation sums: 64 interleaved float64 lanes (fast in numpy, SIMD-friendly in C)
SPARSE_FRACTION = 4  # streaming: a bin with events on at most 1/4 of its pixels is built sparsely


def _lane_sum(v: np.ndarray) -> float:
    """Σ v in float64 as documented: lane l sums v[i] for i ≡ l (mod 64) in index order, then the
    64 lanes are added in order. Reducing axis 0 of a [-1, 64] view runs exactly that way (np.sum
    over a flat array is pairwise instead, which a C loop would not match)."""
    pad = (-v.size) % LANES
    if pad:
        v = np.concatenate([v, np.zeros(pad, v.dtype)])
    return _lane_total(v.reshape(-1, LANES).sum(axis=0, dtype=np.float64))


def _lane_total(lanes) -> float:
    total = 0.0
    for lane in np.asarray(lanes, np.float64).tolist():
        total += lane
    return total


def _normalize_sparse(pix: np.ndarray, values: np.ndarray) -> np.ndarray:
    """normalize_bin's values for the non-zero `values` at sorted flat indices `pix` (the rest of
    the bin zero): np.bincount adds each lane's terms in index order, as the dense lane sum does,
    and the zeros it leaves out add nothing there."""
    n = values.size
    if n == 0:
        return values
    lane = pix & (LANES - 1)
    mean = _lane_total(np.bincount(lane, values, LANES)) / n
    dev = np.subtract(values, mean, dtype=np.float64)
    std = math.sqrt(_lane_total(np.bincount(lane, dev * dev, LANES)) / n)
    # float64 divide, then round; (v - mean)/std is never -0.0 here (v == mean gives +0.0)
    return np.divide(dev, std if std > 0 else 1.0, out=np.empty(n, np.float32), casting="unsafe")


def normalize_bin(b: np.ndarray) -> np.ndarray:
    """Mean/std normalisation over the non-zero entries (zeros stay zero); see the module notes."""
    b = np.asarray(b, np.float32)
    out = np.empty(b.shape, np.float32)
    _normalize_into(b.ravel(), out.reshape(-1))
    return out


def _normalize_into(flat: np.ndarray, out: np.ndarray, dev=None, sq=None) -> None:
    """normalize_bin on a flat float32 array into `out`; dev/sq: optional float64 scratch."""
    nonzero = flat != 0
    n = int(np.count_nonzero(nonzero))
    if n == 0:
        out[:] = 0.0
        return
    dev = np.subtract(flat, _lane_sum(flat) / n, out=dev, dtype=np.float64)
    sq = np.multiply(dev, dev, out=sq)
    sq *= nonzero  # branch-free masking (boolean indexing is several times slower here)
    std = float(np.sqrt(_lane_sum(sq) / n))
    np.divide(dev, std if std > 0 else 1.0, out=out, casting="unsafe")  # float64, then round
    out *= nonzero
    out += 0.0  # masking leaves -0.0 where the mean was positive; zeros stay +0.0


def _normalize(bins: np.ndarray, mode: str) -> np.ndarray:
    if mode == "none":
        return bins
    if mode == "window":
        return normalize_bin(bins)
    return np.stack([normalize_bin(b) for b in bins]) if len(bins) else bins


def _check_args(tau_us: int, height: int, width: int, normalize: str, allowed=NORMALIZATIONS):
    if int(tau_us) <= 0:
        raise ValueError(f"tau_us must be positive, got {tau_us}")
    if height <= 0 or width <= 0:
        raise ValueError(f"bad sensor size {width}x{height}")
    if normalize not in allowed:
        raise ValueError(f"normalize must be one of {', '.join(allowed)}, got {normalize!r}")


# -- batch ---------------------------------------------------------------------------------------

def unified_voxel_grid(x, y, t_us, p, *, t0_us: int, tau_us: int, bins: int, height: int,
                       width: int, normalize: str = "bin") -> np.ndarray:
    """float32 [bins, H, W]: bin j centred at t0 + j·τ with support (t_j − τ, t_j + τ).

    Events need not be sorted; those outside every support are ignored."""
    _check_args(tau_us, height, width, normalize)
    if bins < 1:
        raise ValueError(f"bins must be >= 1, got {bins}")
    j, r = _split_time(np.asarray(t_us, np.int64), t0_us, tau_us)
    keep = (j >= -1) & (j < bins)
    if not keep.all():
        x, y, p, j, r = (np.asarray(a)[keep] for a in (x, y, p, j, r))
    # slot k holds bin k - 1; slot 0 (bin -1) and slot bins + 1 (bin `bins`) are dropped
    acc = _accumulate(j + 1, r, x, y, p, tau_us=tau_us, height=height, width=width,
                      slots=bins + 1)
    grid = (acc[1:bins + 1] / float(tau_us)).astype(np.float32).reshape(bins, height, width)
    return _normalize(grid, normalize)


def voxel_grid(x, y, t_us, p, *, bins: int, height: int, width: int, t0_us: int | None = None,
               t1_us: int | None = None, normalize: str = "none") -> np.ndarray:
    """Classic voxel grid (Zhu et al. 2019), float32 [bins, H, W], for comparison with UVG.

    t* = (B − 1)(t − t0)/(t1 − t0) (t0/t1 default to the first/last event), linear in time between
    the two nearest bins and, for float coordinates, bilinear in space. The first and last bins get
    half the temporal support of the others: the asymmetry UVG removes."""
    _check_args(1, height, width, normalize)
    t = np.asarray(t_us, np.int64)
    if t.size == 0:
        return np.zeros((bins, height, width), np.float32)
    t0 = int(t.min()) if t0_us is None else int(t0_us)
    t1 = int(t.max()) if t1_us is None else int(t1_us)
    keep = (t >= t0) & (t <= t1)
    x, y, p, t = (np.asarray(a)[keep] for a in (x, y, p, t))
    tn = (bins - 1) * (t - t0) / max(t1 - t0, 1)
    j = np.minimum(np.floor(tn).astype(np.int64), bins - 1)
    frac = tn - j
    sign = (np.asarray(p) > 0) * 2.0 - 1.0
    hw = height * width
    grid = np.zeros((bins + 1) * hw, np.float64)
    for pix, q in _spatial_terms(x, y, height, width):
        w = sign if q is None else sign * q
        grid += np.bincount(j * hw + pix, w * (1 - frac), grid.size)
        grid[hw:] += np.bincount(j * hw + pix, w * frac, grid.size - hw)
    out = grid[:bins * hw].astype(np.float32).reshape(bins, height, width)
    return _normalize(out, normalize)


# -- streaming -----------------------------------------------------------------------------------

def first_bin_at_or_after(t_us: int, t0_us: int, tau_us: int) -> int:
    """Index of the first bin whose centre t0 + j·τ is at or after t_us."""
    return -(-(int(t_us) - t0_us) // tau_us)


def check_late_events(t_us: np.ndarray, next_bin: int, next_bin_t_us: int, t0_us: int,
                      tau_us: int) -> None:
    """A stream's events would be lost if they fell in the support of a bin already emitted."""
    if next_bin == 0 or int(t_us.min()) >= next_bin_t_us:
        return
    late = (t_us > t0_us - tau_us) & (t_us < next_bin_t_us)
    if late.any():
        raise ValueError(f"event at {int(t_us[late][0])} µs arrived after bin "
                         f"{next_bin - 1} was emitted (events must be in time order)")


def checked_events(stream, x, y, t_us, p):
    """A push's events as arrays, checked against `stream` (sensor size, bins already emitted) and
    in time order (a push may be unsorted), or None for an empty push: the prologue of every
    streaming builder's push (UVGStream, uvg_native.NativeUVGStream)."""
    t_us = np.asarray(t_us, np.int64)
    if t_us.size == 0:
        return None
    x, y, p = np.asarray(x), np.asarray(y), np.asarray(p)
    check_lengths(x, y, t_us, p)
    spatial_check(x, y, stream.height, stream.width)
    check_late_events(t_us, stream._next, stream.next_bin_t_us, stream.t0_us, stream.tau_us)
    if t_us.size > 1 and (t_us[1:] < t_us[:-1]).any():
        order = np.argsort(t_us, kind="stable")
        x, y, t_us, p = x[order], y[order], t_us[order], p[order]
    return x, y, t_us, p


_SIGN = np.array([-1.0, 1.0])  # polarity p (clipped to 0/1, so any p > 0 is ON) -> s


class UVGStream:
    """The numpy builder (evaedge.native.uvg_native has the C one behind the same calls): builds UVG bins
    from a time-ordered event stream, emitting each as soon as it is complete.

    `push` returns [(t_j, bin float32 [H, W])] for every bin j (global index 0, 1, ... from t0) whose
    support has closed: an event with t >= t_j + τ arrived. `advance_to(t_us)` says the sensor was
    quiet until t_us (emits bins with t_j + τ <= t_us); `flush()` ends the stream (emits the bins
    whose centre t_j <= the last event seen). Bins equal `unified_voxel_grid` for any chunking.
    Events older than an emitted bin's support raise ValueError: they would be lost.

    How it stays fast: a push is cut into runs of events between two bin centres (searchsorted on
    the sorted times, no per-event division); before each run, the bins its first event closes are
    emitted, so only bins j and j + 1 are ever open and two float64 accumulators suffice. Events go
    straight into them with np.add.at: a push costs time in proportion to its events; the H·W work
    of a bin is done once, when it is emitted.
    """

    builder = "numpy"

    def __init__(self, t0_us: int, tau_us: int, height: int, width: int, normalize: str = "bin"):
        _check_args(tau_us, height, width, normalize, allowed=("none", "bin"))
        self.t0_us, self.tau_us = int(t0_us), int(tau_us)
        self.height, self.width = int(height), int(width)
        self.normalize = normalize
        self._hw = self.height * self.width
        self._acc = np.zeros((2, self._hw), np.float64)  # bin j's partial A in row j & 1
        # per row: the flat pixels that got terms (with repeats), None once they are too many
        self._touched: list[list | None] = [[], []]
        self._touched_n = [0, 0]
        self._scratch = (np.empty(self._hw, np.float32), np.empty(self._hw), np.empty(self._hw))
        self._next = 0  # index of the next bin to emit
        self._drop_before = 0  # bins with a lower index are cleared instead of emitted
        self._last_t_us: int | None = None

    @property
    def next_bin_t_us(self) -> int:
        """Centre of the next bin to be emitted."""
        return self.t0_us + self._next * self.tau_us

    def drop_until(self, t_us: int) -> None:
        """Bins centred before t_us are discarded when they close, not built: a live consumer that
        fell behind skips them (the bins from t_us on are exactly what they would have been)."""
        self._drop_before = max(self._drop_before, first_bin_at_or_after(t_us, self.t0_us, self.tau_us))

    def push(self, x, y, t_us, p) -> list[tuple[int, np.ndarray]]:
        events = checked_events(self, x, y, t_us, p)
        if events is None:
            return []
        x, y, t_us, p = events
        out = []
        # events at or before t0 - τ lie outside every support
        lo = int(np.searchsorted(t_us, self.t0_us - self.tau_us, side="right"))
        while lo < t_us.size:
            out += self._emit_ready(int(t_us[lo]))
            j = (int(t_us[lo]) - self.t0_us) // self.tau_us
            t_j = self.t0_us + j * self.tau_us
            hi = int(np.searchsorted(t_us, t_j + self.tau_us, side="left"))
            self._add_run(x[lo:hi], y[lo:hi], t_us[lo:hi], p[lo:hi], j, t_j)
            lo = hi
        return out + self._emit_ready(int(t_us[-1]))

    def advance_to(self, t_us: int) -> list[tuple[int, np.ndarray]]:
        """Time has reached t_us with no further events before it."""
        return self._emit_while(lambda t_j: t_j + self.tau_us <= t_us)

    def flush(self) -> list[tuple[int, np.ndarray]]:
        """End of stream: the remaining bins whose centre is at or before the last event."""
        return self._emit_while(lambda t_j: self._last_t_us is not None and t_j <= self._last_t_us)

    def _emit_ready(self, t_us: int) -> list[tuple[int, np.ndarray]]:
        """An event at t_us arrived: emit the bins it closes (t_j + τ <= t_us)."""
        self._last_t_us = t_us if self._last_t_us is None else max(self._last_t_us, t_us)
        return self._emit_while(lambda t_j: t_j + self.tau_us <= self._last_t_us)

    def _add_run(self, x, y, t_us, p, j: int, t_j: int) -> None:
        """Events with t_j <= t < t_j + τ: s·q·(τ − r) into bin j, s·q·r into bin j + 1."""
        r = np.subtract(t_us, t_j, dtype=np.float64)
        sign = np.take(_SIGN, p, mode="clip")
        w_hi = np.multiply(r, sign, out=r)
        w_lo = np.multiply(sign, float(self.tau_us), out=sign)
        w_lo -= w_hi
        for pix, q in _spatial_terms(x, y, self.height, self.width, check=False):
            lo, hi = (w_lo, w_hi) if q is None else (w_lo * q, w_hi * q)
            if j >= 0:  # bin -1 does not exist
                np.add.at(self._acc[j & 1], pix, lo)
                self._note_touched(j & 1, pix)
            np.add.at(self._acc[(j + 1) & 1], pix, hi)
            self._note_touched((j + 1) & 1, pix)

    def _take_bin(self, row: int) -> np.ndarray:
        """The finished bin from accumulator `row` (float64 divide, then round), which is cleared.
        Only the pixels that got events are read when they are few (the fixed cost of a bin is
        then an allocation of zeros and a sort of its events' pixels); the same values either way."""
        pix = self._touched_pixels(row)
        if pix is None:
            return self._take_dense(self._acc[row])
        acc = self._acc[row]
        values = np.divide(acc[pix], float(self.tau_us), out=np.empty(pix.size, np.float32),
                           casting="unsafe")
        acc[pix] = 0.0
        b = np.zeros(self._hw, np.float32)
        if self.normalize == "bin":
            keep = values != 0  # a pixel whose events cancelled is a zero
            if not keep.all():
                pix, values = pix[keep], values[keep]
            values = _normalize_sparse(pix, values)
        b[pix] = values
        return b.reshape(self.height, self.width)

    def _note_touched(self, row: int, pix: np.ndarray) -> None:
        touched = self._touched[row]
        if touched is None:
            return
        touched.append(pix)
        self._touched_n[row] += pix.size
        if self._touched_n[row] > self._hw // SPARSE_FRACTION:
            self._touched[row] = None  # a dense bin: built over every pixel

    def _touched_pixels(self, row: int) -> np.ndarray | None:
        """The sorted distinct pixels of row's events (the order the lane sums need), or None for a
        dense bin; forgets them."""
        touched = self._touched[row]
        self._touched[row], self._touched_n[row] = [], 0
        if touched is None:
            return None
        if not touched:
            return np.zeros(0, np.int64)
        # np.sort then a neighbour test: np.unique is many times slower here (numpy 2.4)
        pix = np.sort(np.concatenate(touched) if len(touched) > 1 else touched[0])
        return pix[np.concatenate(([True], pix[1:] != pix[:-1]))]

    def _clear(self, row: int) -> None:
        pix = self._touched_pixels(row)
        if pix is None:
            self._acc[row] = 0.0
        else:
            self._acc[row, pix] = 0.0

    def _take_dense(self, slot: np.ndarray) -> np.ndarray:
        """_take_bin over every pixel (a bin where most pixels got events)."""
        b = np.empty(self._hw, np.float32)
        raw, dev, sq = self._scratch
        np.divide(slot, float(self.tau_us), out=raw if self.normalize == "bin" else b,
                  casting="unsafe")
        slot[:] = 0.0
        if self.normalize == "bin":
            _normalize_into(raw, b, dev, sq)
        return b.reshape(self.height, self.width)

    def _emit_while(self, ready) -> list[tuple[int, np.ndarray]]:
        out = []
        while ready(self.next_bin_t_us):
            if self._next < self._drop_before:
                self._clear(self._next & 1)
            else:
                out.append((self.next_bin_t_us, self._take_bin(self._next & 1)))
            self._next += 1
        return out
