/* The step contract from the model metadata: the same keys and checks as evaedge/contract.py. */
#include <ctype.h>
#include <errno.h>
#include <stdlib.h>
#include <string.h>

#include "internal.h"

static const char *const required_keys[] = {
    "evaedge.contract", "height", "width", "tau_us", "bins_per_window", "normalization",
    "state_names", "state_shapes", "precision", "macs_per_step", "params", "preset",
    "checkpoint_sha256", "evaedge_version"};
#define N_REQUIRED (sizeof required_keys / sizeof required_keys[0])
enum { K_CONTRACT, K_HEIGHT, K_WIDTH, K_TAU, K_BINS, K_NORM, K_NAMES, K_SHAPES, K_PRECISION, K_MACS,
       K_PARAMS, K_PRESET };

static char *dup_range(const char *s, size_t n) {
  char *out = malloc(n + 1);
  if (out) {
    memcpy(out, s, n);
    out[n] = '\0';
  }
  return out;
}

static char *concat(const char *a, const char *b) {
  size_t na = strlen(a), nb = strlen(b);
  char *out = malloc(na + nb + 1);
  if (out) {
    memcpy(out, a, na);
    memcpy(out + na, b, nb + 1);
  }
  return out;
}

/* A decimal integer with optional surrounding spaces, like Python's int(). */
static int parse_int(const char *s, int64_t *out) {
  char *end;
  errno = 0;
  while (isspace((unsigned char)*s)) s++;
  if (!*s) return 0;
  long long v = strtoll(s, &end, 10);
  while (isspace((unsigned char)*end)) end++;
  if (errno || *end) return 0;
  *out = v;
  return 1;
}

/* One dim: "64", "H", "W/8" (spaces around it allowed). */
static int parse_dim(const char *s, size_t n, ee_dim *d) {
  while (n && isspace((unsigned char)*s)) s++, n--;
  while (n && isspace((unsigned char)s[n - 1])) n--;
  if (!n) return 0;
  if (*s == 'H' || *s == 'W') {
    d->axis = *s;
    d->value = 1;
    if (n == 1) return 1;
    if (s[1] != '/' || n == 2) return 0;
    s += 2, n -= 2;
  } else {
    d->axis = 0;
  }
  int64_t v = 0;
  for (size_t i = 0; i < n; i++) {
    if (!isdigit((unsigned char)s[i]) || v > (INT64_MAX - 9) / 10) return 0;
    v = v * 10 + (s[i] - '0');
  }
  d->value = v;
  return d->axis == 0 || v > 0;
}

int64_t ee_dim_resolve(const ee_dim *d, int32_t h, int32_t w) {
  if (!d->axis) return d->value;
  int64_t size = d->axis == 'H' ? h : w;
  return size % d->value ? -1 : size / d->value;
}

/* Splits `text` at `sep`, skipping empty parts; calls fn(part, len, i) for each. Returns count. */
typedef int (*part_fn)(ee_contract *c, const char *s, size_t n, int i);

static int split(ee_contract *c, const char *text, char sep, part_fn fn) {
  int count = 0;
  const char *s = text;
  for (;;) {
    const char *e = strchr(s, sep);
    size_t n = e ? (size_t)(e - s) : strlen(s);
    if (n) {
      if (fn && !fn(c, s, n, count)) return -1;
      count++;
    }
    if (!e) return count;
    s = e + 1;
  }
}

static int set_name(ee_contract *c, const char *s, size_t n, int i) {
  ee_state *st = &c->states[i];
  st->name = dup_range(s, n);
  st->in_name = st->name ? concat(st->name, "_in") : NULL;
  st->out_name = st->name ? concat(st->name, "_out") : NULL;
  return st->out_name != NULL;
}

static int set_shape(ee_contract *c, const char *s, size_t n, int i) {
  ee_state *st = &c->states[i];
  st->rank = 0;
  for (;;) {
    const char *e = memchr(s, ',', n);
    size_t len = e ? (size_t)(e - s) : n;
    if (st->rank == EE_MAX_RANK || !parse_dim(s, len, &st->dims[st->rank])) return 0;
    st->rank++;
    if (!e) return 1;
    n -= len + 1;
    s = e + 1;
  }
}

static evaedge_status parse_size(ee_contract *c, char **v, const char *source) {
  int dyn_h = strcmp(v[K_HEIGHT], "dynamic") == 0, dyn_w = strcmp(v[K_WIDTH], "dynamic") == 0;
  int64_t h = 0, w = 0;
  if ((!dyn_h && !parse_int(v[K_HEIGHT], &h)) || (!dyn_w && !parse_int(v[K_WIDTH], &w)))
    return ee_fail(EVAEDGE_ERR_CONTRACT, "%s: bad contract metadata (height %s, width %s)", source,
                   v[K_HEIGHT], v[K_WIDTH]);
  if (dyn_h != dyn_w)
    return ee_fail(EVAEDGE_ERR_CONTRACT, "%s: height and width must both be fixed or both dynamic", source);
  if (h < 0 || w < 0 || h > INT32_MAX || w > INT32_MAX || (!dyn_h && (h == 0 || w == 0)))
    return ee_fail(EVAEDGE_ERR_CONTRACT, "%s: bad input size %lldx%lld", source, (long long)h, (long long)w);
  c->height = (int32_t)h;
  c->width = (int32_t)w;
  return EVAEDGE_OK;
}

