/* The public UVG builder (evaedge_uvg_*): argument checks and frames around src/uvg.c. */
#include <stdlib.h>
#include <string.h>

#include "internal.h"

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

EVAEDGE_API evaedge_status evaedge_uvg_set_zeroed_bins(evaedge_uvg *g, int zeroed) {
  if (!g) return ee_fail(EVAEDGE_ERR_ARGUMENT, "evaedge_uvg_set_zeroed_bins: NULL builder");
  g->u.dst_zeroed = zeroed != 0;
  return EVAEDGE_OK;
}

EVAEDGE_API evaedge_status evaedge_uvg_flush(evaedge_uvg *g, evaedge_frame *frame, float *bin, size_t bin_len) {
  evaedge_status st = check_out(g, frame, bin, bin_len, "evaedge_uvg_flush");
  if (!st && g->u.have_last && g->u.t_next_us <= g->u.last_t_us) emit_frame(g, frame, bin);
  return st;
}

/* Reductions the compiler vectorises with SSE2 alone (16-bit max, 64-bit subtract and OR): a
 * push's prologue in one pass, ~1 ns an event. The earliest time is t[0] when the times are sorted
 * (the usual case). */
EVAEDGE_API evaedge_status evaedge_events_summarize(const evaedge_events *ev, int32_t width, int32_t height,
                                                    evaedge_events_summary *out) {
  if (!out) return ee_fail(EVAEDGE_ERR_ARGUMENT, "evaedge_events_summarize: out is NULL");
  memset(out, 0, sizeof *out);
  evaedge_status st = ee_check_events(ev, "evaedge_events_summarize");
  if (st) return st;
  out->sorted = 1;
  const size_t n = ev->count;
  if (!n) return EVAEDGE_OK;
  const uint16_t *restrict x = ev->x, *restrict y = ev->y;
  const int64_t *restrict t = ev->t_us;
  uint16_t xmax = 0, ymax = 0;
  for (size_t k = 0; k < n; k++) {
    xmax = x[k] > xmax ? x[k] : xmax;
    ymax = y[k] > ymax ? y[k] : ymax;
  }
  uint64_t steps = 0; /* OR of t[k] - t[k-1]: its sign bit is set when one is negative */
  for (size_t k = 1; k < n; k++) steps |= (uint64_t)t[k] - (uint64_t)t[k - 1];
  int64_t tmin = t[0];
  if (steps >> 63)
    for (size_t k = 1; k < n; k++) tmin = t[k] < tmin ? t[k] : tmin;
  out->t_min_us = tmin;
  out->outside = (int64_t)xmax >= (int64_t)width || (int64_t)ymax >= (int64_t)height;
  out->sorted = !(steps >> 63);
  return EVAEDGE_OK;
}
