/* evaedge_runtime: one onnxruntime session, its contract from the metadata, the graph checks. */
#define _POSIX_C_SOURCE 200809L /* strdup */
#include <pthread.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "internal.h"

/* --- the API table and one shared environment (onnxruntime wants one per process) ---------- */
static const OrtApi *g_ort;
static pthread_once_t g_ort_once = PTHREAD_ONCE_INIT;
static pthread_mutex_t g_env_lock = PTHREAD_MUTEX_INITIALIZER;
static OrtEnv *g_env;
static int g_env_users;

static void load_api(void) { g_ort = OrtGetApiBase()->GetApi(EE_ORT_API); }

const OrtApi *ee_ort_api(void) {
  pthread_once(&g_ort_once, load_api);
  if (!g_ort)
    ee_fail(EVAEDGE_ERR_ORT, "onnxruntime %s does not provide C API version %d (it is older than 1.%d)",
            OrtGetApiBase()->GetVersionString(), EE_ORT_API, EE_ORT_API);
  return g_ort;
}

static evaedge_status env_acquire(const OrtApi *ort) {
  evaedge_status st = EVAEDGE_OK;
  pthread_mutex_lock(&g_env_lock);
  if (!g_env) {
    OrtStatus *s = ort->CreateEnv(ORT_LOGGING_LEVEL_ERROR, "evaedge", &g_env);
    if (s) st = ee_ort_fail(ort, s, EVAEDGE_ERR_ORT, "onnxruntime environment");
  }
  if (!st) g_env_users++;
  pthread_mutex_unlock(&g_env_lock);
  return st;
}

static void env_release(const OrtApi *ort) {
  pthread_mutex_lock(&g_env_lock);
  if (--g_env_users == 0) {
    ort->ReleaseEnv(g_env);
    g_env = NULL;
  }
  pthread_mutex_unlock(&g_env_lock);
}

/* --- the session --------------------------------------------------------------------------- */
#define ORT_TRY(expr, what)                                                  \
  do {                                                                       \
    OrtStatus *s_ = (expr);                                                  \
    if (s_) return ee_ort_fail(ort, s_, EVAEDGE_ERR_ORT, what);              \
  } while (0)

/* The options evaedge.runtime.session_options() sets, so both runtimes run the same graph.
 * allow_spinning 2 (Python's spin="step") stops the spinning when each step returns. */
static evaedge_status fill_options(const OrtApi *ort, OrtSessionOptions *o, const evaedge_runtime_config *cfg) {
  const int32_t spin = cfg ? cfg->allow_spinning : 0;
  if (spin < 0 || spin > 2)
    return ee_fail(EVAEDGE_ERR_ARGUMENT, "allow_spinning must be 0, 1 or 2, got %d", (int)spin);
  ORT_TRY(ort->SetIntraOpNumThreads(o, cfg ? cfg->intra_op_threads : 0), "session options");
  ORT_TRY(ort->SetInterOpNumThreads(o, 1), "session options");
  ORT_TRY(ort->SetSessionExecutionMode(o, ORT_SEQUENTIAL), "session options");
  ORT_TRY(ort->SetSessionGraphOptimizationLevel(o, ORT_ENABLE_ALL), "session options");
  ORT_TRY(ort->AddSessionConfigEntry(o, "session.intra_op.allow_spinning", spin ? "1" : "0"), "session options");
  ORT_TRY(ort->AddSessionConfigEntry(o, "session.inter_op.allow_spinning", "0"), "session options");
  ORT_TRY(ort->AddSessionConfigEntry(o, "session.force_spinning_stop", spin == 2 ? "1" : "0"), "session options");
  ORT_TRY(ort->SetSessionLogSeverityLevel(o, 3), "session options");
  return EVAEDGE_OK;
}

