/* bench_c: the two speed figures of the C runtime (issue 7, item 5).
 *
 *   bench_c [--width 640] [--height 480] [--rate 20] [--tau-us 5000] [--events 4000000] [--rounds 5]
 *           [--events-file EVENTS.bin] [--model M.onnx [--bins 40] [--threads 0]]
 *
 * Events: uniformly random pixels (the cache-unfriendly worst case) at `rate` Mev/s of sensor
 * time, or a recording (--events-file, the EVEDGEB1 dump of evaedge/events/bindump.py; its sensor
 * size replaces --width/--height, and each round replays it shifted in time).
 *
 * 1. UVG builder, one core: the events pushed through evaedge_uvg_push one bin period per call. The
 *    thread's CPU time (one core, whatever else the machine runs) and the wall time are taken
 *    apart for the event loop (calls that only accumulate) and for the per-bin writes (a call
 *    whose first event closes a bin: convert, normalise, clear), so both figures are clean.
 * 2. With --model: a stream at width x height; for each bin, step_ns (bin write + pad + Run +
 *    crop + bookkeeping) against ort_ns (onnxruntime's Run alone), wall time. Prints the per-bin
 *    overhead step - ort (p50, mean) and its ratio to the ONNX step.
 * Output lines are `key=value` so benchmarks/bench_c.py can parse them.
 */
#define _POSIX_C_SOURCE 200809L /* clock_gettime */
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "evaedge.h"

typedef struct opts {
  int32_t width, height, rounds, bins, threads;
  double rate_mev_s;
  int64_t tau_us;
  size_t events;
  const char *model, *events_file;
} opts;

typedef struct events {
  uint16_t *x, *y;
  int64_t *t;
  uint8_t *p;
  size_t n;
  int64_t *t_file; /* a recording's own times (NULL for random events) */
} events;

static int64_t clock_ns(clockid_t id) {
  struct timespec ts;
  clock_gettime(id, &ts);
  return (int64_t)ts.tv_sec * 1000000000 + ts.tv_nsec;
}

typedef struct times {
  int64_t cpu_ns, wall_ns;
} times;

static times times_now(void) { return (times){clock_ns(CLOCK_THREAD_CPUTIME_ID), clock_ns(CLOCK_MONOTONIC)}; }

static void times_add(times *sum, times since) {
  times t = times_now();
  sum->cpu_ns += t.cpu_ns - since.cpu_ns;
  sum->wall_ns += t.wall_ns - since.wall_ns;
}

static uint64_t rng_next(uint64_t *s) { /* xorshift64* */
  *s ^= *s >> 12, *s ^= *s << 25, *s ^= *s >> 27;
  return *s * 2685821657736338717ULL;
}

static int alloc_events(events *e, size_t n) {
  e->n = n;
  e->x = malloc(n * sizeof *e->x), e->y = malloc(n * sizeof *e->y);
  e->t = malloc(n * sizeof *e->t), e->p = malloc(n);
  return e->x && e->y && e->t && e->p;
}

/* Uniform pixels, evenly spaced times at `rate` Mev/s starting at t0_us. */
static void fill_events(events *e, const opts *o, int64_t t0_us, uint64_t seed) {
  for (size_t i = 0; i < e->n; i++) {
    uint64_t r = rng_next(&seed);
    e->x[i] = (uint16_t)((r & 0xffffffff) % (uint64_t)o->width);
    e->y[i] = (uint16_t)((r >> 32) % (uint64_t)o->height);
    e->p[i] = (uint8_t)(r >> 63);
    e->t[i] = t0_us + (int64_t)((double)i / o->rate_mev_s);
  }
}

static void free_events(events *e) {
  free(e->x), free(e->y), free(e->t), free(e->p), free(e->t_file);
}

static uint64_t le(const unsigned char *b, int n) {
  uint64_t v = 0;
  for (int i = n - 1; i >= 0; i--) v = v << 8 | b[i];
  return v;
}

