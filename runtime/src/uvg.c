/* The streaming Unified Voxel Grid builder: the arithmetic of evaedge/uvg.py, bit for bit.
 *
 * An event at t with j = floor((t - t0)/tau), r = t - t0 - j*tau adds s*(tau - r) to bin j and
 * s*r to bin j+1 (s = -1/+1). These are integers, so the sums are exact and do not depend on the
 * order of the events; a bin's value is (float)(A / tau) with A as a double.
 * Only bins j (the next to emit) and j+1 are open at any time: an event with t >= t_j + tau closes
 * bin j first, so two interleaved accumulators suffice and the hot loop divides nothing.
 * Memory is what limits the event loop (events hit random pixels), so A lives in int16 pairs
 * (4 bytes a pixel: a 640x480 pair of bins stays in L2); a sum that would leave int16 goes whole
 * into a double side buffer and the pixel onto a short list, and emitting adds the two back:
 * the same exact A as Python's float64 sums, whatever tau (beyond 32767 us every event takes the
 * side path: exact, slower).
 * Normalisation, as evaedge.uvg.normalize_bin: mean and population variance over the non-zero
 * pixels, each sum in double over the row-major flat index i in 64 interleaved lanes (lane i & 63
 * adds its terms in increasing i, zeros adding nothing), then the lanes added in order 0..63.
 */
#define _DEFAULT_SOURCE /* posix_memalign, madvise */
#include <math.h>
#include <stdlib.h>
#include <string.h>
#include <sys/mman.h>

#include "internal.h"

#define MAX_TAU_US (INT64_C(1) << 30) /* one term s*(tau - r) must fit an int32 */
#define LANES 64                       /* normalisation sums: interleaved double lanes */
#define PREFETCH 24                    /* events ahead: covers a cache miss at ~150 Mev/s */

static size_t pixels(const ee_uvg *u) { return (size_t)u->height * (size_t)u->width; }

/* The accumulators on 2 MiB-aligned memory with a transparent-huge-page hint: events hit random
 * pixels, and huge pages spare the TLB misses (the hint is harmless where it is not honoured). */
static void *alloc_zeroed(size_t bytes) {
  const size_t huge = (size_t)2 << 20;
  void *p = NULL;
  if (bytes < huge) return calloc(1, bytes);
  size_t rounded = (bytes + huge - 1) & ~(huge - 1);
  if (posix_memalign(&p, huge, rounded)) return NULL;
#ifdef MADV_HUGEPAGE
  madvise(p, rounded, MADV_HUGEPAGE);
#endif
  memset(p, 0, rounded);
  return p;
}

/* The sparse emission's limit, in events per slot (each event touches at most one pixel): n, one
 * event per pixel (~63% of the pixels hit when they are uniform), by default. Measured at 346x260
 * (uniform events, tau = 5 ms, one loaded 2 GHz core): sparse ~90 us a bin at 10k events, about
 * half the dense path's time up to ~1 event per pixel, on a par at ~2. EVAEDGE_UVG_SPARSE_MAX
 * overrides it (tests, tuning: -1 never, a large value always; both paths give the same bins). */
static int64_t sparse_max(size_t n) {
  const char *env = getenv("EVAEDGE_UVG_SPARSE_MAX");
  if (env && *env) {
    char *end;
    const long long v = strtoll(env, &end, 10);
    if (!*end) return v < 0 ? -1 : (int64_t)v;
  }
  return (int64_t)n;
}

