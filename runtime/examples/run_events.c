/* run_events: a complete program on the evaedge C API. Loads a model, streams an event dump through
 * it chunk by chunk (evaedge_stream_accept, then evaedge_stream_next until the chunk is used up),
 * prints each bin's latency and writes the flows.
 *
 *   run_events MODEL.onnx EVENTS.bin [-o FLOWS.bin] [--chunk N] [--threads K] [--tau-us T]
 *              [--bins N] [--t0-us T] [--realtime] [--spin | --spin-step] [--quiet]
 *
 * --realtime replays the dump at its own speed, as a camera delivers it (1 ms packets, delivered
 * when they end; whatever is due when the model comes back goes in as one chunk), with the stream
 * in live mode and that delivery time as its clock_ns, and prints the latency from each bin's
 * completion to its flow and the bins dropped to stay live (as `evaedge run --realtime`). --spin lets
 * onnxruntime's worker threads busy-wait between steps (allow_spinning 1: faster on a machine that does
 * nothing else, slower when other work shares the cores); --spin-step only while a step runs (2).
 *
 * EVENTS.bin, the dump `evaedge convert IN OUT.bin --to bin` writes (evaedge/events/bindump.py),
 * little-endian: b"EVEDGEB1", uint32 width, uint32 height, uint64 count, then count records of
 * 16 bytes: int64 t_us, uint16 x, uint16 y, uint8 p, 3 bytes padding.
 * FLOWS.bin (evaedge.native.cruntime.read_flow_dump reads it), little-endian: b"EVEFLOW1", uint32 height,
 * uint32 width, uint64 frames, then per frame int64 t_us, int64 window_start_us and
 * float32 flow[2][height][width] (x plane, then y). Written under FLOWS.bin.tmp, renamed at the end.
 * Windows start at the first event unless --t0-us is given. Exit status 0 on success, 1 on any
 * error (one line on stderr), 2 on bad usage; everything is freed on every path.
 */
#define _POSIX_C_SOURCE 200809L
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "evaedge.h"

#define DUMP_MAGIC "EVEDGEB1"
#define FLOW_MAGIC "EVEFLOW1"
#define HEADER_BYTES 24
#define RECORD_BYTES 16

typedef struct options {
  const char *model, *events, *out;
  size_t chunk;
  int threads, quiet, has_t0, realtime, spin;
  int64_t tau_us, t0_us;
  int bins;
} options;

typedef struct app {
  options o;
  FILE *in, *out;
  char *out_tmp;
  evaedge_runtime *rt;
  evaedge_stream *stream;
  uint32_t width, height;
  uint64_t count;
  unsigned char *records;
  uint16_t *x, *y;
  int64_t *t;
  uint8_t *p;
  float *flow;
  size_t flow_len;
  int64_t *step_ns; /* per frame, for the summary */
  int64_t *latency_ns; /* --realtime: per frame, from the bin's completion to its flow */
  size_t frames, cap;
  int64_t ort_ns_sum;
  int64_t tau_us;             /* the stream's bin spacing */
  int64_t base_us, wall0_ns;  /* --realtime: stream time base_us was delivered at wall0_ns */
} app;

#define PACKET_US 1000 /* --realtime: the camera's packets */
static int64_t delivered_ns(int64_t t_us, void *user);

static uint64_t le(const unsigned char *b, int n) {
  uint64_t v = 0;
  for (int i = n - 1; i >= 0; i--) v = v << 8 | b[i];
  return v;
}

static void put_le(unsigned char *b, uint64_t v, int n) {
  for (int i = 0; i < n; i++) b[i] = (unsigned char)(v >> (8 * i));
}

static int64_t now_ns(void) {
  struct timespec ts;
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return (int64_t)ts.tv_sec * 1000000000 + ts.tv_nsec;
}

static int api_error(const char *what, evaedge_status st) {
  fprintf(stderr, "run_events: %s: %s (%s)\n", what, evaedge_last_error(), evaedge_status_name(st));
  return 1;
}