static evaedge_status open_session(evaedge_runtime *rt, const evaedge_runtime_config *cfg) {
  const OrtApi *ort = rt->ort;
  OrtSessionOptions *opts = NULL;
  ORT_TRY(ort->CreateSessionOptions(&opts), "session options");
  evaedge_status st = fill_options(ort, opts, cfg);
  if (!st) {
    OrtStatus *s = ort->CreateSession(g_env, rt->path, opts, &rt->session);
    if (s) {
      char what[1200];
      snprintf(what, sizeof what, "%s: not a loadable ONNX model", rt->path);
      st = ee_ort_fail(ort, s, EVAEDGE_ERR_MODEL, what);
    }
  }
  ort->ReleaseSessionOptions(opts);
  return st;
}

/* The concrete size of dimension k of input `name` at input size h x w (-1: not known). */
static int64_t input_dim(const evaedge_runtime *rt, const char *name, size_t k, int32_t h, int32_t w) {
  const int64_t image[4] = {1, 1, h, w};
  if (!strcmp(name, "bin")) return k < 4 ? image[k] : -1;
  if (!strcmp(name, "reset")) return 1;
  for (int i = 0; i < rt->contract.n_states; i++) {
    const ee_state *st = &rt->contract.states[i];
    if (!strcmp(name, st->in_name)) return (int)k < st->rank ? ee_dim_resolve(&st->dims[k], h, w) : -1;
  }
  return -1;
}

/* Each symbolic dimension of input i (its dim_param, e.g. "H/8") fixed at its size at h x w. */
static evaedge_status override_input_dims(const evaedge_runtime *rt, OrtSessionOptions *o, size_t i,
                                          OrtAllocator *alloc, int32_t h, int32_t w) {
  const OrtApi *ort = rt->ort;
  char *name = NULL;
  OrtTypeInfo *info = NULL;
  const OrtTensorTypeAndShapeInfo *t = NULL;
  const char *params[EE_MAX_RANK] = {0};
  size_t rank = 0;
  OrtStatus *s = ort->SessionGetInputName(rt->session, i, alloc, &name);
  if (!s) s = ort->SessionGetInputTypeInfo(rt->session, i, &info);
  if (!s) s = ort->CastTypeInfoToTensorInfo(info, &t);
  if (!s && t) s = ort->GetDimensionsCount(t, &rank);
  if (!s && t && rank <= EE_MAX_RANK) s = ort->GetSymbolicDimensions(t, params, rank);
  for (size_t k = 0; !s && t && rank <= EE_MAX_RANK && k < rank; k++) {
    const int64_t v = input_dim(rt, name, k, h, w);
    if (params[k] && *params[k] && v > 0) s = ort->AddFreeDimensionOverrideByName(o, params[k], v);
  }
  if (info) ort->ReleaseTypeInfo(info);
  if (name) {
    OrtStatus *fs = ort->AllocatorFree(alloc, name);
    if (fs) ort->ReleaseStatus(fs);
  }
  return s ? ee_ort_fail(ort, s, EVAEDGE_ERR_ORT, "fixing the model's dimensions") : EVAEDGE_OK;
}

evaedge_status ee_sized_session(const evaedge_runtime *rt, int32_t h, int32_t w, OrtSession **out) {
  const OrtApi *ort = rt->ort;
  OrtSessionOptions *opts = NULL;
  OrtAllocator *alloc = NULL;
  size_t count = 0;
  *out = NULL;
  ORT_TRY(ort->GetAllocatorWithDefaultOptions(&alloc), "allocator");
  ORT_TRY(ort->SessionGetInputCount(rt->session, &count), "graph I/O");
  ORT_TRY(ort->CreateSessionOptions(&opts), "session options");
  evaedge_status st = fill_options(ort, opts, &rt->config);
  for (size_t i = 0; i < count && !st; i++) st = override_input_dims(rt, opts, i, alloc, h, w);
  if (!st) {
    OrtStatus *s = ort->CreateSession(g_env, rt->path, opts, out);
    if (s) st = ee_ort_fail(ort, s, EVAEDGE_ERR_ORT, "the model at a fixed size");
  }
  ort->ReleaseSessionOptions(opts);
  return st;
}

/* --- the contract from ModelMetadataLookupCustomMetadataMap -------------------------------- */
typedef struct meta_ctx {
  const OrtApi *ort;
  OrtModelMetadata *meta;
  OrtAllocator *alloc;
} meta_ctx;

