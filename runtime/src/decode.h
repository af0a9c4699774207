/* Single-pass decoders of event-file words (EVT 3.0, EVT 2.0, DAT, AEDAT 4 event structs), for
 * the Python readers (evaedge/native/decoders.py). Each is a small state machine over the words
 * that writes the CD events straight into the caller's columns; the state carries across calls,
 * so a file decoded in blocks gives the same events. The time policies are those of the numpy
 * decoders in evaedge/events/ (evt3.py, evt2.py, dat.py, aedat4.py), bit for bit. No onnxruntime. */
#ifndef EVAEDGE_DECODE_H
#define EVAEDGE_DECODE_H

#include <stddef.h>
#include <stdint.h>

#include "evaedge.h"

/* Output columns with room for `capacity` events; a decoder that would write more fails with
 * EVAEDGE_ERR_BUFFER (the *_bound functions give a capacity that is always enough). */
typedef struct evaedge_columns {
  uint16_t *x, *y;
  int64_t *t_us;
  uint8_t *p;
  size_t capacity;
} evaedge_columns;

/* evaedge.events.evt3.Evt3State, field for field (-1: not seen yet). */
typedef struct evaedge_evt3_state {
  int64_t y, base_x, pol, last_high, wraps, high, t_us, dropped;
} evaedge_evt3_state;

/* evaedge.events.evt2.Evt2State. */
typedef struct evaedge_evt2_state {
  int64_t last_high, wraps, t_us, dropped;
} evaedge_evt2_state;

/* evaedge.events.dat.DatState. */
typedef struct evaedge_dat_state {
  int64_t last_raw, offset, t_us;
} evaedge_dat_state;

/* What an AEDAT 4 packet's events hold that the reader refuses (it raises, naming the file). */
typedef struct evaedge_aedat4_report {
  int64_t max_back_us; /* largest step back clamped to the running maximum */
  int32_t min_x, min_y; /* below 0: a negative coordinate */
  int32_t max_on;       /* above 1: a polarity byte that is not 0 or 1 */
} evaedge_aedat4_report;

/* The first i with t[i] < t[i-1], n when the times never decrease (the readers' check). */
EVAEDGE_API size_t evaedge_first_decrease(const int64_t *t, size_t n);
EVAEDGE_API size_t evaedge_evt3_bound(const uint16_t *words, size_t n);
EVAEDGE_API evaedge_status evaedge_evt3_decode(const uint16_t *words, size_t n, evaedge_evt3_state *state,
                                               const evaedge_columns *out, size_t *count);
EVAEDGE_API evaedge_status evaedge_evt2_decode(const uint32_t *words, size_t n, evaedge_evt2_state *state,
                                               const evaedge_columns *out, size_t *count);
/* records: n pairs {uint32 t, uint32 data}; version 1 or 2. */
EVAEDGE_API evaedge_status evaedge_dat_decode(const uint32_t *records, size_t n, int version,
                                              evaedge_dat_state *state, const evaedge_columns *out,
                                              size_t *count);
/* events: n 16-byte structs {int64 t, int16 x, int16 y, uint8 on, pad}; times clamped to the running
 * maximum from t_before_us on. */
EVAEDGE_API evaedge_status evaedge_aedat4_decode(const void *events, size_t n, int64_t t_before_us,
                                                 const evaedge_columns *out, evaedge_aedat4_report *report);

/* lz4_packets.c: n AEDAT 4 packets compressed as LZ4 frames, packet i's bytes at
 * data[offsets[i] .. offsets[i+1]); payloads above max_payload bytes are refused. _count adds up
 * the events the packets announce, _decode decodes them into out like evaedge_aedat4_decode (times
 * clamped from t_before_us on; the report covers all). A packet they do not take (not LZ4 as DV
 * writes it, corrupt) fails the call with EVAEDGE_ERR_EVENTS: the caller decodes those itself. */
EVAEDGE_API evaedge_status evaedge_aedat4_lz4_count(const uint8_t *data, const uint64_t *offsets, size_t n,
                                                    size_t max_payload, size_t *events);
EVAEDGE_API evaedge_status evaedge_aedat4_lz4_decode(const uint8_t *data, const uint64_t *offsets, size_t n,
                                                     int64_t t_before_us, size_t max_payload,
                                                     const evaedge_columns *out, evaedge_aedat4_report *report,
                                                     size_t *count);

#endif /* EVAEDGE_DECODE_H */
