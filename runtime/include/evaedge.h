/*
 * evaedge.h: the evaedge C runtime, EVA-Flow optical flow from event streams on onnxruntime.
 *
 * What it does
 *   Loads an evaedge step graph (ONNX; its contract, i.e. input size, tau_us, bins per window and
 *   the recurrent state shapes, is read from the model's metadata), takes event arrays
 *   (x, y, t_us, p) in chunks of any size, builds Unified Voxel Grid bins exactly as the Python
 *   `evaedge.uvg` does (bin j centred at t0 + j*tau, triangle weight over (t_j - tau, t_j + tau),
 *   per-bin normalisation over the non-zero pixels), chains windows as docs/design.md says (the
 *   first bin starts a window and its flow is dropped; every N-1 bins one reset step gives the
 *   window's final flow and starts the next window) and hands back one flow frame per bin:
 *   (t_us, window_start_us, flow[2][H][W]), the displacement in pixels from window_start_us to t_us.
 *   Models with dynamic height/width are run at the sensor size padded up to their size multiple
 *   (32) with zeros at the bottom/right; the flow is cropped back to the sensor size.
 *   Events must come in time order (non-decreasing t_us). Coordinates are integer pixels; tau is
 *   1 .. 2^30 us (above 32767 us exact too, through a slower path).
 *
 * Ownership and threads
 *   - Every evaedge_*_create() hands out a handle that the caller frees with the matching
 *     evaedge_*_destroy(); destroy functions accept NULL. A stream keeps a pointer to its runtime:
 *     destroy all streams of a runtime before the runtime.
 *   - Buffers (events, bins, flow) always belong to the caller; the library only reads or fills them
 *     during the call and keeps no pointer to them. Strings returned by the library are owned by it
 *     (by the runtime for evaedge_model_info, static for versions and status names).
 *   - An evaedge_runtime is immutable after creation and may be shared by any number of threads,
 *     each with its own streams. An evaedge_stream is not thread-safe: one thread at a time.
 *   - Every call returns an evaedge_status (EVAEDGE_OK = 0); on failure evaedge_last_error() gives a
 *     one-line message for the calling thread. No call exits or aborts the process.
 *   - Creating a stream allocates everything it needs; pushing events and stepping bins allocate
 *     nothing in this library (onnxruntime may use its own arena inside a step).
 *
 * Usage in five steps
 *   1. evaedge_runtime_create("model.onnx", NULL, &rt);          NULL config: defaults
 *   2. evaedge_stream_config sc = {0}; sc.height = 480; sc.width = 640;   windows from the 1st event
 *      evaedge_stream_create(rt, &sc, &s);
 *   3. evaedge_stream_flow_shape(s, shape); float *flow = malloc(shape[0]*shape[1]*shape[2]*4);
 *   4. for each chunk of events: evaedge_events ev = {x, y, t_us, p, n}; evaedge_stream_accept(s, &ev);
 *          while (evaedge_stream_next(s, &frame, flow, len) == EVAEDGE_OK)
 *            use(frame.t_us, frame.window_start_us, flow);       then EVAEDGE_NO_FRAME: chunk used up
 *      (the same by hand: evaedge_stream_push(s, &ev, &used, ...) and push the rest again)
 *      at the end: while (evaedge_stream_flush(s, &frame, flow, len) == EVAEDGE_OK && frame.ready) use(...);
 *   5. evaedge_stream_destroy(s); evaedge_runtime_destroy(rt); free(flow);
 *   Check every status; on failure print evaedge_last_error().
 */
#ifndef EVAEDGE_H
#define EVAEDGE_H

#include <stddef.h>
#include <stdint.h>

#if defined(_WIN32)
#define EVAEDGE_API __declspec(dllexport)
#elif defined(__GNUC__)
#define EVAEDGE_API __attribute__((visibility("default")))
#else
#define EVAEDGE_API
#endif

