/* evaedge_stream: UVG builder + recurrent state + window chaining, as evaedge.runtime.FlowStream.
 *
 * Per bin (the hot path) nothing is allocated: the bin is written straight into the padded model
 * input, onnxruntime runs on tensors wrapping preallocated buffers (CreateTensorWithDataAsOrtValue),
 * the state ping-pongs between two buffer sets, and the flow is cropped into the caller's buffer.
 */
#include <stdlib.h>
#include <string.h>

#include "internal.h"

#define LIVE_HISTORY 16 /* live mode: steps in the median that predicts the next one */

struct evaedge_stream {
  const evaedge_runtime *rt;
  OrtSession *session;   /* a dynamic model's session at this stream's size (rt's: a fixed one) */
  int32_t h, w;   /* sensor */
  int32_t mh, mw; /* model input (padded) */
  int64_t tau_us, window_us;
  int32_t bins;
  int backwards_error;
  ee_uvg uvg;
  int active;            /* a segment is open (FlowStream._uvg is not None) */
  int has_t0;            /* the next segment's t0 is set (FlowStream._t0_us) */
  int64_t t0_us;
  ee_gap_check gap;      /* previous event time (FlowStream._last_t_us) */
  int ending;            /* a jump was seen: flush the segment's pending bins before the next event */
  int in_window;         /* FlowStream._window_start_us is not None */
  int64_t window_start_us;
  int32_t next_index;
  float *bin, *flow, reset;
  float *state[2];       /* all state tensors of one side, back to back */
  OrtValue *bin_val, *reset_val, *flow_val;
  OrtValue **state_val[2];
  const OrtValue **inputs[2]; /* inputs[c]: bin, reset, state side c */
  OrtValue **outputs[2];      /* outputs[c]: flow, state side 1 - c */
  int cur;                    /* the side holding the current state */
  int live;                   /* live mode (FlowStream live=True) */
  int64_t budget_ns;          /* live: 0 = tau + 2 x median step */
  int64_t (*clock_ns)(int64_t t_us, void *user);
  void *clock_user;
  int64_t arrival_ns;         /* live: when the current chunk came (its first push/advance_to call) */
  int chunk_open;             /* the last call returned a frame: the next call continues its chunk */
  int64_t step_ns[LIVE_HISTORY];
  int n_steps;
  int64_t drop_until_us;      /* live: bins centred before this are dropped */
  int64_t dropped_bins;
  size_t state_floats;
  evaedge_events accepted;    /* evaedge_stream_accept: the caller's events not yet pushed */
};

/* --- set-up --------------------------------------------------------------------------------- */
static evaedge_status model_size(evaedge_stream *s, const ee_contract *c) {
  if (!c->height) {
    if (!s->h || !s->w)
      return ee_fail(EVAEDGE_ERR_ARGUMENT, "%s: a dynamic model needs the sensor height and width", s->rt->path);
    int32_t m = c->size_multiple;
    s->mh = (int32_t)(((int64_t)s->h + m - 1) / m * m);
    s->mw = (int32_t)(((int64_t)s->w + m - 1) / m * m);
    return EVAEDGE_OK;
  }
  if (!s->h) s->h = c->height, s->w = c->width;
  if (s->h > c->height || s->w > c->width)
    return ee_fail(EVAEDGE_ERR_ARGUMENT, "%s: fixed-size model is %dx%d (HxW) but the events are %dx%d: crop "
                   "or downscale the recording or export a model with --dynamic", s->rt->path, c->height,
                   c->width, s->h, s->w);
  s->mh = c->height, s->mw = c->width;
  return EVAEDGE_OK;
}