evaedge_status ee_uvg_init(ee_uvg *u, int64_t t0_us, int64_t tau_us, int32_t h, int32_t w, int normalize) {
  memset(u, 0, sizeof *u);
  if (tau_us <= 0 || tau_us > MAX_TAU_US)
    return ee_fail(EVAEDGE_ERR_ARGUMENT, "tau_us must be in 1..%lld, got %lld", (long long)MAX_TAU_US,
                   (long long)tau_us);
  if (h <= 0 || w <= 0 || h > 65536 || w > 65536)
    return ee_fail(EVAEDGE_ERR_ARGUMENT, "bad sensor size %dx%d (WxH)", w, h);
  if (normalize != EVAEDGE_NORMALIZE_BIN && normalize != EVAEDGE_NORMALIZE_NONE)
    return ee_fail(EVAEDGE_ERR_ARGUMENT, "unknown normalize mode %d", normalize);
  u->height = h, u->width = w;
  const size_t n = pixels(u);
  u->acc = alloc_zeroed(2 * n * sizeof *u->acc);
  u->wide = calloc(2 * n, sizeof *u->wide); /* pages nobody touches cost nothing */
  u->listed = calloc(n, 1);
  u->list[0] = malloc(n * sizeof *u->list[0]);
  u->list[1] = malloc(n * sizeof *u->list[1]);
  u->flat = calloc((n + LANES - 1) / LANES * LANES, sizeof *u->flat); /* the tail stays zero */
  u->nz = malloc((n + 8) * sizeof *u->nz); /* touched_pixels writes up to 7 past the end */
  u->words = (n + 63) / 64;
  u->touched = calloc(2 * u->words, sizeof *u->touched);
  if (!u->touched || !u->acc || !u->wide || !u->listed || !u->list[0] || !u->list[1] || !u->flat || !u->nz) {
    ee_uvg_free(u);
    return ee_fail(EVAEDGE_ERR_MEMORY, "out of memory for a %dx%d UVG builder", w, h);
  }
  u->tau_us = tau_us;
  u->normalize = normalize;
  u->sparse_max = sparse_max(n);
  u->dirty = 1;
  ee_uvg_restart(u, t0_us);
  return EVAEDGE_OK;
}

void ee_uvg_free(ee_uvg *u) {
  free(u->acc), free(u->wide), free(u->listed), free(u->list[0]), free(u->list[1]), free(u->flat);
  free(u->nz), free(u->touched);
  u->acc = NULL, u->wide = NULL, u->listed = NULL, u->list[0] = u->list[1] = NULL, u->flat = NULL;
  u->nz = NULL, u->touched = NULL;
}

/* Slot `slot`'s side-buffer pixels back to zero (after emitting them or to start over). */
static void clear_list(ee_uvg *u, size_t slot) {
  for (size_t k = 0; k < u->list_len[slot]; k++) {
    const uint32_t p = u->list[slot][k];
    u->wide[2 * (size_t)p + slot] = 0.0;
    u->listed[p] &= (uint8_t)~(1u << slot);
  }
  u->list_len[slot] = 0;
}

void ee_uvg_restart(ee_uvg *u, int64_t t0_us) {
  if (u->dirty) {
    memset(u->acc, 0, 2 * pixels(u) * sizeof *u->acc);
    memset(u->touched, 0, 2 * u->words * sizeof *u->touched);
  }
  clear_list(u, 0);
  clear_list(u, 1);
  u->dirty = 0;
  u->events[0] = u->events[1] = 0;
  u->t0_us = t0_us;
  u->t_next_us = t0_us;
  u->next = 0;
  u->have_last = 0;
}

/* A sum that left int16: it goes into the side buffer, the pixel onto the slot's list. */
static void add_wide(ee_uvg *u, size_t p, size_t slot, int32_t v) {
  u->wide[2 * p + slot] += (double)v;
  if (!(u->listed[p] & (1u << slot))) {
    u->listed[p] |= (uint8_t)(1u << slot);
    u->list[slot][u->list_len[slot]++] = (uint32_t)p;
  }
}

/* Adds v0 to slot s and v1 to the other at pixel p (v0, v1 already include the old values). */
static void store_wide(ee_uvg *u, size_t p, size_t s, int32_t v0, int32_t v1) {
  int16_t *a = u->acc + 2 * p;
  if ((uint32_t)(v0 + 32768) > 65535u) add_wide(u, p, s, v0), v0 = 0;
  if ((uint32_t)(v1 + 32768) > 65535u) add_wide(u, p, s ^ 1, v1), v1 = 0;
  a[s] = (int16_t)v0;
  a[s ^ 1] = (int16_t)v1;
}