static char *meta_lookup(void *ctx, const char *key, int *failed) {
  meta_ctx *m = ctx;
  char *value = NULL, *copy = NULL;
  OrtStatus *s = m->ort->ModelMetadataLookupCustomMetadataMap(m->meta, m->alloc, key, &value);
  if (s) {
    ee_ort_fail(m->ort, s, EVAEDGE_ERR_ORT, "reading the model metadata");
    *failed = 1;
    return NULL;
  }
  if (value) {
    copy = strdup(value);
    OrtStatus *fs = m->ort->AllocatorFree(m->alloc, value);
    if (fs) m->ort->ReleaseStatus(fs);
    if (!copy) {
      ee_fail(EVAEDGE_ERR_MEMORY, "out of memory");
      *failed = 1;
    }
  }
  return copy;
}

static evaedge_status read_contract(evaedge_runtime *rt) {
  const OrtApi *ort = rt->ort;
  meta_ctx m = {ort, NULL, NULL};
  ORT_TRY(ort->GetAllocatorWithDefaultOptions(&m.alloc), "allocator");
  ORT_TRY(ort->SessionGetModelMetadata(rt->session, &m.meta), "reading the model metadata");
  evaedge_status st = ee_contract_parse(&rt->contract, meta_lookup, &m, rt->path);
  ort->ReleaseModelMetadata(m.meta);
  return st;
}

/* --- checking the graph's inputs and outputs against the contract -------------------------- */
typedef struct io_shape {
  int rank;
  int64_t dims[EE_MAX_RANK]; /* -1: not known here (dynamic) */
} io_shape;

/* The shape the contract promises for each named input/output (-1 where it depends on H, W). */
static io_shape expected_shape(const ee_contract *c, const char *name) {
  io_shape e = {0, {0}};
  int64_t h = c->height ? c->height : -1, w = c->width ? c->width : -1;
  if (!strcmp(name, "bin") || !strcmp(name, "flow")) {
    e.rank = 4;
    e.dims[0] = 1, e.dims[1] = !strcmp(name, "bin") ? 1 : 2, e.dims[2] = h, e.dims[3] = w;
    return e;
  }
  if (!strcmp(name, "reset")) return (io_shape){1, {1}};
  for (int i = 0; i < c->n_states; i++) {
    const ee_state *s = &c->states[i];
    if (strcmp(name, s->in_name) && strcmp(name, s->out_name)) continue;
    e.rank = s->rank;
    for (int k = 0; k < s->rank; k++)
      e.dims[k] = (s->dims[k].axis && !c->height) ? -1 : ee_dim_resolve(&s->dims[k], c->height, c->width);
  }
  return e;
}

static evaedge_status check_arg(evaedge_runtime *rt, OrtTypeInfo *info, const char *name) {
  const OrtApi *ort = rt->ort;
  const OrtTensorTypeAndShapeInfo *t = NULL;
  ONNXTensorElementDataType type = ONNX_TENSOR_ELEMENT_DATA_TYPE_UNDEFINED;
  size_t rank = 0;
  int64_t dims[EE_MAX_RANK];
  ORT_TRY(ort->CastTypeInfoToTensorInfo(info, &t), "graph I/O");
  if (!t) return ee_fail(EVAEDGE_ERR_CONTRACT, "%s: '%s' is not a tensor", rt->path, name);
  ORT_TRY(ort->GetTensorElementType(t, &type), "graph I/O");
  if (type != ONNX_TENSOR_ELEMENT_DATA_TYPE_FLOAT)
    return ee_fail(EVAEDGE_ERR_CONTRACT, "%s: '%s' is not float32, the contract says float32", rt->path, name);
  ORT_TRY(ort->GetDimensionsCount(t, &rank), "graph I/O");
  io_shape e = expected_shape(&rt->contract, name);
  if (rank > EE_MAX_RANK || (int)rank != e.rank)
    return ee_fail(EVAEDGE_ERR_CONTRACT, "%s: '%s' has rank %zu in the graph but %d by its contract "
                   "metadata", rt->path, name, rank, e.rank);
  ORT_TRY(ort->GetDimensions(t, dims, rank), "graph I/O");
  for (size_t k = 0; k < rank; k++)
    if (dims[k] > 0 && e.dims[k] > 0 && dims[k] != e.dims[k])
      return ee_fail(EVAEDGE_ERR_CONTRACT, "%s: '%s' has size %lld in dimension %zu in the graph but "
                     "%lld by its contract metadata", rt->path, name, (long long)dims[k], k,
                     (long long)e.dims[k]);
  return EVAEDGE_OK;
}