#ifdef __cplusplus
extern "C" {
#endif

/** Result of every call. EVAEDGE_OK is 0; anything else but EVAEDGE_NO_FRAME is a failure and comes
 *  with evaedge_last_error(). */
typedef enum evaedge_status {
  EVAEDGE_OK = 0,
  EVAEDGE_ERR_ARGUMENT = 1, /**< NULL handle or pointer, bad size, bad config value */
  EVAEDGE_ERR_IO = 2,       /**< a file that is missing or cannot be read or written */
  EVAEDGE_ERR_MODEL = 3,    /**< a file onnxruntime cannot load as a model */
  EVAEDGE_ERR_CONTRACT = 4, /**< the model has no evaedge contract or does not match it */
  EVAEDGE_ERR_ORT = 5,      /**< onnxruntime failed (environment, session, step) */
  EVAEDGE_ERR_MEMORY = 6,   /**< out of memory */
  EVAEDGE_ERR_BUFFER = 7,   /**< a caller buffer is smaller than the query function says */
  EVAEDGE_ERR_EVENTS = 8,   /**< an event outside the sensor, or time going backwards: an event before a
                                 bin already emitted, or (backwards_error = 1) before its predecessor */
  EVAEDGE_NO_FRAME = 9      /**< not a failure: evaedge_stream_next has taken all accepted events and
                                 has no frame; accept the next chunk */
} evaedge_status;

/** Message of the latest failing call on this thread ("" if none). Successful calls leave it. */
EVAEDGE_API const char *evaedge_last_error(void);
/** Static name of a status, e.g. "EVAEDGE_ERR_CONTRACT". */
EVAEDGE_API const char *evaedge_status_name(evaedge_status status);
/** This library's version, e.g. "0.1.0" (static string). */
EVAEDGE_API const char *evaedge_version(void);
/** The version of the onnxruntime library in use, e.g. "1.32.0" (owned by onnxruntime). */
EVAEDGE_API const char *evaedge_ort_version(void);

/* ---------------------------------------------------------------------------------------------- */
/* Runtime: one loaded step graph and its contract.                                               */

typedef struct evaedge_runtime evaedge_runtime;

/** Runtime options; a zeroed struct (or NULL) means the defaults. */
typedef struct evaedge_runtime_config {
  int32_t intra_op_threads; /**< 0: onnxruntime's default (one per physical core) */
  int32_t allow_spinning;   /**< 0: idle worker threads sleep (default); 1: they spin, also between
                                 steps; 2: they spin while a step runs and stop when it returns */
} evaedge_runtime_config;

/** The contract read from the model's metadata. Strings are owned by the runtime. */
typedef struct evaedge_model_info {
  int32_t height, width;      /**< fixed input size; 0 and 0 for a dynamic-size model */
  int32_t size_multiple;      /**< a dynamic model's input sides are multiples of this */
  int64_t tau_us;             /**< bin spacing the model was trained with */
  int32_t bins_per_window;    /**< N: a window spans (N-1)*tau */
  int32_t num_states;         /**< recurrent state tensors */
  int64_t macs_per_step;      /**< conv MACs per step at macs_resolution (metadata, may be 0) */
  const char *normalization;  /**< "bin" or "none" ("window" models are refused) */
  const char *precision;      /**< "fp32", "fp16", "int8" */
  const char *preset;         /**< the model preset name */
} evaedge_model_info;

/**
 * Load `model_path` and check its contract (metadata and graph inputs/outputs).
 * @param config NULL or a zero-initialised struct for the defaults.
 * @param out receives the runtime on success (NULL on failure); free it with evaedge_runtime_destroy().
 * @return EVAEDGE_ERR_IO (no such file), EVAEDGE_ERR_MODEL (not loadable), EVAEDGE_ERR_CONTRACT
 *         (no or mismatching evaedge metadata), EVAEDGE_ERR_ORT, EVAEDGE_ERR_ARGUMENT.
 */
EVAEDGE_API evaedge_status evaedge_runtime_create(const char *model_path,
                                                  const evaedge_runtime_config *config,
                                                  evaedge_runtime **out);
/** Free a runtime (NULL is fine). Destroy its streams first. */
EVAEDGE_API void evaedge_runtime_destroy(evaedge_runtime *runtime);
/** Fill `out` with the model's contract; the strings live as long as the runtime. */
EVAEDGE_API evaedge_status evaedge_runtime_info(const evaedge_runtime *runtime, evaedge_model_info *out);

/* ---------------------------------------------------------------------------------------------- */
/* Events and frames.                                                                             */

/** A chunk of events in time order, as parallel arrays (the caller owns them). */
typedef struct evaedge_events {
  const uint16_t *x;   /**< column, 0 <= x < width */
  const uint16_t *y;   /**< row, 0 <= y < height */
  const int64_t *t_us; /**< absolute time in microseconds, non-decreasing */
  const uint8_t *p;    /**< polarity 0 (OFF, counts -1) or 1 (ON, counts +1) */
  size_t count;
} evaedge_events;

/** One pass over a chunk's arrays: what a caller checks before pushing it (evaedge.native.uvg_native
 *  uses it instead of four numpy passes). For count == 0, outside is 0, sorted 1, t_min_us 0. */
typedef struct evaedge_events_summary {
  int64_t t_min_us; /**< the earliest time */
  int32_t outside;  /**< 1: some event has x >= width or y >= height */
  int32_t sorted;   /**< 1: t_us is non-decreasing (a backward step of 2^63 us or more is not seen) */
} evaedge_events_summary;

EVAEDGE_API evaedge_status evaedge_events_summarize(const evaedge_events *events, int32_t width,
                                                    int32_t height, evaedge_events_summary *out);

/** What a push/advance/flush/step call produced. When ready is 0, nothing else is meaningful. */
typedef struct evaedge_frame {
  int32_t ready;           /**< 1: a frame was produced and the caller's buffer is filled */
  int32_t bin_in_window;   /**< 1 .. N-1: the bin's index inside its window */
  int64_t bin_index;       /**< j: the bin's index counted from t0 */
  int64_t t_us;            /**< the bin centre t0 + j*tau */
  int64_t window_start_us; /**< flow is the displacement from window_start_us to t_us */
  int64_t step_ns;         /**< wall time of this bin's step: normalise, pad, run, crop */
  int64_t ort_ns;          /**< of which onnxruntime's Run */
} evaedge_frame;

/* ---------------------------------------------------------------------------------------------- */
/* UVG builder alone (no model): the bins evaedge.uvg.UVGStream gives.                            */

typedef struct evaedge_uvg evaedge_uvg;

typedef enum evaedge_normalize {
  EVAEDGE_NORMALIZE_BIN = 0, /**< per bin: over non-zero pixels, subtract mean, divide by std */
  EVAEDGE_NORMALIZE_NONE = 1
} evaedge_normalize;

typedef struct evaedge_uvg_config {
  int64_t t0_us;         /**< centre of bin 0 */
  int64_t tau_us;        /**< bin spacing, > 0 */
  int32_t height, width; /**< sensor size, > 0 */
  int32_t normalize;     /**< an evaedge_normalize value */
} evaedge_uvg_config;

/** Create a streaming UVG builder; free with evaedge_uvg_destroy(). */
EVAEDGE_API evaedge_status evaedge_uvg_create(const evaedge_uvg_config *config, evaedge_uvg **out);
/** Free a builder (NULL is fine). */
EVAEDGE_API void evaedge_uvg_destroy(evaedge_uvg *uvg);
/**
 * Add events until the next bin j is complete (an event with t >= t_j + tau), then write it.
 * @param consumed how many events of `events` were taken; push the rest again.
 * @param frame frame->ready = 1 when `bin` (height*width floats, row-major) holds bin j;
 *        t_us and bin_index are set, step_ns is the time spent writing the bin (the window
 *        fields and ort_ns are 0).
 * @param bin_len capacity of `bin` in floats (>= height*width).
 */
EVAEDGE_API evaedge_status evaedge_uvg_push(evaedge_uvg *uvg, const evaedge_events *events,
                                            size_t *consumed, evaedge_frame *frame, float *bin,
                                            size_t bin_len);
/** Quiet sensor: emit the next bin if t_j + tau <= t_us (call again until frame->ready == 0). */
EVAEDGE_API evaedge_status evaedge_uvg_advance_to(evaedge_uvg *uvg, int64_t t_us,
                                                  evaedge_frame *frame, float *bin, size_t bin_len);
/** End of stream: emit the next bin if its centre t_j <= the latest event time seen (call again
 *  until frame->ready == 0). */
EVAEDGE_API evaedge_status evaedge_uvg_flush(evaedge_uvg *uvg, evaedge_frame *frame, float *bin,
                                             size_t bin_len);
/**
 * Whether the `bin` buffers of the following push/advance_to/flush calls hold zeros: 0 (the
 * default) unknown, every emitted bin is written whole; 1 all zeros (e.g. fresh from calloc or an
 * anonymous mmap), so a bin with few events writes only its non-zero pixels: the memory that a
 * near-silent sensor's bins leave at zero is never touched. Stays set until changed.
 */
EVAEDGE_API evaedge_status evaedge_uvg_set_zeroed_bins(evaedge_uvg *uvg, int zeroed);

/* ---------------------------------------------------------------------------------------------- */
/* Stream: events in, flow frames out.                                                            */

typedef struct evaedge_stream evaedge_stream;

/** Stream options; a zeroed struct means the model's values and windows from the first event. */
typedef struct evaedge_stream_config {
  int32_t has_t0;          /**< 1: the first window starts at t0_us; 0: at the first event */
  int64_t t0_us;           /**< start of the first window = centre of bin 0 (absolute us) */
  int32_t height, width;   /**< sensor size; 0: the model's fixed size (required for dynamic models) */
  int64_t tau_us;          /**< 0: the model's tau_us */
  int32_t bins_per_window; /**< 0: the model's bins_per_window (N >= 2) */
  int32_t backwards_error; /**< 0: an event earlier than its predecessor starts a new segment;
                                1: it is an EVAEDGE_ERR_EVENTS error */
  /** 1: live mode, as evaedge.runtime.FlowStream(live=True): when a completed bin would get its flow
   *  later than the latency budget after it completed, the bins completed by the rest of the chunk
   *  (up to a time jump) are dropped but the newest, where a new window starts; a window never
   *  skips a bin. A new window starts at a fresh bin: with no window open, at the chunk's newest
   *  once the next bin is tau stale; once the model has stepped for tau since the chunk came, its
   *  late bins all go, newest too, and the next chunk starts the window. Hand over everything that
   *  has arrived in one chunk; a call that follows one which returned a frame continues the same
   *  chunk. A live stream runs the model twice, untimed, when it is created (warm-up). */
  int32_t live;
  int64_t latency_budget_us; /**< live: 0 = tau + 2 x the median of the last 16 steps (+1 step for
                                  a window's first frame) */
  /** live: CLOCK_MONOTONIC ns at which the sensor delivered stream time t_us (a bin completes when
   *  t_j + tau is delivered); NULL: a bin completes when its chunk arrived. */
  int64_t (*clock_ns)(int64_t t_us, void *user);
  void *clock_user;
} evaedge_stream_config;

/**
 * Create a stream on `runtime` (which must outlive it): allocates the UVG builder, the padded model
 * input, the flow output and two sets of state buffers; starts at the zero state.
 * A fixed-size model needs a sensor no larger than its input (smaller sensors are zero-padded).
 * Segments, as evaedge.runtime.FlowStream: an event earlier than the one before it, or more than
 * one window ((N-1)*tau) after it, ends the segment (its pending bins are flushed and stepped) and
 * starts a new one, windows from that event, at the zero state.
 */
EVAEDGE_API evaedge_status evaedge_stream_create(const evaedge_runtime *runtime,
                                                 const evaedge_stream_config *config,
                                                 evaedge_stream **out);
/** Free a stream (NULL is fine). */
EVAEDGE_API void evaedge_stream_destroy(evaedge_stream *stream);
/** shape = {2, H, W} at the sensor size: a flow buffer holds 2*H*W floats (x plane, then y plane). */
EVAEDGE_API evaedge_status evaedge_stream_flow_shape(const evaedge_stream *stream, size_t shape[3]);
/**
 * Take events until a flow frame is ready or the chunk is used up. Runs one model step per
 * completed bin (the first bin's flow is dropped, so it may run a step and still return no frame).
 * @param consumed events taken from `events`; call again with the rest until all are consumed.
 * @param frame frame->ready = 1 when `flow` (flow_len >= 2*H*W floats) holds a new frame.
 */
EVAEDGE_API evaedge_status evaedge_stream_push(evaedge_stream *stream, const evaedge_events *events,
                                               size_t *consumed, evaedge_frame *frame, float *flow,
                                               size_t flow_len);
/** Quiet sensor: time has reached t_us; steps the next bin with t_j + tau <= t_us, if any.
 *  Call again until frame->ready == 0 and no bin is left. */
EVAEDGE_API evaedge_status evaedge_stream_advance_to(evaedge_stream *stream, int64_t t_us,
                                                     evaedge_frame *frame, float *flow,
                                                     size_t flow_len);
/** End of stream: steps the remaining bins whose centre is <= the latest event time, one per call;
 *  call until frame->ready == 0. Then the stream is reset: the next event starts a new window. */
EVAEDGE_API evaedge_status evaedge_stream_flush(evaedge_stream *stream, evaedge_frame *frame,
                                                float *flow, size_t flow_len);
/** Live mode: bins dropped so far to stay live (0 without live mode). */
EVAEDGE_API int64_t evaedge_stream_dropped_bins(const evaedge_stream *stream);
/** Start over without flushing: zero state, empty bins, accepted events forgotten; the next window
 *  starts at *t0_us, or at the next event when t0_us is NULL. */
EVAEDGE_API evaedge_status evaedge_stream_reset(evaedge_stream *stream, const int64_t *t0_us);
/**
 * Convenience, sherpa-onnx style (the push loop done for the caller, still allocation-free):
 *     evaedge_stream_accept(s, &events);
 *     while ((st = evaedge_stream_next(s, &frame, flow, len)) == EVAEDGE_OK) use(&frame, flow);
 *     if (st != EVAEDGE_NO_FRAME) fail(st);
 * accept only records the chunk: its arrays must stay valid, unchanged, until evaedge_stream_next
 * returns EVAEDGE_NO_FRAME (or an error, which drops the rest of the chunk) or the stream is reset
 * or destroyed. Accepting while events of the previous chunk are left is EVAEDGE_ERR_ARGUMENT.
 * next pushes the accepted events (evaedge_stream_push) until a frame is ready (EVAEDGE_OK,
 * frame->ready = 1) or none are left (EVAEDGE_NO_FRAME, frame->ready = 0). End of stream: flush.
 */
EVAEDGE_API evaedge_status evaedge_stream_accept(evaedge_stream *stream, const evaedge_events *events);
EVAEDGE_API evaedge_status evaedge_stream_next(evaedge_stream *stream, evaedge_frame *frame, float *flow,
                                               size_t flow_len);
/**
 * Low level: one model step on a bin the caller built (height*width floats at the sensor size,
 * already normalised) with the given reset flag; updates the stream's recurrent state, not its
 * UVG builder or window count. frame->ready is always 1; the window fields are 0.
 */
EVAEDGE_API evaedge_status evaedge_stream_step(evaedge_stream *stream, const float *bin,
                                               size_t bin_len, int reset, evaedge_frame *frame,
                                               float *flow, size_t flow_len);

#ifdef __cplusplus
}
#endif
#endif /* EVAEDGE_H */
