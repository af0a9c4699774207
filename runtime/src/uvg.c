/* The streaming Unified Voxel Grid builder: the arithmetic of evaedge/uvg.py, bit for bit.
 *
 * An event at t with j = floor((t - t0)/tau), r = t - t0 - j*tau adds s*(tau - r) to bin j and
 * s*r to bin j+1 (s = -1/+1). These are integers, so the sums are exact and do not depend on the
 * order of the events; a bin's value is (float)(A / tau) with A as a double. Here A is summed in
 * int32 (half the memory of Python's float64, so a 640x480 pair of bins stays in L2) and moved
 * into a double spill buffer before INT32_MAX/tau events could overflow it: the same exact A.
 * Normalisation: over the non-zero pixels in row-major order, mean and population variance with
 * plain left-to-right double sums, as evaedge.uvg.normalize_bin.
 * Only bins j (the next to emit) and j+1 are open at any time: an event with t >= t_j + tau closes
 * bin j first, so two interleaved accumulators suffice and the hot loop divides nothing.
 */
#define _DEFAULT_SOURCE /* posix_memalign, madvise */
#include <math.h>
#include <sys/mman.h>
#include <stdlib.h>
#include <string.h>

#include "internal.h"

#define MAX_TAU_US (INT64_C(1) << 30) /* one term s*(tau - r) must fit an int32 */
#ifndef PREFETCH
#define PREFETCH 24 /* events ahead: covers an L3 round trip at ~150 Mev/s */
#endif
#ifndef PREFETCH_LOCALITY
#define PREFETCH_LOCALITY 1
#endif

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

evaedge_status ee_uvg_init(ee_uvg *u, int64_t t0_us, int64_t tau_us, int32_t h, int32_t w, int normalize) {
  memset(u, 0, sizeof *u);
  if (tau_us <= 0 || tau_us > MAX_TAU_US)
    return ee_fail(EVAEDGE_ERR_ARGUMENT, "tau_us must be in 1..%lld, got %lld", (long long)MAX_TAU_US,
                   (long long)tau_us);
  if (h <= 0 || w <= 0 || h > 65536 || w > 65536)
    return ee_fail(EVAEDGE_ERR_ARGUMENT, "bad sensor size %dx%d (WxH)", w, h);
  if (normalize != EVAEDGE_NORMALIZE_BIN && normalize != EVAEDGE_NORMALIZE_NONE)
    return ee_fail(EVAEDGE_ERR_ARGUMENT, "unknown normalize mode %d", normalize);
  u->acc = alloc_zeroed(2 * (size_t)h * (size_t)w * sizeof *u->acc);
  u->spill = calloc(2 * (size_t)h * (size_t)w, sizeof *u->spill); /* untouched pages cost nothing */
  u->nonzero = malloc(((size_t)h * (size_t)w + 1) * sizeof *u->nonzero);
  if (!u->acc || !u->spill || !u->nonzero) {
    ee_uvg_free(u);
    return ee_fail(EVAEDGE_ERR_MEMORY, "out of memory for a %dx%d UVG builder", w, h);
  }
  u->tau_us = tau_us;
  u->limit = INT32_MAX / tau_us;
  u->height = h;
  u->width = w;
  u->normalize = normalize;
  ee_uvg_restart(u, t0_us);
  return EVAEDGE_OK;
}

void ee_uvg_free(ee_uvg *u) {
  free(u->acc);
  free(u->spill);
  free(u->nonzero);
  u->acc = NULL;
  u->spill = NULL;
  u->nonzero = NULL;
}

void ee_uvg_restart(ee_uvg *u, int64_t t0_us) {
  if (u->count[0] || u->count[1]) memset(u->acc, 0, 2 * pixels(u) * sizeof *u->acc);
  if (u->spilled[0] || u->spilled[1]) memset(u->spill, 0, 2 * pixels(u) * sizeof *u->spill);
  u->count[0] = u->count[1] = 0;
  u->spilled[0] = u->spilled[1] = 0;
  u->t0_us = t0_us;
  u->t_next_us = t0_us;
  u->next = 0;
  u->have_last = 0;
}

/* Move both slots' int32 sums into the double spill buffer (exact: integers below 2^53). */
static void spill(ee_uvg *u) {
  const size_t n = 2 * pixels(u);
  for (size_t k = 0; k < n; k++) {
    u->spill[k] += (double)u->acc[k];
    u->acc[k] = 0;
  }
  u->spilled[0] = u->spilled[1] = 1;
  u->count[0] = u->count[1] = 0;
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
  if (u->count[0] >= u->limit || u->count[1] >= u->limit) spill(u);
  const int32_t s = p ? 1 : -1;
  u->acc[2 * ((size_t)y * u->width + x) + (size_t)(u->next & 1)] += s * (int32_t)(r + u->tau_us);
  u->count[0]++, u->count[1]++;
  return 1;
}