static int index_of(const char *const *names, size_t n, const char *name) {
  for (size_t i = 0; i < n; i++)
    if (!strcmp(names[i], name)) return (int)i;
  return -1;
}

static evaedge_status report_missing(const evaedge_runtime *rt, const char *const *want, size_t n_want,
                                     const unsigned char *seen) {
  char list[512] = "";
  for (size_t k = 0; k < n_want; k++)
    if (!seen[k] && strlen(list) + strlen(want[k]) + 3 < sizeof list) {
      if (*list) strcat(list, ", ");
      strcat(list, want[k]);
    }
  return ee_fail(EVAEDGE_ERR_CONTRACT, "%s: graph I/O does not match its contract (missing %s)", rt->path, list);
}

/* Every wanted name present (inputs: and nothing else), each a float tensor of the right shape. */
static evaedge_status check_side(evaedge_runtime *rt, int inputs) {
  const OrtApi *ort = rt->ort;
  OrtAllocator *alloc = NULL;
  size_t count = 0;
  const char *const *want = inputs ? rt->input_names : rt->output_names;
  size_t n_want = inputs ? rt->n_inputs : rt->n_outputs;
  ORT_TRY(ort->GetAllocatorWithDefaultOptions(&alloc), "allocator");
  ORT_TRY((inputs ? ort->SessionGetInputCount : ort->SessionGetOutputCount)(rt->session, &count), "graph I/O");
  unsigned char *seen = calloc(n_want, 1);
  if (!seen) return ee_fail(EVAEDGE_ERR_MEMORY, "out of memory");
  evaedge_status st = EVAEDGE_OK;
  for (size_t i = 0; i < count && !st; i++) {
    char *name = NULL;
    OrtTypeInfo *info = NULL;
    OrtStatus *s = (inputs ? ort->SessionGetInputName : ort->SessionGetOutputName)(rt->session, i, alloc, &name);
    if (!s) s = (inputs ? ort->SessionGetInputTypeInfo : ort->SessionGetOutputTypeInfo)(rt->session, i, &info);
    int k = s ? -1 : index_of(want, n_want, name);
    if (s) {
      st = ee_ort_fail(ort, s, EVAEDGE_ERR_ORT, "graph I/O");
    } else if (k >= 0) {
      seen[k] = 1;
      st = check_arg(rt, info, name);
    } else if (inputs) {
      st = ee_fail(EVAEDGE_ERR_CONTRACT, "%s: graph I/O does not match its contract (unexpected input %s)",
                   rt->path, name);
    }
    if (info) ort->ReleaseTypeInfo(info);
    if (name && (s = ort->AllocatorFree(alloc, name))) ort->ReleaseStatus(s);
  }
  if (!st && memchr(seen, 0, n_want)) st = report_missing(rt, want, n_want, seen);
  free(seen);
  return st;
}

static evaedge_status build_names(evaedge_runtime *rt) {
  const ee_contract *c = &rt->contract;
  rt->n_inputs = 2 + (size_t)c->n_states;
  rt->n_outputs = 1 + (size_t)c->n_states;
  rt->input_names = calloc(rt->n_inputs, sizeof *rt->input_names);
  rt->output_names = calloc(rt->n_outputs, sizeof *rt->output_names);
  if (!rt->input_names || !rt->output_names) return ee_fail(EVAEDGE_ERR_MEMORY, "out of memory");
  rt->input_names[0] = "bin";
  rt->input_names[1] = "reset";
  rt->output_names[0] = "flow";
  for (int i = 0; i < c->n_states; i++) {
    rt->input_names[2 + i] = c->states[i].in_name;
    rt->output_names[1 + i] = c->states[i].out_name;
  }
  return EVAEDGE_OK;
}