static int usage(void) {
  fprintf(stderr, "usage: run_events MODEL.onnx EVENTS.bin [-o FLOWS.bin] [--chunk N] [--threads K] "
                  "[--tau-us T] [--bins N] [--t0-us T] [--realtime] [--spin | --spin-step] [--quiet]\n");
  return 2;
}

static int parse(int argc, char **argv, options *o) {
  *o = (options){0};
  o->chunk = 65536;
  int positional = 0;
  for (int i = 1; i < argc; i++) {
    const char *a = argv[i], *v = i + 1 < argc ? argv[i + 1] : NULL;
    if (!strcmp(a, "--quiet")) { o->quiet = 1; continue; }
    if (!strcmp(a, "--realtime")) { o->realtime = 1; continue; }
    if (!strcmp(a, "--spin")) { o->spin = 1; continue; }
    if (!strcmp(a, "--spin-step")) { o->spin = 2; continue; }
    if (a[0] != '-') {
      if (positional == 0) o->model = a;
      else if (positional == 1) o->events = a;
      else return 0;
      positional++;
      continue;
    }
    if (!v) return 0;
    if (!strcmp(a, "-o")) o->out = v;
    else if (!strcmp(a, "--chunk")) o->chunk = (size_t)strtoull(v, NULL, 10);
    else if (!strcmp(a, "--threads")) o->threads = atoi(v);
    else if (!strcmp(a, "--tau-us")) o->tau_us = strtoll(v, NULL, 10);
    else if (!strcmp(a, "--bins")) o->bins = atoi(v);
    else if (!strcmp(a, "--t0-us")) o->t0_us = strtoll(v, NULL, 10), o->has_t0 = 1;
    else return 0;
    i++;
  }
  return positional == 2 && o->chunk > 0 && o->threads >= 0 && o->tau_us >= 0 && o->bins >= 0;
}

/* --- input ---------------------------------------------------------------------------------- */
static int open_events(app *a) {
  unsigned char head[HEADER_BYTES];
  if (!(a->in = fopen(a->o.events, "rb"))) return fprintf(stderr, "run_events: %s: cannot open\n", a->o.events), 1;
  if (fread(head, 1, HEADER_BYTES, a->in) != HEADER_BYTES || memcmp(head, DUMP_MAGIC, 8))
    return fprintf(stderr, "run_events: %s: not an event dump (magic %s)\n", a->o.events, DUMP_MAGIC), 1;
  a->width = (uint32_t)le(head + 8, 4);
  a->height = (uint32_t)le(head + 12, 4);
  a->count = le(head + 16, 8);
  if (!a->width || !a->height || a->width > 65536 || a->height > 65536)
    return fprintf(stderr, "run_events: %s: bad sensor size %ux%u\n", a->o.events, a->width, a->height), 1;
  if (fseek(a->in, 0, SEEK_END) || ftell(a->in) < 0 ||
      (uint64_t)ftell(a->in) != HEADER_BYTES + a->count * RECORD_BYTES)
    return fprintf(stderr, "run_events: %s: size does not match its %llu events (truncated?)\n", a->o.events,
                   (unsigned long long)a->count), 1;
  fseek(a->in, HEADER_BYTES, SEEK_SET);
  size_t n = a->o.chunk;
  a->records = malloc(n * RECORD_BYTES);
  a->x = malloc(n * sizeof *a->x), a->y = malloc(n * sizeof *a->y);
  a->t = malloc(n * sizeof *a->t), a->p = malloc(n);
  if (!a->records || !a->x || !a->y || !a->t || !a->p) return fprintf(stderr, "run_events: out of memory\n"), 1;
  return 0;
}