static evaedge_status apply_config(evaedge_stream *s, const evaedge_stream_config *cfg) {
  const ee_contract *c = &s->rt->contract;
  if (cfg->height < 0 || cfg->width < 0 || (!cfg->height) != (!cfg->width) || cfg->height > 65536 ||
      cfg->width > 65536)
    return ee_fail(EVAEDGE_ERR_ARGUMENT, "evaedge_stream_create: bad sensor size %dx%d (HxW)", cfg->height, cfg->width);
  if (cfg->tau_us < 0 || cfg->bins_per_window < 0 || cfg->bins_per_window == 1)
    return ee_fail(EVAEDGE_ERR_ARGUMENT, "evaedge_stream_create: need tau_us > 0 and bins_per_window >= 2");
  s->h = cfg->height, s->w = cfg->width;
  s->tau_us = cfg->tau_us ? cfg->tau_us : c->tau_us;
  s->bins = cfg->bins_per_window ? cfg->bins_per_window : c->bins_per_window;
  if (s->tau_us > INT64_MAX / 4 / s->bins)
    return ee_fail(EVAEDGE_ERR_ARGUMENT, "evaedge_stream_create: tau_us %lld is too large", (long long)s->tau_us);
  s->window_us = (int64_t)(s->bins - 1) * s->tau_us;
  s->backwards_error = cfg->backwards_error != 0;
  s->has_t0 = cfg->has_t0 != 0;
  s->t0_us = cfg->t0_us;
  if (cfg->latency_budget_us < 0 || cfg->latency_budget_us > INT64_MAX / 1000)
    return ee_fail(EVAEDGE_ERR_ARGUMENT, "evaedge_stream_create: bad latency_budget_us %lld",
                   (long long)cfg->latency_budget_us);
  s->live = cfg->live != 0;
  s->budget_ns = cfg->latency_budget_us * 1000;
  s->clock_ns = cfg->clock_ns, s->clock_user = cfg->clock_user;
  s->drop_until_us = INT64_MIN;
  return model_size(s, c);
}

static evaedge_status make_tensor(evaedge_stream *s, float *data, size_t n, const int64_t *shape, int rank,
                                  OrtValue **out) {
  const OrtApi *ort = s->rt->ort;
  OrtStatus *st = ort->CreateTensorWithDataAsOrtValue(s->rt->cpu, data, n * sizeof(float), shape, (size_t)rank,
                                                      ONNX_TENSOR_ELEMENT_DATA_TYPE_FLOAT, out);
  return st ? ee_ort_fail(ort, st, EVAEDGE_ERR_ORT, "creating a tensor") : EVAEDGE_OK;
}

/* Shapes of every state at the model size; *total = floats of one side. */
static evaedge_status state_shapes(evaedge_stream *s, int64_t (*shapes)[EE_MAX_RANK], size_t *sizes,
                                   size_t *total) {
  const ee_contract *c = &s->rt->contract;
  *total = 0;
  for (int i = 0; i < c->n_states; i++) {
    sizes[i] = 1;
    for (int k = 0; k < c->states[i].rank; k++) {
      int64_t d = ee_dim_resolve(&c->states[i].dims[k], s->mh, s->mw);
      if (d <= 0)
        return ee_fail(EVAEDGE_ERR_CONTRACT, "%s: state '%s' cannot be sized at %dx%d", s->rt->path,
                       c->states[i].name, s->mh, s->mw);
      shapes[i][k] = d;
      sizes[i] *= (size_t)d;
    }
    *total += sizes[i];
  }
  return EVAEDGE_OK;
}

static evaedge_status make_state(evaedge_stream *s) {
  const ee_contract *c = &s->rt->contract;
  int n = c->n_states;
  int64_t (*shapes)[EE_MAX_RANK] = calloc((size_t)n + 1, sizeof *shapes);
  size_t *sizes = calloc((size_t)n + 1, sizeof *sizes);
  evaedge_status st = shapes && sizes ? state_shapes(s, shapes, sizes, &s->state_floats)
                                      : ee_fail(EVAEDGE_ERR_MEMORY, "out of memory");
  for (int side = 0; side < 2 && !st; side++) {
    s->state[side] = calloc(s->state_floats + 1, sizeof(float));
    s->state_val[side] = calloc((size_t)n + 1, sizeof(OrtValue *));
    if (!s->state[side] || !s->state_val[side]) st = ee_fail(EVAEDGE_ERR_MEMORY, "out of memory");
    size_t off = 0;
    for (int i = 0; i < n && !st; off += sizes[i], i++)
      st = make_tensor(s, s->state[side] + off, sizes[i], shapes[i], c->states[i].rank, &s->state_val[side][i]);
  }
  free(shapes);
  free(sizes);
  return st;
}