/* The usual case, t_j <= t < t_j + tau, over ev[i..end) until an event that is not. `check` (a
 * constant at each call site) adds the stream's jump test; there gap->prev_t_us is set (the first
 * event of a segment is its own predecessor) and times do not decrease, so the latest time is the
 * last one. `slot` (constant too) is bin j's slot, j & 1. Few live values, so that the loop stays
 * in registers; add_events handles whatever stops it. */
static inline __attribute__((always_inline)) size_t add_run(
    ee_uvg *u, const evaedge_events *ev, size_t i, size_t end, int64_t *last_t_us, ee_gap_check *gap,
    const int check, const int slot) {
  const uint16_t *X = ev->x, *Y = ev->y;
  const int64_t *T = ev->t_us;
  const uint8_t *P = ev->p;
  const uint32_t W = (uint32_t)u->width, H = (uint32_t)u->height;
  const uint64_t tau = (uint64_t)u->tau_us, tj = (uint64_t)u->t_next_us;
  int32_t *acc = u->acc;
  int64_t last = *last_t_us;
  uint64_t prev = check ? (uint64_t)gap->prev_t_us : 0;
  const uint64_t max_gap = check ? (uint64_t)gap->max_gap_us : 0;
  const size_t start = i;
  for (; i < end; i++) {
    if (i + PREFETCH < end) /* random pixels: ask for the cache line PREFETCH events ahead; a */
      __builtin_prefetch(acc + 2 * ((size_t)Y[i + PREFETCH] * W + X[i + PREFETCH]), 1, PREFETCH_LOCALITY); /* hint */
    const int64_t t = T[i];
    const uint64_t r = (uint64_t)t - tj; /* wraps below t_j: one unsigned test for both ends */
    if (check && (uint64_t)t - prev > max_gap) break; /* backwards wraps too */
    const uint32_t x = X[i], y = Y[i];
    if ((r >= tau) | (x >= W) | (y >= H)) break;
    /* s*(tau - r) to bin j, s*r to bin j+1, negated with a mask: polarity is random, no branch */
    const int32_t neg = -(int32_t)(P[i] == 0), ri = (int32_t)r;
    int32_t *a = acc + 2 * ((size_t)y * W + x);
    a[slot] += (((int32_t)tau - ri) ^ neg) - neg;
    a[slot ^ 1] += (ri ^ neg) - neg;
    if (check) prev = (uint64_t)t;
    else last = t > last ? t : last;
  }
  u->count[0] += (int64_t)(i - start);
  u->count[1] += (int64_t)(i - start);
  if (check && i > start) {
    gap->prev_t_us = (int64_t)prev;
    last = (int64_t)prev > last ? (int64_t)prev : last;
  }
  *last_t_us = last;
  return i;
}

/* One out-of-line copy per (check, slot), so that each loop gets the registers to itself. */
#define RUN_VARIANT(name, check, slot)                                                              \
  static __attribute__((noinline)) size_t name(ee_uvg *u, const evaedge_events *ev, size_t i,     \
                                               size_t end, int64_t *last, ee_gap_check *gap) {    \
    return add_run(u, ev, i, end, last, gap, check, slot);                                        \
  }
RUN_VARIANT(run_plain0, 0, 0)
RUN_VARIANT(run_plain1, 0, 1)
RUN_VARIANT(run_checked0, 1, 0)
RUN_VARIANT(run_checked1, 1, 1)

static size_t run(ee_uvg *u, const evaedge_events *ev, size_t i, size_t end, int64_t *last, ee_gap_check *gap) {
  if (gap) return (u->next & 1) ? run_checked1(u, ev, i, end, last, gap) : run_checked0(u, ev, i, end, last, gap);
  return (u->next & 1) ? run_plain1(u, ev, i, end, last, gap) : run_plain0(u, ev, i, end, last, gap);
}

/* How far the next run may go before a slot could overflow. */
static size_t run_end(const ee_uvg *u, size_t i, size_t n) {
  int64_t used = u->count[0] > u->count[1] ? u->count[0] : u->count[1];
  size_t room = (size_t)(u->limit - used);
  return n - i > room ? i + room : n;
}

/* Runs of the usual case, with the rare ones in between: a spill, a jump, the next bin complete,
 * an event before t_j, a pixel outside the sensor. */
