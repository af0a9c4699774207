/* The event-file decoders of decode.h: one pass over the words, events written in place. */
#include <string.h>

#include "decode.h"
#include "internal.h"

/* The output columns in locals that no store can alias (through `out` the compiler would reload
 * the four pointers after every store). */
typedef struct cols {
  uint16_t *restrict x, *restrict y;
  int64_t *restrict t;
  uint8_t *restrict p;
} cols;

/* An event goes to column slot k; the caller checked the room. */
static inline void put(cols c, size_t k, uint16_t x, uint16_t y, int64_t t, uint8_t p) {
  c.x[k] = x;
  c.y[k] = y;
  c.t[k] = t;
  c.p[k] = p;
}

static evaedge_status no_room(const char *fn, const evaedge_columns *out) {
  return ee_fail(EVAEDGE_ERR_BUFFER, "%s: the columns hold %zu events, the words have more", fn, out->capacity);
}

static evaedge_status check_args(const void *words, size_t n, const void *state, const evaedge_columns *out,
                                 const void *count, const char *fn) {
  if ((n && !words) || !state || !out || !count) return ee_fail(EVAEDGE_ERR_ARGUMENT, "%s: NULL argument", fn);
  if (out->capacity && (!out->x || !out->y || !out->t_us || !out->p))
    return ee_fail(EVAEDGE_ERR_ARGUMENT, "%s: NULL output column", fn);
  return EVAEDGE_OK;
}

EVAEDGE_API size_t evaedge_first_decrease(const int64_t *t, size_t n) {
  for (size_t i = 1; i < n; i++)
    if (t[i] < t[i - 1]) return i;
  return n;
}

/* --- EVT 3.0 (evaedge/events/evt3.py documents the words and the time policy) ---------------- */
enum { ADDR_Y = 0x0, ADDR_X = 0x2, VECT_BASE_X = 0x3, VECT_12 = 0x4, VECT_8 = 0x5, TIME_LOW = 0x6,
       TIME_HIGH = 0x8 };

/* Events a word carries: ADDR_X 1, VECT_12 / VECT_8 their mask's set bits, others 0 (a table of
 * every 16-bit word: no branch, no popcount instruction needed). Filled on first use; a race fills
 * it twice with the same values. */
static uint8_t evt3_events[1 << 16];
static volatile int evt3_events_ready;

static const uint8_t *evt3_table(void) {
  if (!evt3_events_ready) {
    for (unsigned w = 0; w < (1u << 16); w++) {
      unsigned type = w >> 12, n = 0;
      if (type == ADDR_X) n = 1;
      else if (type == VECT_12 || type == VECT_8)
        for (unsigned m = w & (type == VECT_12 ? 0xFFFu : 0xFFu); m; m &= m - 1) n++;
      evt3_events[w] = (uint8_t)n;
    }
    evt3_events_ready = 1;
  }
  return evt3_events;
}

EVAEDGE_API size_t evaedge_evt3_bound(const uint16_t *words, size_t n) {
  const uint8_t *per_word = evt3_table();
  size_t events = 0;
  for (size_t i = 0; i < n; i++) events += per_word[words[i]];
  return events;
}

/* The words other than ADDR_Y, ADDR_X and TIME_LOW (the common ones, handled without branches). */
static void evt3_rare(unsigned w, evaedge_evt3_state *s, cols out, size_t *k, const uint8_t *per_word) {
  switch (w >> 12) {
    case VECT_BASE_X:
      s->base_x = w & 0x7FF;
      s->pol = (w >> 11) & 1;
      break;
    case VECT_12:
    case VECT_8: {
      int is_12 = (w >> 12) == VECT_12;
      unsigned mask = w & (is_12 ? 0xFFFu : 0xFFu);
      if (s->t_us < 0 || s->y < 0 || s->base_x < 0) {
        s->dropped += per_word[w];
      } else {
        for (; mask; mask &= mask - 1)
          put(out, (*k)++, (uint16_t)(s->base_x + __builtin_ctz(mask)), (uint16_t)s->y, s->t_us, (uint8_t)s->pol);
      }
      if (s->base_x >= 0) s->base_x += is_12 ? 12 : 8;
      break;
    }
    case TIME_HIGH: {
      int64_t raw = w & 0xFFF, prev = s->last_high >= 0 ? s->last_high : raw;
      if (prev - raw > (1 << 11)) s->wraps++; /* more than half the range back: a 2^24 us roll-over */
      s->last_high = raw;
      int64_t high = raw + (s->wraps << 12);
      if (high > s->high) s->high = high; /* a smaller step back is a glitch */
      if ((s->high << 12) > s->t_us) s->t_us = s->high << 12;
      break;
    }
    default: /* other word types carry no CD event */
      break;
  }
}