/* The usual case's arithmetic, for an event whose sums leave int16. */
static void add_wide_event(ee_uvg *u, uint32_t x, uint32_t y, uint8_t p, int64_t r) {
  const size_t px = (size_t)y * u->width + x, s = (size_t)(u->next & 1);
  const int32_t sign = p ? 1 : -1, ri = (int32_t)r;
  int16_t *a = u->acc + 2 * px;
  store_wide(u, px, s, a[s] + sign * ((int32_t)u->tau_us - ri), a[s ^ 1] + sign * ri);
  u->touched[s * u->words + (px >> 6)] |= UINT64_C(1) << (px & 63);
  u->events[0]++, u->events[1]++;
  u->dirty = 1;
}

/* An event before the next bin's centre: bin 0 takes (t0 - tau, t0); after bin 0 was emitted such
 * an event would be lost, which evaedge.uvg.UVGStream refuses too. Returns 0 on an error. */
static int add_early(ee_uvg *u, uint32_t x, uint32_t y, uint8_t p, int64_t t, int64_t r,
                     evaedge_status *status) {
  if (u->next > 0) {
    if (t <= u->t0_us - u->tau_us) return 1; /* before every bin's support: ignored */
    *status = ee_fail(EVAEDGE_ERR_EVENTS, "event at %lld us arrived after bin %lld was emitted (events "
                      "must be in time order)", (long long)t, (long long)(u->next - 1));
    return 0;
  }
  if (r <= -u->tau_us) return 1;
  if (x >= (uint32_t)u->width || y >= (uint32_t)u->height) {
    *status = ee_fail(EVAEDGE_ERR_EVENTS, "event at (%u, %u) outside the %dx%d sensor", x, y, u->width, u->height);
    return 0;
  }
  const size_t px = (size_t)y * u->width + x, s = (size_t)(u->next & 1);
  int16_t *a = u->acc + 2 * px;
  store_wide(u, px, s, a[s] + (p ? 1 : -1) * (int32_t)(r + u->tau_us), a[s ^ 1]);
  u->touched[(s ^ 1) * u->words + (px >> 6)] |= UINT64_C(1) << (px & 63); /* period -1 */
  u->events[s]++;
  u->dirty = 1;
  return 1;
}

/* s for each polarity byte: 0 is OFF (-1), anything else ON (+1), as evaedge.uvg (p > 0). */
#define ONES4 1, 1, 1, 1
#define ONES16 ONES4, ONES4, ONES4, ONES4
static const int32_t SIGN[] = {-1, 1, 1, 1, ONES4, ONES4, ONES4, ONES16, ONES16, ONES16, ONES16, ONES16,
                                  ONES16, ONES16, ONES16, ONES16, ONES16, ONES16, ONES16, ONES16, ONES16,
                                  ONES16};
_Static_assert(sizeof SIGN == 256 * sizeof SIGN[0], "one sign per polarity byte");

/* The event arrays, offset so that the hot loop counts a negative index up to zero: one register
 * fewer than comparing with an end (the loop needs every one it can get). */
typedef struct run_arrays {
  const uint16_t *x, *y;
  const int64_t *t;
  const uint8_t *p;
} run_arrays;

/* Event k of a run; 0 when it is not the usual case (or its sums leave int16). */
static inline __attribute__((always_inline)) int add_one(
    int16_t *acc, uint64_t *touched, run_arrays e, ptrdiff_t k, uint64_t W, uint64_t H, uint64_t tau,
    uint64_t tj, uint64_t *prev, uint64_t max_gap, const int check, const int slot) {
  const int64_t t = e.t[k];
  const uint64_t r = (uint64_t)t - tj; /* wraps below t_j: one unsigned test for both ends */
  if (check && (uint64_t)t - *prev > max_gap) return 0; /* backwards wraps too */
  const uint64_t x = e.x[k], y = e.y[k]; /* 64-bit throughout: W serves the test and the index */
  if ((r >= tau) | ((int64_t)((x - W) & (y - H)) >= 0)) return 0; /* both negative: inside */
  /* s*(tau - r) to bin j, s*r to bin j+1; s from a table: polarity is random, no branch */
  const int32_t s = SIGN[e.p[k]], ri = (int32_t)r;
  const uint64_t px = y * W + x;
  int16_t *a = acc + 2 * px;
  const int32_t v0 = a[slot] + s * ((int32_t)tau - ri), v1 = a[slot ^ 1] + s * ri;
  if (((uint32_t)(v0 + 32768) | (uint32_t)(v1 + 32768)) > 65535u) return 0; /* leaves int16 */
  a[slot] = (int16_t)v0;
  a[slot ^ 1] = (int16_t)v1;
  touched[px >> 6] |= UINT64_C(1) << (px & 63); /* this period's bitmap */
  if (check) *prev = (uint64_t)t;
  return 1;
}