static evaedge_status make_io(evaedge_stream *s) {
  const evaedge_runtime *rt = s->rt;
  size_t plane = (size_t)s->mh * s->mw;
  int64_t bin_shape[4] = {1, 1, s->mh, s->mw}, flow_shape[4] = {1, 2, s->mh, s->mw}, one = 1;
  s->bin = calloc(plane, sizeof(float));
  s->flow = calloc(2 * plane, sizeof(float));
  if (!s->bin || !s->flow) return ee_fail(EVAEDGE_ERR_MEMORY, "out of memory for a %dx%d stream", s->mw, s->mh);
  evaedge_status st = make_tensor(s, s->bin, plane, bin_shape, 4, &s->bin_val);
  if (!st) st = make_tensor(s, &s->reset, 1, &one, 1, &s->reset_val);
  if (!st) st = make_tensor(s, s->flow, 2 * plane, flow_shape, 4, &s->flow_val);
  if (!st) st = make_state(s);
  for (int c = 0; c < 2 && !st; c++) {
    s->inputs[c] = calloc(rt->n_inputs, sizeof(OrtValue *));
    s->outputs[c] = calloc(rt->n_outputs, sizeof(OrtValue *));
    if (!s->inputs[c] || !s->outputs[c]) return ee_fail(EVAEDGE_ERR_MEMORY, "out of memory");
    s->inputs[c][0] = s->bin_val;
    s->inputs[c][1] = s->reset_val;
    s->outputs[c][0] = s->flow_val;
    for (size_t i = 0; i + 2 < rt->n_inputs; i++) {
      s->inputs[c][2 + i] = s->state_val[c][i];
      s->outputs[c][1 + i] = s->state_val[1 - c][i];
    }
  }
  return st;
}

/* Live mode: WARM_UP_RUNS untimed runs on the empty bin and zero state (FlowStream._warm_up), so
 * that the first window does not pay onnxruntime's first runs. They write the other side's state
 * buffers only, which the first step (reset = 1) overwrites: the stream is as created. */
#define WARM_UP_RUNS 2
static evaedge_status warm_up(evaedge_stream *s) {
  const evaedge_runtime *rt = s->rt;
  OrtSession *session = s->session ? s->session : rt->session;
  s->reset = 1.0f;
  for (int k = 0; k < WARM_UP_RUNS; k++) {
    OrtStatus *st = rt->ort->Run(session, NULL, rt->input_names, s->inputs[s->cur], rt->n_inputs,
                                 rt->output_names, rt->n_outputs, s->outputs[s->cur]);
    if (st) return ee_ort_fail(rt->ort, st, EVAEDGE_ERR_ORT, "live mode warm-up step");
  }
  return EVAEDGE_OK;
}

EVAEDGE_API evaedge_status evaedge_stream_create(const evaedge_runtime *rt, const evaedge_stream_config *cfg,
                                                 evaedge_stream **out) {
  if (!out) return ee_fail(EVAEDGE_ERR_ARGUMENT, "evaedge_stream_create: out is NULL");
  *out = NULL;
  if (!rt) return ee_fail(EVAEDGE_ERR_ARGUMENT, "evaedge_stream_create: runtime is NULL");
  evaedge_stream_config zero = {0};
  evaedge_stream *s = calloc(1, sizeof *s);
  if (!s) return ee_fail(EVAEDGE_ERR_MEMORY, "out of memory");
  s->rt = rt;
  evaedge_status st = apply_config(s, cfg ? cfg : &zero);
  if (!st) {
    int norm = strcmp(rt->contract.normalization, "none") ? EVAEDGE_NORMALIZE_BIN : EVAEDGE_NORMALIZE_NONE;
    st = ee_uvg_init(&s->uvg, s->t0_us, s->tau_us, s->h, s->w, norm);
  }
  if (!st) st = make_io(s);
  if (!st && !rt->contract.height) st = ee_sized_session(rt, s->mh, s->mw, &s->session);
  if (st) {
    evaedge_stream_destroy(s);
    return st;
  }
  s->gap.max_gap_us = s->window_us;
  if (s->live && (st = warm_up(s))) {
    evaedge_stream_destroy(s);
    return st;
  }
  *out = s;
  return EVAEDGE_OK;
}