/* Reads the next chunk into the x/y/t/p arrays; returns how many events (0 at the end). */
static size_t read_chunk(app *a, int *failed) {
  size_t n = fread(a->records, RECORD_BYTES, a->o.chunk, a->in);
  if (n < a->o.chunk && ferror(a->in)) *failed = 1;
  for (size_t i = 0; i < n; i++) {
    const unsigned char *r = a->records + i * RECORD_BYTES;
    a->t[i] = (int64_t)le(r, 8);
    a->x[i] = (uint16_t)le(r + 8, 2);
    a->y[i] = (uint16_t)le(r + 10, 2);
    a->p[i] = r[12];
  }
  return n;
}

/* --- output --------------------------------------------------------------------------------- */
static int open_output(app *a) {
  if (!a->o.out) return 0;
  size_t len = strlen(a->o.out) + 5;
  if (!(a->out_tmp = malloc(len))) return fprintf(stderr, "run_events: out of memory\n"), 1;
  snprintf(a->out_tmp, len, "%s.tmp", a->o.out);
  if (!(a->out = fopen(a->out_tmp, "wb"))) return fprintf(stderr, "run_events: %s: cannot write\n", a->out_tmp), 1;
  unsigned char head[HEADER_BYTES];
  memcpy(head, FLOW_MAGIC, 8);
  put_le(head + 8, a->height, 4);
  put_le(head + 12, a->width, 4);
  put_le(head + 16, 0, 8); /* the frame count, patched at the end */
  return fwrite(head, 1, HEADER_BYTES, a->out) == HEADER_BYTES ? 0 : 1;
}

static int write_frame(app *a, const evaedge_frame *f) {
  unsigned char times[16];
  put_le(times, (uint64_t)f->t_us, 8);
  put_le(times + 8, (uint64_t)f->window_start_us, 8);
  if (fwrite(times, 1, 16, a->out) != 16 || fwrite(a->flow, sizeof(float), a->flow_len, a->out) != a->flow_len)
    return fprintf(stderr, "run_events: %s: write failed\n", a->out_tmp), 1;
  return 0;
}

static int finish_output(app *a) {
  unsigned char count[8];
  put_le(count, a->frames, 8);
  int bad = fseek(a->out, 16, SEEK_SET) || fwrite(count, 1, 8, a->out) != 8;
  bad |= fclose(a->out) != 0;
  a->out = NULL;
  if (bad || rename(a->out_tmp, a->o.out)) return fprintf(stderr, "run_events: %s: write failed\n", a->o.out), 1;
  return 0;
}

/* --- streaming ------------------------------------------------------------------------------ */
static int on_frame(app *a, const evaedge_frame *f) {
  if (!a->o.quiet)
    printf("bin %lld t_us=%lld window_start_us=%lld index=%d step_ms=%.3f ort_ms=%.3f\n", (long long)f->bin_index,
           (long long)f->t_us, (long long)f->window_start_us, f->bin_in_window, f->step_ns * 1e-6, f->ort_ns * 1e-6);
  if (a->frames == a->cap) {
    size_t cap = a->cap ? 2 * a->cap : 1024;
    int64_t *grown = realloc(a->step_ns, cap * sizeof *grown);
    if (grown) a->step_ns = grown;
    int64_t *lat = grown ? realloc(a->latency_ns, cap * sizeof *lat) : NULL;
    if (!lat) return fprintf(stderr, "run_events: out of memory\n"), 1;
    a->latency_ns = lat, a->cap = cap;
  }
  a->latency_ns[a->frames] = a->o.realtime ? now_ns() - delivered_ns(f->t_us + a->tau_us, a) : 0;
  a->step_ns[a->frames++] = f->step_ns;
  a->ort_ns_sum += f->ort_ns;
  return a->out ? write_frame(a, f) : 0;
}

/* Events [lo, hi) of the buffer as one chunk: accept it, then take every frame it gives. */
static int push_chunk(app *a, size_t lo, size_t hi) {
  evaedge_events ev = {a->x + lo, a->y + lo, a->t + lo, a->p + lo, hi - lo};
  evaedge_status st = evaedge_stream_accept(a->stream, &ev);
  if (st) return api_error("evaedge_stream_accept", st);
  evaedge_frame f;
  while ((st = evaedge_stream_next(a->stream, &f, a->flow, a->flow_len)) == EVAEDGE_OK)
    if (on_frame(a, &f)) return 1;
  return st == EVAEDGE_NO_FRAME ? 0 : api_error("evaedge_stream_next", st);
}