/* Reads a whole EVEDGEB1 dump; sets the sensor size in o. */
static int load_events(events *e, opts *o) {
  unsigned char head[24], rec[16];
  FILE *f = fopen(o->events_file, "rb");
  int ok = f && fread(head, 1, 24, f) == 24 && !memcmp(head, "EVEDGEB1", 8);
  if (ok) {
    o->width = (int32_t)le(head + 8, 4), o->height = (int32_t)le(head + 12, 4);
    ok = alloc_events(e, (size_t)le(head + 16, 8)) && (e->t_file = malloc(e->n * sizeof *e->t_file));
  }
  for (size_t i = 0; ok && i < e->n; i++) {
    ok = fread(rec, 1, 16, f) == 16;
    e->t_file[i] = (int64_t)le(rec, 8), e->x[i] = (uint16_t)le(rec + 8, 2), e->y[i] = (uint16_t)le(rec + 10, 2);
    e->p[i] = rec[12];
  }
  if (f) fclose(f);
  if (!ok || !e->n) fprintf(stderr, "bench_c: %s: cannot read as an event dump\n", o->events_file);
  return ok && e->n;
}

/* Round r of the events: random ones drawn afresh, a recording shifted by r times its span. */
static void round_events(events *e, const opts *o, int r, int64_t span_us) {
  if (!e->t_file) {
    fill_events(e, o, (int64_t)r * span_us, 0x9e3779b97f4a7c15ULL + (uint64_t)r);
    return;
  }
  for (size_t i = 0; i < e->n; i++) e->t[i] = e->t_file[i] + (int64_t)r * span_us;
}

static int64_t events_span_us(const events *e, const opts *o) {
  if (!e->t_file) return (int64_t)((double)e->n / o->rate_mev_s) + 1; /* rounds follow on */
  return (e->t_file[e->n - 1] - e->t_file[0]) / o->tau_us * o->tau_us + 2 * o->tau_us;
}

static int cmp_i64(const void *a, const void *b) {
  int64_t x = *(const int64_t *)a, y = *(const int64_t *)b;
  return (x > y) - (x < y);
}

static int fail(const char *what, evaedge_status st) {
  fprintf(stderr, "bench_c: %s: %s: %s\n", what, evaedge_status_name(st), evaedge_last_error());
  return 1;
}

/* Pushes e through u one bin period per call: a call with only the closing event writes the
 * bin (timed into `write`), then the rest of the period accumulates (timed into `acc`). */
static int push_all(evaedge_uvg *u, const events *e, float *bin, size_t len, int64_t tau_us, times *acc,
                    times *write, int64_t *bins) {
  evaedge_frame f;
  for (size_t off = 0; off < e->n;) {
    size_t end = off + 1, used = 0;
    int64_t t_close = (e->t[off] / tau_us + 1) * tau_us; /* bins centred on multiples of tau */
    while (end < e->n && e->t[end] < t_close) end++;
    evaedge_events ev = {e->x + off, e->y + off, e->t + off, e->p + off, 1};
    evaedge_status st;
    do { /* the closing event writes the bin(s) it closes and stays unconsumed */
      times t = times_now();
      if ((st = evaedge_uvg_push(u, &ev, &used, &f, bin, len))) return fail("evaedge_uvg_push", st);
      if (f.ready) times_add(write, t), (*bins)++;
    } while (f.ready);
    ev.count = end - off;
    times t = times_now();
    if ((st = evaedge_uvg_push(u, &ev, &used, &f, bin, len))) return fail("evaedge_uvg_push", st);
    times_add(acc, t);
    if (f.ready || used != ev.count) return fprintf(stderr, "bench_c: unexpected bin boundary\n"), 1;
    off = end;
  }
  return 0;
}

static void report_uvg(const opts *o, const events *e, double n, int64_t bins, times acc, times write) {
  if (e->t_file)
    printf("uvg_events_file=%s uvg_sensor=%dx%d uvg_rate_mev_s=%.1f", o->events_file, o->width, o->height,
           (double)e->n / (double)(e->t_file[e->n - 1] - e->t_file[0] + 1));
  else
    printf("uvg_events=uniform uvg_sensor=%dx%d uvg_rate_mev_s=%.1f", o->width, o->height, o->rate_mev_s);
  printf(" uvg_tau_us=%lld uvg_events=%.0f uvg_bins=%lld\n", (long long)o->tau_us, n, (long long)bins);
  printf("uvg_accumulate_mev_s_cpu=%.1f uvg_accumulate_mev_s_wall=%.1f   (event loop, one core)\n",
         n / (acc.cpu_ns * 1e-9) * 1e-6, n / (acc.wall_ns * 1e-9) * 1e-6);
  printf("uvg_bin_write_ms_cpu=%.3f uvg_bin_write_ms_wall=%.3f   (per bin: convert, normalise, clear)\n",
         bins ? write.cpu_ns * 1e-6 / bins : 0.0, bins ? write.wall_ns * 1e-6 / bins : 0.0);
  printf("uvg_total_mev_s_cpu=%.1f   (events/s with the bin writes, at this rate)\n",
         n / ((acc.cpu_ns + write.cpu_ns) * 1e-9) * 1e-6);
}