static evaedge_status parse_numbers(ee_contract *c, char **v, char *size_multiple, const char *source) {
  int64_t tau = 0, bins = 0, macs = 0, mult = 32;
  if (!parse_int(v[K_TAU], &tau) || !parse_int(v[K_BINS], &bins) || !parse_int(v[K_MACS], &macs) ||
      (size_multiple && !parse_int(size_multiple, &mult)))
    return ee_fail(EVAEDGE_ERR_CONTRACT, "%s: bad contract metadata (tau_us, bins_per_window, "
                   "macs_per_step or size_multiple is not an integer)", source);
  if (tau <= 0 || bins < 2 || bins > INT32_MAX)
    return ee_fail(EVAEDGE_ERR_CONTRACT, "%s: needs tau_us > 0 and bins_per_window >= 2", source);
  if (mult <= 0 || mult > 4096)
    return ee_fail(EVAEDGE_ERR_CONTRACT, "%s: bad size_multiple %lld", source, (long long)mult);
  c->tau_us = tau;
  c->bins_per_window = (int32_t)bins;
  c->macs_per_step = macs;
  c->size_multiple = (int32_t)mult;
  return EVAEDGE_OK;
}

static evaedge_status parse_states(ee_contract *c, char **v, const char *source) {
  int n_names = split(c, v[K_NAMES], ',', NULL), n_shapes = split(c, v[K_SHAPES], ';', NULL);
  if (n_names != n_shapes)
    return ee_fail(EVAEDGE_ERR_CONTRACT, "%s: %d state names but %d state shapes", source, n_names, n_shapes);
  c->states = calloc(n_names ? (size_t)n_names : 1, sizeof *c->states);
  if (!c->states) return ee_fail(EVAEDGE_ERR_MEMORY, "%s: out of memory", source);
  c->n_states = n_names;
  if (split(c, v[K_NAMES], ',', set_name) < 0) return ee_fail(EVAEDGE_ERR_MEMORY, "%s: out of memory", source);
  if (split(c, v[K_SHAPES], ';', set_shape) < 0)
    return ee_fail(EVAEDGE_ERR_CONTRACT, "%s: bad state dimension in state_shapes '%s'", source, v[K_SHAPES]);
  /* the same probe size as contract.py: the fixed size, or 4 size multiples */
  int32_t ph = c->height ? c->height : 4 * c->size_multiple, pw = c->width ? c->width : 4 * c->size_multiple;
  for (int i = 0; i < c->n_states; i++)
    for (int k = 0; k < c->states[i].rank; k++)
      if (ee_dim_resolve(&c->states[i].dims[k], ph, pw) < 0)
        return ee_fail(EVAEDGE_ERR_CONTRACT, "%s: state '%s': size %dx%d does not divide its shape",
                       source, c->states[i].name, ph, pw);
  return EVAEDGE_OK;
}

static evaedge_status parse_values(ee_contract *c, char **v, char *size_multiple, const char *source) {
  if (strcmp(v[K_CONTRACT], "1") != 0)
    return ee_fail(EVAEDGE_ERR_CONTRACT, "%s: contract version %s (this evaedge reads 1)", source, v[K_CONTRACT]);
  const char *norm = v[K_NORM];
  if (strcmp(norm, "none") && strcmp(norm, "bin") && strcmp(norm, "window"))
    return ee_fail(EVAEDGE_ERR_CONTRACT, "%s: unknown normalization '%s'", source, norm);
  evaedge_status st = parse_size(c, v, source);
  if (!st) st = parse_numbers(c, v, size_multiple, source);
  if (!st) st = parse_states(c, v, source);
  if (st) return st;
  c->normalization = v[K_NORM], v[K_NORM] = NULL; /* ownership moves into the contract */
  c->precision = v[K_PRECISION], v[K_PRECISION] = NULL;
  return EVAEDGE_OK;
}

static evaedge_status lookup_all(char **v, char **size_multiple, char **preset, ee_lookup_fn lookup,
                                 void *ctx, const char *source) {
  char missing[512] = "";
  int failed = 0;
  for (size_t i = 0; i < N_REQUIRED && !failed; i++) {
    v[i] = lookup(ctx, required_keys[i], &failed);
    if (!v[i] && i == K_CONTRACT && !failed)
      return ee_fail(EVAEDGE_ERR_CONTRACT, "%s: not an evaedge step graph (no 'evaedge.contract' metadata)", source);
    if (!v[i] && strlen(missing) + strlen(required_keys[i]) + 3 < sizeof missing) {
      if (*missing) strcat(missing, ", ");
      strcat(missing, required_keys[i]);
    }
  }
  if (!failed) *size_multiple = lookup(ctx, "size_multiple", &failed);
  if (failed) return EVAEDGE_ERR_ORT; /* the lookup set the message */
  if (*missing) return ee_fail(EVAEDGE_ERR_CONTRACT, "%s: metadata is missing %s", source, missing);
  *preset = v[K_PRESET], v[K_PRESET] = NULL;
  return EVAEDGE_OK;
}

evaedge_status ee_contract_parse(ee_contract *c, ee_lookup_fn lookup, void *ctx, const char *source) {
  char *v[N_REQUIRED] = {0}, *size_multiple = NULL;
  memset(c, 0, sizeof *c);
  evaedge_status st = lookup_all(v, &size_multiple, &c->preset, lookup, ctx, source);
  if (!st) st = parse_values(c, v, size_multiple, source);
  for (size_t i = 0; i < N_REQUIRED; i++) free(v[i]);
  free(size_multiple);
  if (st) ee_contract_free(c);
  return st;
}

void ee_contract_free(ee_contract *c) {
  for (int i = 0; c->states && i < c->n_states; i++) {
    free(c->states[i].name);
    free(c->states[i].in_name);
    free(c->states[i].out_name);
  }
  free(c->states);
  free(c->normalization);
  free(c->precision);
  free(c->preset);
  memset(c, 0, sizeof *c);
}