static run_arrays arrays_at(const evaedge_events *ev, size_t end) {
  return (run_arrays){ev->x + end, ev->y + end, ev->t_us + end, ev->p + end};
}

/* The usual case, t_j <= t < t_j + tau, over ev[i..] until an event that is not. `check` (a
 * constant at each call site) adds the stream's jump test; there gap->prev_t_us is set (the first
 * event of a segment is its own predecessor). `slot` (constant too) is bin j's slot, j & 1. Few
 * live values and no calls, so that the loop stays in registers; add_events handles whatever
 * stops it. The pixels are random: each event asks for the cache line of the one PREFETCH ahead. */
static inline __attribute__((always_inline)) size_t add_run(
    ee_uvg *u, const evaedge_events *ev, size_t i, int64_t *last_t_us, ee_gap_check *gap,
    const int check, const int slot) {
  const size_t n = ev->count, ahead = n > PREFETCH ? n - PREFETCH : 0;
  const uint64_t W = (uint64_t)u->width, H = (uint64_t)u->height;
  const uint64_t tau = (uint64_t)u->tau_us, tj = (uint64_t)u->t_next_us;
  int16_t *acc = u->acc;
  uint64_t *touched = u->touched + (size_t)slot * u->words; /* period j's bitmap: j & 1, as the slot */
  uint64_t prev = check ? (uint64_t)gap->prev_t_us : 0;
  const uint64_t max_gap = check ? (uint64_t)gap->max_gap_us : 0;
  const size_t start = i;
  if (i < ahead) {
    const run_arrays e = arrays_at(ev, ahead);
    ptrdiff_t k = (ptrdiff_t)i - (ptrdiff_t)ahead;
    for (; k < 0; k++) {
      const uint64_t ahead_px = e.y[k + PREFETCH] * W + e.x[k + PREFETCH];
      __builtin_prefetch(acc + 2 * ahead_px, 1, 1);
      __builtin_prefetch(touched + (ahead_px >> 6), 1, 1);
      if (!add_one(acc, touched, e, k, W, H, tau, tj, &prev, max_gap, check, slot)) break;
    }
    i = (size_t)((ptrdiff_t)ahead + k);
    if (k < 0) goto done;
  }
  {
    const run_arrays e = arrays_at(ev, n);
    ptrdiff_t k = (ptrdiff_t)i - (ptrdiff_t)n;
    for (; k < 0; k++)
      if (!add_one(acc, touched, e, k, W, H, tau, tj, &prev, max_gap, check, slot)) break;
    i = (size_t)((ptrdiff_t)n + k);
  }
done:
  if (i > start) { /* times do not decrease: the run's last event is its latest */
    u->dirty = 1;
    *last_t_us = ev->t_us[i - 1] > *last_t_us ? ev->t_us[i - 1] : *last_t_us;
    if (check) gap->prev_t_us = (int64_t)prev;
  }
  return i;
}

/* One out-of-line copy per (check, slot), so that each loop gets the registers to itself. */
#define RUN_VARIANT(name, check, slot)                                                              \
  static __attribute__((noinline)) size_t name(ee_uvg *u, const evaedge_events *ev, size_t i,     \
                                               int64_t *last, ee_gap_check *gap) {                 \
    return add_run(u, ev, i, last, gap, check, slot);                                             \
  }
RUN_VARIANT(run_plain0, 0, 0)
RUN_VARIANT(run_plain1, 0, 1)
RUN_VARIANT(run_checked0, 1, 0)
RUN_VARIANT(run_checked1, 1, 1)