/* Bit t set: word type t is one evt3_rare handles. */
#define EVT3_RARE (0xFFFFu & ~((1u << ADDR_Y) | (1u << ADDR_X) | (1u << TIME_LOW)))

EVAEDGE_API evaedge_status evaedge_evt3_decode(const uint16_t *words, size_t n, evaedge_evt3_state *state,
                                               const evaedge_columns *out, size_t *count) {
  evaedge_status st = check_args(words, n, state, out, count, "evaedge_evt3_decode");
  if (st) return st;
  evaedge_evt3_state s = *state; /* in registers; written back at the end */
  const uint8_t *per_word = evt3_table();
  cols c = {out->x, out->y, out->t_us, out->p};
  size_t k = 0, room = out->capacity;
  for (size_t i = 0; i < n; i++) {
    unsigned w = words[i], type = w >> 12;
    if ((EVT3_RARE >> type) & 1) {
      if (per_word[w] > room - k) return no_room("evaedge_evt3_decode", out);
      evt3_rare(w, &s, c, &k, per_word);
      continue;
    }
    /* ADDR_Y, ADDR_X or TIME_LOW: every update computed, the right ones kept (no branch to
     * mispredict on interleaved rows and columns); an ADDR_X's event is written at k and kept by
     * moving k on */
    int64_t low_t = (s.high << 12) | (int64_t)(w & 0xFFF);
    s.t_us = (type == TIME_LOW && s.high >= 0 && low_t > s.t_us) ? low_t : s.t_us;
    s.y = type == ADDR_Y ? (int64_t)(w & 0x7FF) : s.y;
    if (k == room) { /* no slot for the event an ADDR_X may bring */
      if (type == ADDR_X && s.t_us >= 0 && s.y >= 0) return no_room("evaedge_evt3_decode", out);
      s.dropped += type == ADDR_X;
      continue;
    }
    put(c, k, (uint16_t)(w & 0x7FF), (uint16_t)s.y, s.t_us, (uint8_t)((w >> 11) & 1));
    int known = s.t_us >= 0 && s.y >= 0;
    k += type == ADDR_X && known;
    s.dropped += type == ADDR_X && !known;
  }
  *state = s;
  *count = k;
  return EVAEDGE_OK;
}

/* --- EVT 2.0 (evt2.py) -------------------------------------------------------------------- */
EVAEDGE_API evaedge_status evaedge_evt2_decode(const uint32_t *words, size_t n, evaedge_evt2_state *state,
                                               const evaedge_columns *out, size_t *count) {
  evaedge_status st = check_args(words, n, state, out, count, "evaedge_evt2_decode");
  if (st) return st;
  evaedge_evt2_state s = *state;
  int64_t high = s.last_high >= 0 ? s.last_high + (s.wraps << 28) : -1; /* with its roll-overs */
  size_t k = 0, room = out->capacity;
  cols c = {out->x, out->y, out->t_us, out->p};
  for (size_t i = 0; i < n; i++) {
    uint32_t w = words[i];
    unsigned type = w >> 28;
    if (type <= 1 || type == 0xA) { /* CD_OFF / CD_ON, EXT_TRIGGER: timed words */
      if (high >= 0) {
        int64_t t = (high << 6) | (int64_t)((w >> 22) & 0x3F);
        if (t > s.t_us) s.t_us = t;
      }
      if (type == 0xA) continue; /* a trigger moves the time, it is not an event */
      if (s.t_us < 0) { s.dropped++; continue; }
      if (k == room) return no_room("evaedge_evt2_decode", out);
      put(c, k++, (uint16_t)((w >> 11) & 0x7FF), (uint16_t)(w & 0x7FF), s.t_us, (uint8_t)type);
    } else if (type == 0x8) {
      int64_t raw = w & 0xFFFFFFF, prev = s.last_high >= 0 ? s.last_high : raw;
      if (prev - raw > (INT64_C(1) << 27)) s.wraps++; /* a 2^34 us roll-over */
      s.last_high = raw;
      high = raw + (s.wraps << 28);
    }
  }
  *state = s;
  *count = k;
  return EVAEDGE_OK;
}