static int flush_all(app *a);

/* --- --realtime: the replay clock ----------------------------------------------------------- */
/* CLOCK_MONOTONIC ns at which stream time t_us reached us: the end of the packet holding it. */
static int64_t delivered_ns(int64_t t_us, void *user) {
  const app *a = user;
  const int64_t d = t_us - a->base_us;
  const int64_t edge = (d > 0 ? (d + PACKET_US - 1) / PACKET_US : 0) * PACKET_US;
  return a->wall0_ns + edge * 1000;
}

/* Sleeps until a packet beyond stream time `after` has been delivered; returns the delivered time. */
static int64_t wait_for_packet(const app *a, int64_t after) {
  int64_t now_us = a->base_us + (now_ns() - a->wall0_ns) / 1000 / PACKET_US * PACKET_US;
  if (now_us > after) return now_us;
  const int64_t next = after - (after - a->base_us) % PACKET_US + PACKET_US; /* the next packet edge */
  const int64_t wait = delivered_ns(next, (void *)a) - now_ns();
  if (wait > 0) nanosleep(&(struct timespec){wait / 1000000000, wait % 1000000000}, NULL);
  return next;
}

static int advance(app *a, int64_t t_us) {
  for (;;) { /* the bins that time alone completes (a quiet sensor) */
    evaedge_frame f;
    evaedge_status st = evaedge_stream_advance_to(a->stream, t_us, &f, a->flow, a->flow_len);
    if (st) return api_error("evaedge_stream_advance_to", st);
    if (!f.ready) return 0;
    if (on_frame(a, &f)) return 1;
  }
}

/* As a camera delivers: at each return from the model, everything due by the wall clock in one
 * chunk (a chunk of the file at a time), then advance_to the delivered time, unless pushing took
 * tau or more (then what came meanwhile goes in first: the bin advance_to would complete is stale). */
static int stream_live(app *a) {
  int failed = 0;
  size_t n = read_chunk(a, &failed), i = 0;
  if (n) a->base_us = (a->o.has_t0 ? a->o.t0_us : a->t[0]) - a->tau_us;
  a->wall0_ns = now_ns();
  int64_t delivered = a->base_us;
  while (n) {
    delivered = wait_for_packet(a, delivered);
    const int64_t pushed = now_ns();
    while (n && a->t[i] < delivered) {
      size_t k = i;
      while (k < n && a->t[k] < delivered) k++;
      if (push_chunk(a, i, k)) return 1;
      if ((i = k) == n) n = read_chunk(a, &failed), i = 0;
    }
    if (now_ns() - pushed < a->tau_us * 1000 && advance(a, delivered)) return 1;
  }
  if (failed) return fprintf(stderr, "run_events: %s: read failed\n", a->o.events), 1;
  return flush_all(a);
}

static int stream_all(app *a) {
  int failed = 0;
  size_t n;
  while ((n = read_chunk(a, &failed)) > 0)
    if (push_chunk(a, 0, n)) return 1;
  if (failed) return fprintf(stderr, "run_events: %s: read failed\n", a->o.events), 1;
  return flush_all(a);
}

static int flush_all(app *a) {
  for (;;) { /* the bins still open at the end of the recording */
    evaedge_frame f;
    evaedge_status st = evaedge_stream_flush(a->stream, &f, a->flow, a->flow_len);
    if (st) return api_error("evaedge_stream_flush", st);
    if (!f.ready) return 0;
    if (on_frame(a, &f)) return 1;
  }
}

static int cmp_i64(const void *x, const void *y) {
  int64_t u = *(const int64_t *)x, v = *(const int64_t *)y;
  return (u > v) - (u < v);
}

