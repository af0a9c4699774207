/* Internal declarations shared by the evaedge sources (not installed, not exported). */
#ifndef EVAEDGE_INTERNAL_H
#define EVAEDGE_INTERNAL_H

#include <stddef.h>
#include <stdint.h>

#include "evaedge.h"
#ifndef EE_NO_ORT /* the UVG builder and the decoders build without onnxruntime (setup.py) */
#include "onnxruntime_c_api.h"
#endif

#define EE_VERSION "0.1.0"
#define EE_ORT_API 29 /* the header's API level (onnxruntime 1.29); newer libraries serve it too */
#define EE_MAX_RANK 8

/* --- error.c: thread-local message --------------------------------------------------------- */
evaedge_status ee_fail(evaedge_status status, const char *fmt, ...)
    __attribute__((format(printf, 2, 3)));
int64_t ee_now_ns(void);
#ifndef EE_NO_ORT
/* Turns an OrtStatus into EVAEDGE_ERR_ORT (or `as`) with "what: message"; releases it. */
evaedge_status ee_ort_fail(const OrtApi *ort, OrtStatus *st, evaedge_status as, const char *what);
#endif

/* --- contract.c: the metadata contract, parsed without onnxruntime ------------------------- */
typedef struct ee_dim {
  char axis;       /* 0: literal value; 'H' or 'W': the input size divided by `value` */
  int64_t value;
} ee_dim;

typedef struct ee_state {
  char *name, *in_name, *out_name;
  int rank;
  ee_dim dims[EE_MAX_RANK];
} ee_state;

typedef struct ee_contract {
  int32_t height, width; /* 0, 0: dynamic */
  int32_t size_multiple;
  int64_t tau_us;
  int32_t bins_per_window;
  int64_t macs_per_step;
  char *normalization, *precision, *preset;
  int n_states;
  ee_state *states;
} ee_contract;

/* Returns a malloc'ed value for `key`, or NULL when absent (sets *failed on a lookup error). */
typedef char *(*ee_lookup_fn)(void *ctx, const char *key, int *failed);

evaedge_status ee_contract_parse(ee_contract *c, ee_lookup_fn lookup, void *ctx, const char *source);
void ee_contract_free(ee_contract *c);
/* Concrete size of state dim d at input size h x w (the divisibility was checked at parse time
 * for the probe size; callers check again for theirs). Returns -1 if it does not divide. */
int64_t ee_dim_resolve(const ee_dim *d, int32_t h, int32_t w);

#ifndef EE_NO_ORT
/* --- runtime.c ----------------------------------------------------------------------------- */
struct evaedge_runtime {
  const OrtApi *ort;
  OrtSession *session;
  OrtMemoryInfo *cpu;
  ee_contract contract;
  char *path;
  const char **input_names;  /* bin, reset, <s>_in ... (contract order) */
  const char **output_names; /* flow, <s>_out ... */
  size_t n_inputs, n_outputs;
  evaedge_runtime_config config; /* the session options, for the sized sessions of streams */
};

/* A session on rt's dynamic-size model with its symbolic dimensions fixed at input size h x w
 * (onnxruntime's free-dimension overrides): its shape arithmetic folds to constants, the same
 * numbers a little faster (evaedge.runtime.session does the same). */
evaedge_status ee_sized_session(const evaedge_runtime *rt, int32_t h, int32_t w, OrtSession **out);

const OrtApi *ee_ort_api(void); /* NULL (with the error set) if the library is too old */
#endif /* EE_NO_ORT */

/* --- uvg.c: the streaming UVG builder ------------------------------------------------------ */
typedef struct ee_uvg {
  int64_t t0_us, tau_us;
  int32_t height, width;
  int normalize;       /* evaedge_normalize */
  int16_t *acc;        /* [H*W][2]: A of bin j in slot j&1, of bin j+1 in the other (interleaved,
                          so an event touches one 4-byte word; int16 keeps 640x480 in L2) */
  double *wide;        /* [H*W][2]: the sums that left int16 (exact: integers below 2^53) */
  uint8_t *listed;     /* [H*W]: bit s set when the pixel is on list[s] */
  uint32_t *list[2];   /* the pixels with a side-buffer sum, per slot */
  size_t list_len[2];
  int dirty;           /* acc may hold non-zeros (a restart must clear it) */
  float *flat;         /* [H*W rounded up to 64]: the emitted bin, row-major (normalisation sums);
                          the sparse path keeps its non-zero values here, in increasing pixel order */
  uint32_t *nz;        /* [H*W]: the sparse path's non-zero pixels (flat row-major index), increasing */
  uint64_t *touched;   /* [2][words]: bit p of bitmap k&1 set when an event of period k (t_k <= t <
                          t_k + tau; bin 0's early events: period -1) hit pixel p; bin j's pixels
                          with terms are among those of periods j - 1 and j, the two bitmaps */
  size_t words;        /* 64-bit words per bitmap: ceil(H*W / 64) */
  size_t events[2];    /* events (terms) added to each slot since it opened: bounds its touched pixels */
  int dst_zeroed;      /* the caller's bins hold zeros: the sparse path writes only the non-zeros */
  int64_t sparse_max;  /* a bin whose slot took at most this many events is emitted sparsely (-1: none) */
  int64_t next;        /* j: index of the next bin to emit */
  int64_t t_next_us;   /* t_j = t0 + j*tau */
  int64_t last_t_us;   /* latest event time seen (valid when have_last) */
  int have_last;
} ee_uvg;

evaedge_status ee_uvg_init(ee_uvg *u, int64_t t0_us, int64_t tau_us, int32_t h, int32_t w, int normalize);
void ee_uvg_free(ee_uvg *u);
void ee_uvg_restart(ee_uvg *u, int64_t t0_us); /* zero the bins, next bin = 0 at t0_us */
/* The stream's time-jump test: an event earlier than its predecessor, or more than max_gap_us
 * after it, ends the segment (evaedge.runtime.FlowStream). */
typedef struct ee_gap_check {
  int have_prev;
  int64_t prev_t_us;
  int64_t max_gap_us;
} ee_gap_check;

/* Add events from ev[start..] until the next bin is complete (*complete = 1: the event at the
 * returned index closes it) or the chunk ends. With a gap check it also stops (*jump = 1) before an
 * event that jumps, and tracks the previous event time. Returns the index of the first event not
 * taken; on an error sets *status (the events before the bad one are taken). */
size_t ee_uvg_add(ee_uvg *u, const evaedge_events *ev, size_t start, int *complete, ee_gap_check *gap,
                  int *jump, evaedge_status *status);
evaedge_status ee_check_events(const evaedge_events *ev, const char *fn);
/* Write bin j (normalised per u->normalize) into dst (row stride dst_stride floats), clear its
 * slot and move on to bin j + 1. Returns t_j. */
int64_t ee_uvg_emit(ee_uvg *u, float *dst, size_t dst_stride);

#endif /* EVAEDGE_INTERNAL_H */