static inline __attribute__((always_inline)) size_t add_events(
    ee_uvg *u, const evaedge_events *ev, size_t i, int *complete, ee_gap_check *gap, int *jump,
    evaedge_status *status, const int check) {
  int64_t last = u->have_last ? u->last_t_us : INT64_MIN;
  for (;;) {
    if (check && !gap->have_prev && i < ev->count) { /* a segment's first event jumps from nothing */
      gap->prev_t_us = ev->t_us[i];
      gap->have_prev = 1;
    }
    size_t end = run_end(u, i, ev->count);
    i = run(u, ev, i, end, &last, check ? gap : NULL);
    if (i == ev->count) break;
    if (i == end) {
      spill(u);
      continue;
    }
    const int64_t t = ev->t_us[i], r = (int64_t)((uint64_t)t - (uint64_t)u->t_next_us);
    const uint32_t x = ev->x[i], y = ev->y[i];
    if (check && (uint64_t)t - (uint64_t)gap->prev_t_us > (uint64_t)gap->max_gap_us) {
      *jump = 1;
      break;
    }
    if (r >= u->tau_us) {
      *complete = 1;
      break;
    }
    if (r >= 0) { /* so the pixel is outside the sensor */
      *status = ee_fail(EVAEDGE_ERR_EVENTS, "event at (%u, %u) outside the %dx%d sensor", x, y, u->width,
                        u->height);
      break;
    }
    if (!add_early(u, x, y, ev->p[i], t, r, status)) break;
    last = t > last ? t : last;
    if (check) gap->prev_t_us = t;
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
  if (!gap) return add_events(u, ev, start, complete, NULL, jump, status, 0);
  return add_events(u, ev, start, complete, gap, jump, status, 1);
}

/* Bin j's values into dst, clearing its slot, and its non-zero values in row-major order into
 * u->nonzero (branch-free: every value is stored, the count moves on only for non-zeros), so the
 * sequential sums below run over the non-zero entries alone. Returns their count. */
static size_t write_values(ee_uvg *u, size_t slot, float *restrict dst, size_t stride) {
  const int32_t h = u->height, w = u->width;
  const double dtau = (double)u->tau_us;
  float *restrict nz = u->nonzero;
  size_t n = 0;
  for (int32_t y = 0; y < h; y++) {
    int32_t *restrict a = u->acc + 2 * (size_t)y * w + slot;
    double *restrict sp = u->spill + 2 * (size_t)y * w + slot;
    float *restrict row = dst + (size_t)y * stride;
    if (u->spilled[slot]) {
      for (int32_t x = 0; x < w; x++) {
        const float v = (float)(((double)a[2 * x] + sp[2 * x]) / dtau);
        a[2 * x] = 0, sp[2 * x] = 0.0;
        row[x] = v, nz[n] = v, n += v != 0.0f;
      }
    } else {
      for (int32_t x = 0; x < w; x++) {
        const float v = (float)((double)a[2 * x] / dtau);
        a[2 * x] = 0;
        row[x] = v, nz[n] = v, n += v != 0.0f;
      }
    }
  }
  u->spilled[slot] = 0;
  u->count[slot] = 0;
  return n;
}

/* Mean/std over the n non-zero entries, as evaedge.uvg.normalize_bin: both sums in double, left
 * to right in row-major order; each non-zero entry becomes (v - mean)/std (or v - mean). */
static void normalize_bin(float *dst, size_t stride, int32_t h, int32_t w, const float *nz, size_t n) {
  if (n == 0) return;
  double sum = 0.0, ss = 0.0;
  for (size_t k = 0; k < n; k++) sum += (double)nz[k];
  const double mean = sum / (double)n;
  for (size_t k = 0; k < n; k++) {
    const double dev = (double)nz[k] - mean;
    ss += dev * dev;
  }
  const double std = sqrt(ss / (double)n);
  for (int32_t y = 0; y < h; y++) {
    float *row = dst + (size_t)y * stride;
    if (std > 0.0) {
      for (int32_t x = 0; x < w; x++)
        row[x] = row[x] != 0.0f ? (float)(((double)row[x] - mean) / std) : 0.0f;
    } else {
      for (int32_t x = 0; x < w; x++) row[x] = row[x] != 0.0f ? (float)((double)row[x] - mean) : 0.0f;
    }
  }
}

int64_t ee_uvg_emit(ee_uvg *u, float *dst, size_t dst_stride) {
  size_t n = write_values(u, (size_t)(u->next & 1), dst, dst_stride);
  if (u->normalize == EVAEDGE_NORMALIZE_BIN) normalize_bin(dst, dst_stride, u->height, u->width, u->nonzero, n);
  const int64_t t_j = u->t_next_us;
  u->next++;
  u->t_next_us += u->tau_us;
  return t_j;
}

/* --- the public builder ------------------------------------------------------------------- */
struct evaedge_uvg {
  ee_uvg u;
};

EVAEDGE_API evaedge_status evaedge_uvg_create(const evaedge_uvg_config *cfg, evaedge_uvg **out) {
  if (!out) return ee_fail(EVAEDGE_ERR_ARGUMENT, "evaedge_uvg_create: out is NULL");
  *out = NULL;
  if (!cfg) return ee_fail(EVAEDGE_ERR_ARGUMENT, "evaedge_uvg_create: config is NULL");
  evaedge_uvg *g = calloc(1, sizeof *g);
  if (!g) return ee_fail(EVAEDGE_ERR_MEMORY, "out of memory");
  evaedge_status st = ee_uvg_init(&g->u, cfg->t0_us, cfg->tau_us, cfg->height, cfg->width, cfg->normalize);
  if (st) {
    free(g);
    return st;
  }
  *out = g;
  return EVAEDGE_OK;
}

EVAEDGE_API void evaedge_uvg_destroy(evaedge_uvg *g) {
  if (!g) return;
  ee_uvg_free(&g->u);
  free(g);
}

static evaedge_status check_out(const evaedge_uvg *g, evaedge_frame *frame, const float *bin, size_t len,
                                const char *fn) {
  if (!g || !frame || !bin)
    return ee_fail(EVAEDGE_ERR_ARGUMENT, "%s: NULL %s", fn, !g ? "builder" : !frame ? "frame" : "bin");
  memset(frame, 0, sizeof *frame);
  size_t need = (size_t)g->u.height * g->u.width;
  if (len < need) return ee_fail(EVAEDGE_ERR_BUFFER, "%s: bin buffer holds %zu floats, needs %zu", fn, len, need);
  return EVAEDGE_OK;
}

static void emit_frame(evaedge_uvg *g, evaedge_frame *frame, float *bin) {
  int64_t t = ee_now_ns();
  frame->bin_index = g->u.next;
  frame->t_us = ee_uvg_emit(&g->u, bin, (size_t)g->u.width);
  frame->ready = 1;
  frame->step_ns = ee_now_ns() - t; /* the per-bin part: convert, normalise, clear */
}

evaedge_status ee_check_events(const evaedge_events *ev, const char *fn) {
  if (!ev) return ee_fail(EVAEDGE_ERR_ARGUMENT, "%s: events is NULL", fn);
  if (ev->count && (!ev->x || !ev->y || !ev->t_us || !ev->p))
    return ee_fail(EVAEDGE_ERR_ARGUMENT, "%s: NULL event array with count %zu", fn, ev->count);
  return EVAEDGE_OK;
}

EVAEDGE_API evaedge_status evaedge_uvg_push(evaedge_uvg *g, const evaedge_events *ev, size_t *consumed,
                                            evaedge_frame *frame, float *bin, size_t bin_len) {
  evaedge_status st = check_out(g, frame, bin, bin_len, "evaedge_uvg_push");
  if (!st) st = ee_check_events(ev, "evaedge_uvg_push");
  if (!st && !consumed) st = ee_fail(EVAEDGE_ERR_ARGUMENT, "evaedge_uvg_push: consumed is NULL");
  if (st) return st;
  int complete = 0, jump = 0;
  *consumed = ee_uvg_add(&g->u, ev, 0, &complete, NULL, &jump, &st);
  if (!st && complete) emit_frame(g, frame, bin);
  return st;
}

EVAEDGE_API evaedge_status evaedge_uvg_advance_to(evaedge_uvg *g, int64_t t_us, evaedge_frame *frame,
                                                  float *bin, size_t bin_len) {
  evaedge_status st = check_out(g, frame, bin, bin_len, "evaedge_uvg_advance_to");
  if (!st && g->u.t_next_us + g->u.tau_us <= t_us) emit_frame(g, frame, bin);
  return st;
}

EVAEDGE_API evaedge_status evaedge_uvg_flush(evaedge_uvg *g, evaedge_frame *frame, float *bin, size_t bin_len) {
  evaedge_status st = check_out(g, frame, bin, bin_len, "evaedge_uvg_flush");
  if (!st && g->u.have_last && g->u.t_next_us <= g->u.last_t_us) emit_frame(g, frame, bin);
  return st;
}