static evaedge_status check_file(const char *path) {
  FILE *f = fopen(path, "rb");
  if (!f) return ee_fail(EVAEDGE_ERR_IO, "%s: no such model file (or not readable)", path);
  fclose(f);
  return EVAEDGE_OK;
}

static evaedge_status runtime_init(evaedge_runtime *rt, const evaedge_runtime_config *cfg) {
  const OrtApi *ort = rt->ort;
  evaedge_status st = open_session(rt, cfg);
  if (!st) st = read_contract(rt);
  if (!st && !strcmp(rt->contract.normalization, "window"))
    st = ee_fail(EVAEDGE_ERR_CONTRACT, "%s: model uses window normalisation, which needs the whole "
                 "window before its first bin; streaming needs a per-bin model", rt->path);
  if (!st) st = build_names(rt);
  if (!st) st = check_side(rt, 1);
  if (!st) st = check_side(rt, 0);
  if (!st) {
    OrtStatus *s = ort->CreateCpuMemoryInfo(OrtArenaAllocator, OrtMemTypeDefault, &rt->cpu);
    if (s) st = ee_ort_fail(ort, s, EVAEDGE_ERR_ORT, "memory info");
  }
  return st;
}

EVAEDGE_API evaedge_status evaedge_runtime_create(const char *model_path, const evaedge_runtime_config *config,
                                                  evaedge_runtime **out) {
  if (!out) return ee_fail(EVAEDGE_ERR_ARGUMENT, "evaedge_runtime_create: out is NULL");
  *out = NULL;
  if (!model_path) return ee_fail(EVAEDGE_ERR_ARGUMENT, "evaedge_runtime_create: model_path is NULL");
  if (config && (config->intra_op_threads < 0 || config->intra_op_threads > 1024))
    return ee_fail(EVAEDGE_ERR_ARGUMENT, "evaedge_runtime_create: intra_op_threads must be 0..1024, got %d",
                   config->intra_op_threads);
  evaedge_status st = check_file(model_path);
  if (st) return st;
  const OrtApi *ort = ee_ort_api();
  if (!ort) return EVAEDGE_ERR_ORT;
  if ((st = env_acquire(ort))) return st;
  evaedge_runtime *rt = calloc(1, sizeof *rt);
  if (!rt || !(rt->path = strdup(model_path))) {
    free(rt);
    env_release(ort);
    return ee_fail(EVAEDGE_ERR_MEMORY, "out of memory");
  }
  rt->ort = ort;
  if (config) rt->config = *config;
  if ((st = runtime_init(rt, config))) {
    evaedge_runtime_destroy(rt);
    return st;
  }
  *out = rt;
  return EVAEDGE_OK;
}

EVAEDGE_API void evaedge_runtime_destroy(evaedge_runtime *rt) {
  if (!rt) return;
  const OrtApi *ort = rt->ort;
  if (rt->cpu) ort->ReleaseMemoryInfo(rt->cpu);
  if (rt->session) ort->ReleaseSession(rt->session);
  ee_contract_free(&rt->contract);
  free(rt->input_names);
  free(rt->output_names);
  free(rt->path);
  free(rt);
  env_release(ort);
}

EVAEDGE_API evaedge_status evaedge_runtime_info(const evaedge_runtime *rt, evaedge_model_info *out) {
  if (!rt || !out) return ee_fail(EVAEDGE_ERR_ARGUMENT, "evaedge_runtime_info: NULL %s", rt ? "out" : "runtime");
  const ee_contract *c = &rt->contract;
  out->height = c->height;
  out->width = c->width;
  out->size_multiple = c->size_multiple;
  out->tau_us = c->tau_us;
  out->bins_per_window = c->bins_per_window;
  out->num_states = c->n_states;
  out->macs_per_step = c->macs_per_step;
  out->normalization = c->normalization;
  out->precision = c->precision;
  out->preset = c->preset;
  return EVAEDGE_OK;
}