EVAEDGE_API void evaedge_stream_destroy(evaedge_stream *s) {
  if (!s) return;
  const OrtApi *ort = s->rt->ort;
  size_t n_states = s->rt->n_inputs - 2;
  for (int side = 0; side < 2; side++) {
    for (size_t i = 0; s->state_val[side] && i < n_states; i++)
      if (s->state_val[side][i]) ort->ReleaseValue(s->state_val[side][i]);
    free(s->state_val[side]);
    free(s->state[side]);
    free(s->inputs[side]);
    free(s->outputs[side]);
  }
  if (s->bin_val) ort->ReleaseValue(s->bin_val);
  if (s->reset_val) ort->ReleaseValue(s->reset_val);
  if (s->flow_val) ort->ReleaseValue(s->flow_val);
  if (s->session) ort->ReleaseSession(s->session);
  free(s->bin);
  free(s->flow);
  ee_uvg_free(&s->uvg);
  free(s);
}

EVAEDGE_API evaedge_status evaedge_stream_flow_shape(const evaedge_stream *s, size_t shape[3]) {
  if (!s || !shape) return ee_fail(EVAEDGE_ERR_ARGUMENT, "evaedge_stream_flow_shape: NULL %s", s ? "shape" : "stream");
  shape[0] = 2, shape[1] = (size_t)s->h, shape[2] = (size_t)s->w;
  return EVAEDGE_OK;
}

/* --- one model step ------------------------------------------------------------------------- */
static evaedge_status run_model(evaedge_stream *s, int reset, float *flow, evaedge_frame *frame) {
  const evaedge_runtime *rt = s->rt;
  s->reset = reset ? 1.0f : 0.0f;
  int64_t t = ee_now_ns();
  OrtSession *session = s->session ? s->session : rt->session;
  OrtStatus *st = rt->ort->Run(session, NULL, rt->input_names, s->inputs[s->cur], rt->n_inputs,
                               rt->output_names, rt->n_outputs, s->outputs[s->cur]);
  frame->ort_ns = ee_now_ns() - t;
  if (st) return ee_ort_fail(rt->ort, st, EVAEDGE_ERR_ORT, "model step");
  s->step_ns[s->n_steps++ % LIVE_HISTORY] = frame->ort_ns;
  s->cur ^= 1; /* the outputs just written are the state now */
  size_t row = (size_t)s->w * sizeof(float);
  for (int c = 0; c < 2; c++)
    for (int32_t y = 0; y < s->h; y++)
      memcpy(flow + ((size_t)c * s->h + y) * s->w, s->flow + ((size_t)c * s->mh + y) * s->mw, row);
  return EVAEDGE_OK;
}

/* Emit the next bin and step it with the window logic of FlowStream._step. */
static evaedge_status step_bin(evaedge_stream *s, evaedge_frame *frame, float *flow) {
  int64_t t = ee_now_ns();
  int64_t j = s->uvg.next;
  int64_t t_j = ee_uvg_emit(&s->uvg, s->bin, (size_t)s->mw);
  int first = !s->in_window;
  int32_t index = first ? 0 : s->next_index;
  int reset = first || index == s->bins - 1;
  evaedge_status st = run_model(s, reset, flow, frame);
  if (st) return st;
  if (!first) {
    frame->ready = 1;
    frame->bin_in_window = index;
    frame->bin_index = j;
    frame->t_us = t_j;
    frame->window_start_us = s->window_start_us;
  }
  if (reset) {
    s->in_window = 1;
    s->window_start_us = t_j;
    s->next_index = 1;
  } else {
    s->next_index++;
  }
  frame->step_ns = ee_now_ns() - t;
  return EVAEDGE_OK;
}