static size_t run(ee_uvg *u, const evaedge_events *ev, size_t i, int64_t *last, ee_gap_check *gap) {
  if (gap) return (u->next & 1) ? run_checked1(u, ev, i, last, gap) : run_checked0(u, ev, i, last, gap);
  return (u->next & 1) ? run_plain1(u, ev, i, last, gap) : run_plain0(u, ev, i, last, gap);
}

/* Runs of the usual case, with the rare ones in between: a jump, the next bin complete, an event
 * before t_j, a pixel outside the sensor, a sum that leaves int16. */
static size_t add_events(ee_uvg *u, const evaedge_events *ev, size_t i, int *complete, ee_gap_check *gap,
                         int *jump, evaedge_status *status) {
  int64_t last = u->have_last ? u->last_t_us : INT64_MIN;
  for (;;) {
    if (gap && !gap->have_prev && i < ev->count) { /* a segment's first event jumps from nothing */
      gap->prev_t_us = ev->t_us[i];
      gap->have_prev = 1;
    }
    const size_t from = i;
    i = run(u, ev, i, &last, gap);
    u->events[0] += i - from, u->events[1] += i - from; /* each event adds to bins j and j + 1 */
    if (i == ev->count) break;
    const int64_t t = ev->t_us[i], r = (int64_t)((uint64_t)t - (uint64_t)u->t_next_us);
    const uint32_t x = ev->x[i], y = ev->y[i];
    if (gap && (uint64_t)t - (uint64_t)gap->prev_t_us > (uint64_t)gap->max_gap_us) {
      *jump = 1;
      break;
    }
    if (r >= u->tau_us) {
      *complete = 1;
      break;
    }
    if (r >= 0 && (x >= (uint32_t)u->width || y >= (uint32_t)u->height)) {
      *status = ee_fail(EVAEDGE_ERR_EVENTS, "event at (%u, %u) outside the %dx%d sensor", x, y, u->width,
                        u->height);
      break;
    }
    if (r >= 0) add_wide_event(u, x, y, ev->p[i], r); /* a sum that leaves int16 */
    else if (!add_early(u, x, y, ev->p[i], t, r, status)) break;
    last = t > last ? t : last;
    if (gap) gap->prev_t_us = t;
    i++;
  }
  if (last != INT64_MIN) {
    u->last_t_us = last;
    u->have_last = 1;
  }
  return i;
}

size_t ee_uvg_add(ee_uvg *u, const evaedge_events *ev, size_t start, int *complete, ee_gap_check *gap,
                  int *jump, evaedge_status *status) {
  *complete = 0;
  *jump = 0;
  *status = EVAEDGE_OK;
  return add_events(u, ev, start, complete, gap, jump, status);
}

/* Bin j's values into dst and its slot cleared: the int16 sums (vectorisable), then the pixels
 * whose sums went to the side buffer. */
static void write_values(ee_uvg *u, size_t slot, float *restrict dst, size_t stride) {
  const int32_t h = u->height, w = u->width;
  const double dtau = (double)u->tau_us;
  const uint32_t *list = u->list[slot];
  for (size_t k = 0; k < u->list_len[slot]; k++) { /* the int16 part joins the double one */
    const size_t q = 2 * (size_t)list[k] + slot;
    u->wide[q] += (double)u->acc[q];
    u->acc[q] = 0;
  }
  for (int32_t y = 0; y < h; y++) {
    int16_t *restrict a = u->acc + 2 * (size_t)y * w + slot;
    float *restrict row = dst + (size_t)y * stride;
    for (int32_t x = 0; x < w; x++) {
      row[x] = (float)((double)a[2 * x] / dtau);
      a[2 * x] = 0;
    }
  }
  for (size_t k = 0; k < u->list_len[slot]; k++) {
    const uint32_t p = list[k];
    dst[(size_t)(p / (uint32_t)w) * stride + p % (uint32_t)w] = (float)(u->wide[2 * (size_t)p + slot] / dtau);
  }
  clear_list(u, slot);
}