static int bench_uvg(opts *o) {
  events e = {0};
  if (o->events_file ? !load_events(&e, o) : !alloc_events(&e, o->events)) {
    free_events(&e);
    return o->events_file ? 1 : (fprintf(stderr, "bench_c: out of memory\n"), 1);
  }
  int64_t t0 = e.t_file ? e.t_file[0] / o->tau_us * o->tau_us : 0; /* a multiple of tau, as push_all wants */
  evaedge_uvg_config cfg = {t0, o->tau_us, o->height, o->width, EVAEDGE_NORMALIZE_BIN};
  evaedge_uvg *u = NULL;
  size_t len = (size_t)o->width * o->height;
  float *bin = malloc(len * sizeof *bin);
  int rc = 1;
  evaedge_status st = evaedge_uvg_create(&cfg, &u);
  if (st) {
    rc = fail("evaedge_uvg_create", st);
  } else if (!bin) {
    fprintf(stderr, "bench_c: out of memory\n");
  } else {
    times acc = {0, 0}, write = {0, 0}, ignore_a = {0, 0}, ignore_w = {0, 0};
    int64_t bins = 0, ignore_b = 0, span_us = events_span_us(&e, o);
    rc = 0;
    for (int r = 0; r <= o->rounds && !rc; r++) { /* round 0 warms up */
      round_events(&e, o, r, span_us);
      rc = r ? push_all(u, &e, bin, len, o->tau_us, &acc, &write, &bins)
             : push_all(u, &e, bin, len, o->tau_us, &ignore_a, &ignore_w, &ignore_b);
    }
    if (!rc) report_uvg(o, &e, (double)e.n * o->rounds, bins, acc, write);
  }
  free_events(&e);
  free(bin);
  evaedge_uvg_destroy(u);
  return rc;
}

static void report_stream(int64_t *step, int64_t *ort, int64_t n) {
  int64_t *over = malloc((size_t)n * sizeof *over);
  double sum_o = 0, sum_r = 0;
  if (!over) return;
  for (int64_t i = 0; i < n; i++) over[i] = step[i] - ort[i], sum_o += (double)over[i], sum_r += (double)ort[i];
  qsort(over, (size_t)n, sizeof *over, cmp_i64);
  qsort(ort, (size_t)n, sizeof *ort, cmp_i64);
  printf("stream_bins=%lld\n", (long long)n);
  printf("stream_ort_step_ms_p50=%.3f stream_ort_step_ms_mean=%.3f\n", ort[n / 2] * 1e-6, sum_r / n * 1e-6);
  printf("stream_overhead_ms_p50=%.4f stream_overhead_ms_mean=%.4f   (per bin, beside the ONNX step)\n",
         over[n / 2] * 1e-6, sum_o / n * 1e-6);
  printf("stream_overhead_pct=%.2f   (mean overhead / mean ONNX step)\n", 100.0 * sum_o / sum_r);
  free(over);
}

/* Runs --bins frames (after 5 warm-up frames) and reports step vs ort per bin. */
static int run_stream(evaedge_stream *s, const opts *o, events *e, float *flow, size_t len) {
  int64_t want = o->bins + 5, got = 0;
  int64_t *step = calloc((size_t)want, sizeof *step), *ort = calloc((size_t)want, sizeof *ort);
  if (!step || !ort) {
    free(step), free(ort);
    return fprintf(stderr, "bench_c: out of memory\n"), 1;
  }
  int rc = 0;
  for (size_t off = 0; off < e->n && got < want && !rc;) {
    size_t used = 0;
    evaedge_frame f;
    evaedge_events ev = {e->x + off, e->y + off, e->t + off, e->p + off, e->n - off};
    evaedge_status st = evaedge_stream_push(s, &ev, &used, &f, flow, len);
    if (st) rc = fail("evaedge_stream_push", st);
    off += used;
    if (f.ready) step[got] = f.step_ns, ort[got] = f.ort_ns, got++;
  }
  if (!rc && got > 5) report_stream(step + 5, ort + 5, got - 5);
  free(step), free(ort);
  return rc;
}