/* --- live mode (FlowStream._behind / _drop_stale / _drop_to_newest) ------------------------------ */
static int64_t median_step_ns(const evaedge_stream *s) {
  int n = s->n_steps < LIVE_HISTORY ? s->n_steps : LIVE_HISTORY;
  int64_t v[LIVE_HISTORY];
  for (int i = 0; i < n; i++) { /* insertion sort of at most 16 values */
    int k = i;
    for (; k > 0 && v[k - 1] > s->step_ns[i]; k--) v[k] = v[k - 1];
    v[k] = s->step_ns[i];
  }
  if (n == 0) return 0;
  return n % 2 ? v[n / 2] : (v[n / 2 - 1] + v[n / 2]) / 2;
}

/* When the next bin was complete (its support closed): the clock's time, or the chunk's arrival. */
static int64_t live_done_ns(const evaedge_stream *s) {
  return s->clock_ns ? s->clock_ns(s->uvg.t_next_us + s->tau_us, s->clock_user) : s->arrival_ns;
}

/* Would stepping the next bin now give its flow later than the budget after the bin completed? */
static int live_behind(const evaedge_stream *s) {
  const int64_t step = median_step_ns(s);
  int64_t budget = s->budget_ns ? s->budget_ns : s->tau_us * 1000 + 2 * step;
  if (s->in_window && s->next_index == 1) budget += step; /* a window's first frame may wait one step */
  return ee_now_ns() - live_done_ns(s) + step > budget;
}

/* FlowStream._late: behind, or no window open and the next bin tau stale (a window's first bin
 * gives no frame: the newest should start it). */
static int live_late(const evaedge_stream *s) {
  if (live_behind(s)) return 1;
  return !s->in_window && ee_now_ns() - live_done_ns(s) >= s->tau_us * 1000;
}

/* The newest bin that events up to t_last_us complete (at least the next one): drop the older ones,
 * or, when the model has been stepping tau or more since the chunk came (FlowStream._newer_waiting:
 * the camera holds newer bins), that one too. */
static void live_drop_until(evaedge_stream *s, int64_t t_last_us) {
  const int64_t more = (t_last_us - s->uvg.t_next_us) / s->tau_us - 1;
  const int all = ee_now_ns() - s->arrival_ns >= s->tau_us * 1000;
  s->drop_until_us = s->uvg.t_next_us + ((more > 0 ? more : 0) + all) * s->tau_us;
  s->in_window = 0; /* the newest bin (or the next chunk's) starts a new window */
}

/* The last event time of ev[i..] before a time jump (where the segment ends). */
static int64_t last_before_jump(const evaedge_stream *s, const evaedge_events *ev, size_t i) {
  size_t k = i;
  while (k + 1 < ev->count && ev->t_us[k + 1] >= ev->t_us[k] && ev->t_us[k + 1] - ev->t_us[k] <= s->window_us) k++;
  return ev->t_us[k];
}

/* The next bin is complete: drop it (live mode, behind) or step it. The bins that may be dropped are
 * those the rest of ev (from event i) completes, or, without ev, those time t_us completes. */
static evaedge_status take_bin(evaedge_stream *s, const evaedge_events *ev, size_t i, int64_t t_us,
                               evaedge_frame *frame, float *flow) {
  if (s->live && s->uvg.t_next_us >= s->drop_until_us && live_late(s))
    live_drop_until(s, ev ? last_before_jump(s, ev, i) : t_us);
  if (s->live && s->uvg.t_next_us < s->drop_until_us) {
    ee_uvg_emit(&s->uvg, s->bin, (size_t)s->mw); /* cleared, never stepped */
    s->dropped_bins++;
    return EVAEDGE_OK;
  }
  return step_bin(s, frame, flow);
}

EVAEDGE_API int64_t evaedge_stream_dropped_bins(const evaedge_stream *s) { return s ? s->dropped_bins : 0; }

/* --- segments -------------------------------------------------------------------------------- */
static void end_segment(evaedge_stream *s) {
  s->drop_until_us = INT64_MIN;
  s->active = 0;
  s->has_t0 = 0;
  s->ending = 0;
  s->in_window = 0;
  s->gap.have_prev = 0;
  memset(s->state[s->cur], 0, s->state_floats * sizeof(float));
}