/* The bits of v without its sign: 0 exactly for +0 and -0 (an integer test, which compilers turn
 * into masks, where a float comparison becomes a branch). */
static inline uint32_t nonzero_bits(float v) {
  uint32_t bits;
  memcpy(&bits, &v, sizeof bits);
  return bits << 1;
}

/* The bin in row-major order into u->flat (unpadded, zero-filled up to a multiple of LANES, which
 * adds nothing to a sum); returns the number of non-zeros. */
static size_t gather_flat(ee_uvg *u, const float *dst, size_t stride) {
  float *restrict flat = u->flat;
  size_t n = 0;
  for (int32_t y = 0; y < u->height; y++) {
    const float *row = dst + (size_t)y * stride;
    float *restrict out = flat + (size_t)y * u->width;
    for (int32_t x = 0; x < u->width; x++) out[x] = row[x], n += nonzero_bits(row[x]) != 0;
  }
  return n;
}

/* squares = 0: the sum of flat[i]; 1: of (flat[i] - mean)^2 over the non-zeros. In the order of
 * evaedge.uvg._lane_sum: lane l adds i = l, l + 64, ... in turn, then the lanes are added in order. */
static double lane_sum(const float *flat, size_t padded, int squares, double mean) {
  double lane[LANES] = {0};
  for (size_t k = 0; k < padded; k += LANES)
    for (size_t l = 0; l < LANES; l++) {
      const float v = flat[k + l];
      const double dev = (double)v - mean;
      lane[l] += !squares ? (double)v : nonzero_bits(v) ? dev * dev : 0.0;
    }
  double s = 0.0;
  for (size_t l = 0; l < LANES; l++) s += lane[l];
  return s;
}

/* Mean/std over the n non-zero entries, as evaedge.uvg.normalize_bin (sums: lane_sum); each non-zero
 * entry becomes (v - mean)/std (or v - mean). */
static void normalize_bin(float *dst, size_t stride, int32_t h, int32_t w, const float *flat, size_t n) {
  if (n == 0) return;
  const size_t padded = ((size_t)h * w + LANES - 1) / LANES * LANES;
  const double mean = lane_sum(flat, padded, 0, 0.0) / (double)n;
  const double std = sqrt(lane_sum(flat, padded, 1, mean) / (double)n);
  const double div = std > 0.0 ? std : 1.0; /* x / 1.0 == x: the std == 0 case, same loop */
  for (int32_t y = 0; y < h; y++) {
    float *restrict row = dst + (size_t)y * stride;
    for (int32_t x = 0; x < w; x++) { /* computed for every pixel, kept for non-zeros: vectorises */
      const float v = (float)(((double)row[x] - mean) / div);
      uint32_t bits;
      memcpy(&bits, &v, sizeof bits);
      bits &= 0u - (uint32_t)(nonzero_bits(row[x]) != 0); /* zeros stay (+)0 */
      memcpy(&row[x], &bits, sizeof bits);
    }
  }
}

/* The sparse path, for a bin whose slot took few events (u->events bounds its pixels with terms):
 * the values of write_values + gather_flat + normalize_bin, visiting only the pixels that an event
 * of period j - 1 or j hit (the two bitmaps), in increasing flat index. Those with a non-zero sum
 * go, in that order, into u->nz (index) and u->flat (value), so that the lane sums (lane i & 63
 * adding its terms in increasing i) add the very terms of the dense pass, which also adds +0.0 for
 * every zero: that changes nothing, since a lane never holds -0.0 (no term is -0.0, and x + -x is
 * +0.0). Each step is a loop of its own: the bit scan's branches mispredict once a word and
 * stall nothing else, and the divisions run in loops the compiler vectorises. */

/* The candidates (pixels hit by period j - 1 or j) into nz, increasing; period j - 1's bitmap is
 * cleared on the way (it becomes period j + 1's). Returns their number. */