static void summary(app *a, int64_t wall_ns) {
  printf("events=%llu frames=%zu sensor=%ux%u wall_s=%.3f events_per_s=%.0f\n", (unsigned long long)a->count,
         a->frames, a->width, a->height, wall_ns * 1e-9, wall_ns ? a->count / (wall_ns * 1e-9) : 0.0);
  if (!a->frames) return;
  qsort(a->step_ns, a->frames, sizeof *a->step_ns, cmp_i64);
  double sum = 0;
  for (size_t i = 0; i < a->frames; i++) sum += (double)a->step_ns[i];
  printf("latency_ms mean=%.3f p50=%.3f p90=%.3f max=%.3f ort_mean=%.3f\n", sum / a->frames * 1e-6,
         a->step_ns[a->frames / 2] * 1e-6, a->step_ns[a->frames * 9 / 10] * 1e-6, a->step_ns[a->frames - 1] * 1e-6,
         a->ort_ns_sum / (double)a->frames * 1e-6);
  if (!a->o.realtime) return;
  qsort(a->latency_ns, a->frames, sizeof *a->latency_ns, cmp_i64);
  printf("live completion_to_flow_ms p50=%.3f p99=%.3f max=%.3f dropped_bins=%lld\n",
         a->latency_ns[a->frames / 2] * 1e-6, a->latency_ns[a->frames * 99 / 100] * 1e-6,
         a->latency_ns[a->frames - 1] * 1e-6, (long long)evaedge_stream_dropped_bins(a->stream));
}

static int setup(app *a) {
  evaedge_runtime_config rc = {a->o.threads, a->o.spin};
  evaedge_stream_config sc = {.has_t0 = a->o.has_t0, .t0_us = a->o.t0_us, .tau_us = a->o.tau_us,
                              .bins_per_window = a->o.bins, .live = a->o.realtime,
                              .clock_ns = a->o.realtime ? delivered_ns : NULL, .clock_user = a};
  evaedge_model_info info;
  size_t shape[3];
  evaedge_status st;
  if (open_events(a)) return 1;
  sc.height = (int32_t)a->height, sc.width = (int32_t)a->width;
  if ((st = evaedge_runtime_create(a->o.model, &rc, &a->rt))) return api_error("evaedge_runtime_create", st);
  if ((st = evaedge_runtime_info(a->rt, &info))) return api_error("evaedge_runtime_info", st);
  a->tau_us = a->o.tau_us ? a->o.tau_us : info.tau_us;
  if ((st = evaedge_stream_create(a->rt, &sc, &a->stream))) return api_error("evaedge_stream_create", st);
  if ((st = evaedge_stream_flow_shape(a->stream, shape))) return api_error("evaedge_stream_flow_shape", st);
  a->flow_len = shape[0] * shape[1] * shape[2];
  if (!(a->flow = malloc(a->flow_len * sizeof *a->flow))) return fprintf(stderr, "run_events: out of memory\n"), 1;
  return open_output(a);
}

static void cleanup(app *a) {
  if (a->in) fclose(a->in);
  if (a->out) fclose(a->out);      /* still open: something failed */
  if (a->out_tmp) remove(a->out_tmp); /* a half-written one; nothing left after the rename */
  evaedge_stream_destroy(a->stream); /* before its runtime */
  evaedge_runtime_destroy(a->rt);
  free(a->out_tmp), free(a->records), free(a->x), free(a->y), free(a->t), free(a->p), free(a->flow);
  free(a->step_ns), free(a->latency_ns);
}

int main(int argc, char **argv) {
  app a = {0};
  uint16_t probe = 1;
  if (!parse(argc, argv, &a.o)) return usage();
  if (*(unsigned char *)&probe != 1) return fprintf(stderr, "run_events: needs a little-endian host\n"), 1;
  int64_t t0 = now_ns();
  int rc = setup(&a);
  if (!rc) rc = a.o.realtime ? stream_live(&a) : stream_all(&a);
  if (!rc && a.out) rc = finish_output(&a);
  if (!rc) summary(&a, now_ns() - t0);
  cleanup(&a);
  return rc;
}