static int bench_stream(opts *o) {
  evaedge_runtime_config rc_cfg = {o->threads, 0};
  evaedge_runtime *rt = NULL;
  evaedge_stream *s = NULL;
  events e = {0};
  float *flow = NULL;
  size_t shape[3], len = 0;
  int rc = 1;
  if (o->events_file && !load_events(&e, o)) return free_events(&e), 1;
  evaedge_status st = evaedge_runtime_create(o->model, &rc_cfg, &rt);
  evaedge_stream_config sc = {.has_t0 = 1, .height = o->height, .width = o->width, .tau_us = o->tau_us};
  if (st) {
    rc = fail("evaedge_runtime_create", st);
  } else if ((st = evaedge_stream_create(rt, &sc, &s)) || (st = evaedge_stream_flow_shape(s, shape))) {
    rc = fail("evaedge_stream_create", st);
  } else {
    len = shape[0] * shape[1] * shape[2];
    flow = malloc(len * sizeof *flow);
    int have = e.t_file != NULL;
    if (have) {
      sc.t0_us = e.t_file[0];
      memcpy(e.t, e.t_file, e.n * sizeof *e.t);
      evaedge_stream_reset(s, &sc.t0_us);
    } else {
      have = alloc_events(&e, (size_t)((double)(o->bins + 8) * (double)o->tau_us * o->rate_mev_s));
      if (have) fill_events(&e, o, 0, 12345);
    }
    if (flow && have) {
      printf("stream_model=%s stream_threads=%d stream_sensor=%dx%d events=%s\n", o->model, o->threads,
             o->width, o->height, o->events_file ? o->events_file : "uniform");
      rc = run_stream(s, o, &e, flow, len);
    } else {
      fprintf(stderr, "bench_c: out of memory\n");
    }
  }
  free_events(&e);
  free(flow);
  evaedge_stream_destroy(s);
  evaedge_runtime_destroy(rt);
  return rc;
}

static int parse(int argc, char **argv, opts *o) {
  *o = (opts){640, 480, 5, 40, 0, 20.0, 5000, 4000000, NULL, NULL};
  for (int i = 1; i < argc; i++) {
    const char *a = argv[i], *v = i + 1 < argc ? argv[i + 1] : NULL;
    if (!v) return fprintf(stderr, "bench_c: %s needs a value\n", a), 0;
    if (!strcmp(a, "--width")) o->width = atoi(v);
    else if (!strcmp(a, "--height")) o->height = atoi(v);
    else if (!strcmp(a, "--rate")) o->rate_mev_s = atof(v);
    else if (!strcmp(a, "--tau-us")) o->tau_us = atoll(v);
    else if (!strcmp(a, "--events")) o->events = (size_t)atoll(v);
    else if (!strcmp(a, "--rounds")) o->rounds = atoi(v);
    else if (!strcmp(a, "--bins")) o->bins = atoi(v);
    else if (!strcmp(a, "--threads")) o->threads = atoi(v);
    else if (!strcmp(a, "--model")) o->model = v;
    else if (!strcmp(a, "--events-file")) o->events_file = v;
    else return fprintf(stderr, "bench_c: unknown option %s\n", a), 0;
    i++;
  }
  if (o->width <= 0 || o->height <= 0 || o->rate_mev_s <= 0 || o->tau_us <= 0 || o->events == 0 ||
      o->rounds <= 0 || o->bins <= 0 || o->threads < 0)
    return fprintf(stderr, "bench_c: bad option value\n"), 0;
  return 1;
}

int main(int argc, char **argv) {
  opts o;
  if (!parse(argc, argv, &o)) return 2;
  printf("evaedge=%s onnxruntime=%s\n", evaedge_version(), evaedge_ort_version());
  int rc = bench_uvg(&o);
  if (!rc && o.model) rc = bench_stream(&o);
  return rc;
}