static size_t touched_pixels(ee_uvg *u, size_t slot) {
  const size_t words = u->words;
  const uint64_t *restrict now = u->touched + slot * words;
  uint64_t *restrict before = u->touched + (slot ^ 1) * words;
  uint32_t *restrict nz = u->nz;
  size_t c = 0;
  for (size_t wi = 0; wi < words; wi++) {
    uint64_t bits = now[wi] | before[wi];
    if (!bits) continue;
    before[wi] = 0;
    /* 8 indices a step whatever the word holds (a spent word gives base + 63, written past the
     * end of the list and overwritten next), so that the loop's branch rarely mispredicts */
    const uint32_t base = (uint32_t)(wi * 64);
    uint32_t *out = nz + c;
    for (;;) {
      for (int k = 0; k < 8; k++) {
        out[k] = base + (uint32_t)__builtin_ctzll(bits | (UINT64_C(1) << 63));
        c += bits != 0;
        bits &= bits - 1;
      }
      if (!bits) break;
      out += 8;
    }
  }
  return c;
}

/* Position of pixel q in nz[0..m) (sorted; q is there). */
static size_t find_pixel(const uint32_t *nz, size_t m, uint32_t q) {
  size_t lo = 0, hi = m;
  while (hi - lo > 1) {
    const size_t mid = lo + (hi - lo) / 2;
    if (nz[mid] <= q) lo = mid;
    else hi = mid;
  }
  return lo;
}

/* The usual case, no side-buffer sum and tau <= 2^24 (see gather_sparse): the values and the
 * mean's lane sums in the one loop. */
static size_t gather_simple(ee_uvg *u, size_t slot, size_t c, double lane[LANES]) {
  int16_t *restrict acc = u->acc;
  uint32_t *restrict nz = u->nz;
  float *restrict val = u->flat;
  const float ftau = (float)u->tau_us;
  size_t m = 0;
  for (size_t k = 0; k < c; k++) {
    const uint32_t q = nz[k];
    int16_t *a = acc + 2 * (size_t)q + slot;
    const int32_t v = *a;
    *a = 0;
    const float f = (float)v / ftau;
    lane[q & (LANES - 1)] += (double)f; /* +0.0 for a zero: nothing */
    nz[m] = q, val[m] = f;
    m += v != 0;
  }
  return m;
}

/* Bin j's non-zeros into u->nz/u->flat (returns their number m) and its slot cleared; the mean's
 * lane sums into lane when *lanes_done is set. */
static size_t gather_sparse(ee_uvg *u, size_t slot, double lane[LANES], int *lanes_done) {
  const size_t c = touched_pixels(u, slot);
  *lanes_done = 0;
  if (u->list_len[slot] == 0 && u->tau_us <= (INT64_C(1) << 24)) {
    *lanes_done = 1;
    return gather_simple(u, slot, c, lane);
  }
  int16_t *restrict acc = u->acc;
  const uint32_t *list = u->list[slot];
  const size_t wide_len = u->list_len[slot];
  const uint8_t on_list = (uint8_t)(1u << slot);
  for (size_t k = 0; k < wide_len; k++) { /* the int16 part joins the double one */
    const size_t q = 2 * (size_t)list[k] + slot;
    u->wide[q] += (double)acc[q];
    acc[q] = 0;
  }
  uint32_t *restrict nz = u->nz;
  float *restrict val = u->flat;
  size_t m = 0;
  for (size_t k = 0; k < c; k++) { /* the int16 sums (exact in float), kept when non-zero */
    const uint32_t q = nz[k];
    __builtin_prefetch(acc + 2 * (size_t)nz[k + 16 < c ? k + 16 : k], 1, 3);
    int16_t *a = acc + 2 * (size_t)q + slot;
    const int32_t v = *a;
    *a = 0;
    const int wide = wide_len && (u->listed[q] & on_list); /* its sum: in the side buffer */
    nz[m] = q, val[m] = (float)v; /* m <= k: compacting in place */
    m += v != 0 || (wide && u->wide[2 * (size_t)q + slot] != 0.0); /* a cancelled sum is a zero */
  }
  /* float(A / tau), the division in double; for |A| < 2^24 and tau <= 2^24 (both exact in float)
   * the single-precision division is the same number: double rounding is innocuous for a
   * quotient when 53 >= 2*24 + 2 (Figueroa 1995), and it vectorises 4 wide */
  const double dtau = (double)u->tau_us;
  if (u->tau_us <= (INT64_C(1) << 24)) {
    const float ftau = (float)u->tau_us;
    for (size_t k = 0; k < m; k++) val[k] = val[k] / ftau;
  } else {
    for (size_t k = 0; k < m; k++) val[k] = (float)((double)val[k] / dtau);
  }
  for (size_t k = 0; k < wide_len; k++) { /* the side-buffer sums, in double */
    const uint32_t q = list[k];
    const double sum = u->wide[2 * (size_t)q + slot];
    if (sum != 0.0) val[find_pixel(nz, m, q)] = (float)(sum / dtau);
  }
  clear_list(u, slot);
  return m;
}