/* --- DAT (dat.py) ------------------------------------------------------------------------- */
/* One version's loop (the field layout a constant): x mask, y shift and mask, polarity shift and mask. */
static void dat_records(const uint32_t *restrict rec, size_t n, evaedge_dat_state *state, uint16_t *restrict x,
                        uint16_t *restrict y, int64_t *restrict t_out, uint8_t *restrict p, uint32_t xmask,
                        unsigned yshift, uint32_t ymask, unsigned pshift, uint32_t pmask) {
  evaedge_dat_state s = *state;
  for (size_t i = 0; i < n; i++) {
    int64_t raw = rec[2 * i];
    uint32_t data = rec[2 * i + 1];
    int64_t prev = s.last_raw >= 0 ? s.last_raw : raw;
    if (__builtin_expect(prev - raw > (INT64_C(1) << 30), 0)) /* a roll-over: of 2^32 us past 2^31 (uint32), else 2^31 */
      s.offset += prev >= (INT64_C(1) << 31) ? INT64_C(1) << 32 : INT64_C(1) << 31;
    s.last_raw = raw;
    int64_t t = raw + s.offset;
    s.t_us = t > s.t_us ? t : s.t_us;
    x[i] = (uint16_t)(data & xmask);
    y[i] = (uint16_t)((data >> yshift) & ymask);
    t_out[i] = s.t_us;
    p[i] = ((data >> pshift) & pmask) != 0;
  }
  *state = s;
}

EVAEDGE_API evaedge_status evaedge_dat_decode(const uint32_t *records, size_t n, int version,
                                              evaedge_dat_state *state, const evaedge_columns *out,
                                              size_t *count) {
  evaedge_status st = check_args(records, n, state, out, count, "evaedge_dat_decode");
  if (st) return st;
  if (n > out->capacity) return no_room("evaedge_dat_decode", out);
  if (version >= 2) /* x 14 bits, y 14 bits at 14, p bits 28.. */
    dat_records(records, n, state, out->x, out->y, out->t_us, out->p, 0x3FFF, 14, 0x3FFF, 28, 0xF);
  else /* x 9 bits, y 8 bits at 9, p bits 17-20 */
    dat_records(records, n, state, out->x, out->y, out->t_us, out->p, 0x1FF, 9, 0xFF, 17, 0xF);
  *count = n;
  return EVAEDGE_OK;
}

/* --- AEDAT 4 event structs (aedat4.py) ------------------------------------------------------ */
EVAEDGE_API evaedge_status evaedge_aedat4_decode(const void *events, size_t n, int64_t t_before_us,
                                                 const evaedge_columns *out, evaedge_aedat4_report *report) {
  evaedge_status st = check_args(events, n, report, out, report, "evaedge_aedat4_decode");
  if (st) return st;
  if (n > out->capacity) return no_room("evaedge_aedat4_decode", out);
  const unsigned char *e = events;
  evaedge_aedat4_report r = {0, INT32_MAX, INT32_MAX, 0};
  int64_t t_max = t_before_us;
  cols c = {out->x, out->y, out->t_us, out->p};
  for (size_t i = 0; i < n; i++, e += 16) {
    int64_t t;
    int16_t x, y;
    memcpy(&t, e, 8); /* the structs need not be aligned in the decompressed packet */
    memcpy(&x, e + 8, 2);
    memcpy(&y, e + 10, 2);
    uint8_t on = e[12];
    if (t > t_max) t_max = t;
    int64_t back = (int64_t)((uint64_t)t_max - (uint64_t)t); /* wraps like numpy on garbage times */
    if (back > r.max_back_us) r.max_back_us = back;
    if (x < r.min_x) r.min_x = x;
    if (y < r.min_y) r.min_y = y;
    if (on > r.max_on) r.max_on = on;
    put(c, i, (uint16_t)x, (uint16_t)y, t_max, on);
  }
  *report = r;
  return EVAEDGE_OK;
}