static void start_segment(evaedge_stream *s, int64_t first_t_us) {
  if (!s->has_t0) s->t0_us = first_t_us, s->has_t0 = 1;
  ee_uvg_restart(&s->uvg, s->t0_us);
  s->active = 1;
}

/* Step the next bin whose centre is at or before the latest event, if any (*stepped = 0: none). */
static evaedge_status flush_one(evaedge_stream *s, evaedge_frame *frame, float *flow, int *stepped) {
  *stepped = s->active && s->uvg.have_last && s->uvg.t_next_us <= s->uvg.last_t_us;
  return *stepped ? step_bin(s, frame, flow) : EVAEDGE_OK;
}

static evaedge_status check_call(evaedge_stream *s, evaedge_frame *frame, const float *flow, size_t len,
                                 const char *fn) {
  if (!s || !frame || !flow)
    return ee_fail(EVAEDGE_ERR_ARGUMENT, "%s: NULL %s", fn, !s ? "stream" : !frame ? "frame" : "flow");
  memset(frame, 0, sizeof *frame);
  size_t need = 2 * (size_t)s->h * s->w;
  if (len < need) return ee_fail(EVAEDGE_ERR_BUFFER, "%s: flow buffer holds %zu floats, needs %zu", fn, len, need);
  return EVAEDGE_OK;
}

/* After a jump: pending bins first (one frame per call), then the new segment from t_next_us. */
static evaedge_status finish_ending(evaedge_stream *s, evaedge_frame *frame, float *flow, int has_next,
                                    int64_t t_next_us) {
  int stepped = 1;
  while (stepped && !frame->ready) {
    evaedge_status st = flush_one(s, frame, flow, &stepped);
    if (st) return st;
  }
  if (!frame->ready) {
    end_segment(s);
    s->has_t0 = has_next;
    s->t0_us = t_next_us;
  }
  return EVAEDGE_OK;
}

static evaedge_status jump_seen(evaedge_stream *s, int64_t t_us) {
  if (s->backwards_error && t_us < s->gap.prev_t_us)
    return ee_fail(EVAEDGE_ERR_EVENTS, "event time goes backwards (%lld us after %lld us)", (long long)t_us,
                   (long long)s->gap.prev_t_us);
  s->ending = 1;
  return EVAEDGE_OK;
}

EVAEDGE_API evaedge_status evaedge_stream_push(evaedge_stream *s, const evaedge_events *ev, size_t *consumed,
                                               evaedge_frame *frame, float *flow, size_t flow_len) {
  evaedge_status st = check_call(s, frame, flow, flow_len, "evaedge_stream_push");
  if (!st) st = ee_check_events(ev, "evaedge_stream_push");
  if (!st && !consumed) st = ee_fail(EVAEDGE_ERR_ARGUMENT, "evaedge_stream_push: consumed is NULL");
  if (st) return st;
  if (!s->chunk_open) s->arrival_ns = ee_now_ns();
  size_t i = 0;
  while (!st && !frame->ready) {
    if (s->ending) {
      if (i == ev->count) break; /* the event after the jump comes with the next call */
      st = finish_ending(s, frame, flow, 1, ev->t_us[i]);
      continue;
    }
    if (i == ev->count) break;
    if (!s->active) start_segment(s, ev->t_us[i]);
    int complete = 0, jump = 0;
    i = ee_uvg_add(&s->uvg, ev, i, &complete, &s->gap, &jump, &st);
    if (st) break;
    if (jump) st = jump_seen(s, ev->t_us[i]);
    else if (complete) st = take_bin(s, ev, i, 0, frame, flow);
  }
  *consumed = i;
  s->chunk_open = !st && frame->ready;
  return st;
}