/* normalize_bin over the m non-zeros: the same sums in the same order, the same expression. */
static void normalize_sparse(const uint32_t *restrict nz, float *restrict val, size_t m,
                             double lane[LANES], int lanes_done) {
  if (!lanes_done)
    for (size_t k = 0; k < m; k++) lane[nz[k] & (LANES - 1)] += (double)val[k];
  double sum = 0.0;
  for (size_t l = 0; l < LANES; l++) sum += lane[l], lane[l] = 0.0;
  const double mean = sum / (double)m;
  for (size_t k = 0; k < m; k++) {
    const double dev = (double)val[k] - mean;
    lane[nz[k] & (LANES - 1)] += dev * dev;
  }
  double squares = 0.0;
  for (size_t l = 0; l < LANES; l++) squares += lane[l];
  const double std = sqrt(squares / (double)m);
  const double div = std > 0.0 ? std : 1.0;
  for (size_t k = 0; k < m; k++) val[k] = (float)(((double)val[k] - mean) / div);
}

/* The sparse bin into dst: zeros (unless the caller's buffer holds them), then the m values. */
static void write_sparse(const ee_uvg *u, float *dst, size_t stride, size_t m) {
  const size_t w = (size_t)u->width, h = (size_t)u->height;
  const uint32_t *restrict nz = u->nz;
  const float *restrict val = u->flat;
  if (stride == w) {
    if (!u->dst_zeroed) memset(dst, 0, h * w * sizeof *dst);
    for (size_t k = 0; k < m; k++) dst[nz[k]] = val[k];
    return;
  }
  if (!u->dst_zeroed)
    for (size_t y = 0; y < h; y++) memset(dst + y * stride, 0, w * sizeof *dst);
  float *row = dst; /* the row holding flat indices row0..row_end-1 */
  size_t row0 = 0, row_end = w;
  for (size_t k = 0; k < m; k++) {
    const size_t q = nz[k];
    while (q >= row_end) row0 = row_end, row_end += w, row += stride;
    row[q - row0] = val[k];
  }
}

static void emit_sparse(ee_uvg *u, size_t slot, float *dst, size_t stride) {
  double lane[LANES] = {0};
  int lanes_done;
  const size_t m = gather_sparse(u, slot, lane, &lanes_done);
  if (u->normalize == EVAEDGE_NORMALIZE_BIN && m) normalize_sparse(u->nz, u->flat, m, lane, lanes_done);
  write_sparse(u, dst, stride, m);
}

int64_t ee_uvg_emit(ee_uvg *u, float *dst, size_t dst_stride) {
  const size_t slot = (size_t)(u->next & 1);
  if (u->sparse_max >= 0 && u->events[slot] <= (uint64_t)u->sparse_max) {
    emit_sparse(u, slot, dst, dst_stride);
  } else {
    write_values(u, slot, dst, dst_stride);
    memset(u->touched + (slot ^ 1) * u->words, 0, u->words * sizeof *u->touched); /* period j - 1 */
    if (u->normalize == EVAEDGE_NORMALIZE_BIN)
      normalize_bin(dst, dst_stride, u->height, u->width, u->flat, gather_flat(u, dst, dst_stride));
  }
  u->events[slot] = 0; /* the slot opens for bin j + 2 */
  const int64_t t_j = u->t_next_us;
  u->next++;
  u->t_next_us += u->tau_us;
  return t_j;
}