EVAEDGE_API evaedge_status evaedge_stream_advance_to(evaedge_stream *s, int64_t t_us, evaedge_frame *frame,
                                                     float *flow, size_t flow_len) {
  evaedge_status st = check_call(s, frame, flow, flow_len, "evaedge_stream_advance_to");
  if (st) return st;
  if (s->ending) return finish_ending(s, frame, flow, 0, 0);
  if (!s->chunk_open) s->arrival_ns = ee_now_ns();
  while (!st && !frame->ready && s->active && s->uvg.t_next_us + s->tau_us <= t_us)
    st = take_bin(s, NULL, 0, t_us, frame, flow);
  s->chunk_open = !st && frame->ready;
  return st;
}

EVAEDGE_API evaedge_status evaedge_stream_flush(evaedge_stream *s, evaedge_frame *frame, float *flow,
                                                size_t flow_len) {
  evaedge_status st = check_call(s, frame, flow, flow_len, "evaedge_stream_flush");
  return st ? st : finish_ending(s, frame, flow, 0, 0);
}

EVAEDGE_API evaedge_status evaedge_stream_reset(evaedge_stream *s, const int64_t *t0_us) {
  if (!s) return ee_fail(EVAEDGE_ERR_ARGUMENT, "evaedge_stream_reset: stream is NULL");
  end_segment(s);
  s->accepted.count = 0;
  s->chunk_open = 0;
  s->has_t0 = t0_us != NULL;
  s->t0_us = t0_us ? *t0_us : 0;
  return EVAEDGE_OK;
}

EVAEDGE_API evaedge_status evaedge_stream_step(evaedge_stream *s, const float *bin, size_t bin_len, int reset,
                                               evaedge_frame *frame, float *flow, size_t flow_len) {
  evaedge_status st = check_call(s, frame, flow, flow_len, "evaedge_stream_step");
  if (st) return st;
  if (!bin) return ee_fail(EVAEDGE_ERR_ARGUMENT, "evaedge_stream_step: bin is NULL");
  size_t need = (size_t)s->h * s->w;
  if (bin_len < need)
    return ee_fail(EVAEDGE_ERR_BUFFER, "evaedge_stream_step: bin holds %zu floats, needs %zu", bin_len, need);
  int64_t t = ee_now_ns();
  for (int32_t y = 0; y < s->h; y++)
    memcpy(s->bin + (size_t)y * s->mw, bin + (size_t)y * s->w, (size_t)s->w * sizeof(float));
  if ((st = run_model(s, reset, flow, frame))) return st;
  frame->ready = 1;
  frame->step_ns = ee_now_ns() - t;
  return EVAEDGE_OK;
}

/* --- accept/next: the push loop for the caller (sherpa-onnx's AcceptWaveform / Decode shape) -- */
EVAEDGE_API evaedge_status evaedge_stream_accept(evaedge_stream *s, const evaedge_events *events) {
  if (!s) return ee_fail(EVAEDGE_ERR_ARGUMENT, "evaedge_stream_accept: stream is NULL");
  evaedge_status st = ee_check_events(events, "evaedge_stream_accept");
  if (st) return st;
  if (s->accepted.count)
    return ee_fail(EVAEDGE_ERR_ARGUMENT, "evaedge_stream_accept: %zu events of the previous chunk are not "
                   "taken yet (call evaedge_stream_next until it returns EVAEDGE_NO_FRAME)", s->accepted.count);
  s->accepted = *events;
  return EVAEDGE_OK;
}

EVAEDGE_API evaedge_status evaedge_stream_next(evaedge_stream *s, evaedge_frame *frame, float *flow,
                                               size_t flow_len) {
  evaedge_status st = check_call(s, frame, flow, flow_len, "evaedge_stream_next");
  evaedge_events *ev = s ? &s->accepted : NULL;
  while (!st && ev->count) {
    size_t used = 0;
    st = evaedge_stream_push(s, ev, &used, frame, flow, flow_len);
    if (st) ev->count = 0; /* the rest of a failing chunk is dropped */
    else ev->x += used, ev->y += used, ev->t_us += used, ev->p += used, ev->count -= used;
    if (!st && frame->ready) return EVAEDGE_OK;
  }
  return st ? st : EVAEDGE_NO_FRAME;
}
