/* AEDAT 4 packets compressed as LZ4 frames (what DV writes), decoded without Python per packet:
 * the LZ4 frame and block formats (lz4/doc/lz4_Frame_format.md, lz4_Block_format.md), the
 * EventPacket flatbuffer, then the events as evaedge_aedat4_decode does. A packet this code does not
 * take (checksums asked for, a skippable frame, anything corrupt) fails the call: the Python reader
 * then decodes those packets itself (python-lz4) and says what is wrong. */
#include <stdlib.h>
#include <string.h>

#include "decode.h"
#include "internal.h"

#define LZ4_MAGIC 0x184D2204u

static uint32_t rd32(const uint8_t *p) { return (uint32_t)p[0] | (uint32_t)p[1] << 8 | (uint32_t)p[2] << 16 | (uint32_t)p[3] << 24; }
static uint16_t rd16(const uint8_t *p) { return (uint16_t)(p[0] | p[1] << 8); }

/* xxHash32 of a few bytes (the frame descriptor's checksum byte). */
static uint32_t rotl(uint32_t x, int r) { return (x << r) | (x >> (32 - r)); }
static uint32_t xxh32_small(const uint8_t *p, size_t len) {
  const uint32_t P2 = 2246822519u, P3 = 3266489917u, P4 = 668265263u, P5 = 374761393u;
  uint32_t h = P5 + (uint32_t)len; /* seed 0, len < 16: no stripes */
  for (; len >= 4; len -= 4, p += 4) h = rotl(h + rd32(p) * P3, 17) * P4;
  for (; len; len--, p++) h = rotl(h + *p * P5, 11) * 2654435761u;
  h ^= h >> 15; h *= P2; h ^= h >> 13; h *= P3; h ^= h >> 16;
  return h;
}

enum { CORRUPT = -1, NO_ROOM = -2 };

/* One LZ4 block into out[*produced..cap), matches reaching back into earlier blocks (linked
 * blocks). Returns 0, CORRUPT or NO_ROOM. Stops once `stop` bytes are out. */
static int lz4_block(const uint8_t *ip, const uint8_t *iend, uint8_t *out, size_t cap, size_t *produced, size_t stop) {
  size_t op = *produced;
  while (ip < iend && op < stop) {
    unsigned token = *ip++;
    size_t lit = token >> 4;
    if (lit == 15) {
      unsigned b;
      do { if (ip >= iend) return -1; b = *ip++; lit += b; } while (b == 255);
    }
    if (lit > (size_t)(iend - ip)) return CORRUPT;
    if (lit > cap - op) return NO_ROOM;
    /* short copies as fixed 16 / 8-byte moves (inlined; the bytes past the end are written over
     * later or lie past the output): a libc call per sequence would cost more than the copy */
    if (lit <= 16 && iend - ip >= 16 && cap - op >= 16) memcpy(out + op, ip, 16);
    else memcpy(out + op, ip, lit);
    op += lit;
    ip += lit;
    if (ip == iend) break; /* the last sequence: literals only */
    if (iend - ip < 2) return -1;
    size_t off = rd16(ip);
    ip += 2;
    size_t len = token & 15;
    if (len == 15) {
      unsigned b;
      do { if (ip >= iend) return -1; b = *ip++; len += b; } while (b == 255);
    }
    len += 4;
    if (off == 0 || off > op) return CORRUPT;
    if (len > cap - op) return NO_ROOM;
    uint8_t *dst = out + op;
    const uint8_t *match = dst - off;
    if (off >= 16 && len <= 16 && cap - op >= 16) {
      memcpy(dst, match, 16);
    } else if (off >= 8 && cap - op >= len + 8) { /* 8-byte steps each read bytes already out */
      for (size_t i = 0; i < len; i += 8) memcpy(dst + i, match + i, 8);
    } else if (off >= len) {
      memcpy(dst, match, len);
    } else {
      for (size_t i = 0; i < len; i++) dst[i] = match[i]; /* a short repeat */
    }
    op += len;
  }
  *produced = op;
  return 0;
}

/* An LZ4 frame's content into out[0..cap) (at least `stop` bytes of it, or all): returns the
 * bytes out, CORRUPT (or not taken) or NO_ROOM. */
static long long lz4_frame(const uint8_t *in, size_t len, uint8_t *out, size_t cap, size_t stop) {
  if (len < 7 || rd32(in) != LZ4_MAGIC) return -1;
  unsigned flg = in[4], bd = in[5];
  if ((flg >> 6) != 1 || (flg & 0x02) || (bd & 0x8F)) return -1; /* version 01, reserved bits 0 */
  if (flg & 0x15) return -1; /* block / content checksums, dictionary: python-lz4's to check */
  size_t max_block = (size_t)1 << (8 + 2 * ((bd >> 4) & 7));
  if (((bd >> 4) & 7) < 4) return -1;
  size_t head = 6 + ((flg & 0x08) ? 8 : 0);
  if (len < head + 1 || ((xxh32_small(in + 4, head - 4) >> 8) & 0xFF) != in[head]) return -1;
  const uint8_t *ip = in + head + 1, *end = in + len;
  size_t produced = 0;
  for (;;) {
    if (end - ip < 4) return -1;
    uint32_t size = rd32(ip);
    ip += 4;
    if (size == 0) break; /* end mark */
    size_t n = size & 0x7FFFFFFFu;
    if (n > (size_t)(end - ip) || n > max_block) return -1;
    size_t before = produced;
    if (size >> 31) { /* stored uncompressed */
      if (n > cap - produced) return NO_ROOM;
      memcpy(out + produced, ip, n);
      produced += n;
    } else {
      int st = lz4_block(ip, ip + n, out, cap, &produced, stop);
      if (st < 0) return st;
    }
    if (produced - before > max_block) return -1;
    ip += n;
    if (produced >= stop) return (long long)produced;
  }
  if ((flg & 0x08) && produced != ((uint64_t)rd32(in + 6) | (uint64_t)rd32(in + 10) << 32)) return -1;
  return (long long)produced;
}

/* The EventPacket's events vector: position of its first struct and its length (0, 0: none);
 * -1 when the flatbuffer is not an EVTS packet or points outside the payload (`whole`: the
 * payload is all there, the structs must be in it too). */
static int event_vector(const uint8_t *p, size_t len, int whole, size_t *at, size_t *count) {
  if (len < 12 || memcmp(p + 8, "EVTS", 4) != 0) return -1;
  size_t root = 4 + (size_t)rd32(p + 4);
  if (root > len - 4) return -1;
  int32_t soff = (int32_t)rd32(p + root);
  long long vt = (long long)root - soff;
  if (vt < 0 || (size_t)vt > len - 4) return -1;
  size_t vt_size = rd16(p + vt);
  size_t field = vt_size >= 6 ? rd16(p + vt + 4) : 0;
  if (!field) { *at = *count = 0; return 0; }
  size_t pos = root + field;
  if (pos > len - 4) return -1;
  size_t vec = pos + rd32(p + pos);
  if (vec > len - 4) return -1;
  size_t n = rd32(p + vec);
  if (whole && n > (len - vec - 4) / 16) return -1; /* (a payload's head holds only the length) */
  *at = vec + 4;
  *count = n;
  return 0;
}

/* The payload of packet i into *buf (grown up to max_payload + 1), `stop` bytes at least. */
static long long packet_payload(const uint8_t *in, size_t len, uint8_t **buf, size_t *cap, size_t max_payload,
                                size_t stop) {
  for (;;) {
    long long got = lz4_frame(in, len, *buf, *cap, stop);
    if (got != NO_ROOM) return got;
    if (*cap > max_payload) return -1; /* too large */
    size_t grown = *cap * 4 > max_payload + 1 ? max_payload + 1 : *cap * 4;
    uint8_t *b = realloc(*buf, grown);
    if (!b) return -1;
    *buf = b;
    *cap = grown;
  }
}

static evaedge_status not_taken(size_t i) {
  return ee_fail(EVAEDGE_ERR_EVENTS, "packet %zu of the batch: not an LZ4 EventPacket this decoder takes", i);
}

EVAEDGE_API evaedge_status evaedge_aedat4_lz4_count(const uint8_t *data, const uint64_t *offsets, size_t n,
                                                    size_t max_payload, size_t *events) {
  if (!data || !offsets || !events) return ee_fail(EVAEDGE_ERR_ARGUMENT, "evaedge_aedat4_lz4_count: NULL");
  size_t cap = 4096, total = 0;
  uint8_t *buf = malloc(cap);
  if (!buf) return ee_fail(EVAEDGE_ERR_MEMORY, "out of memory");
  evaedge_status st = EVAEDGE_OK;
  for (size_t i = 0; i < n && !st; i++) {
    size_t at, count;
    long long got = packet_payload(data + offsets[i], offsets[i + 1] - offsets[i], &buf, &cap, max_payload, 64);
    if (got < 0 || event_vector(buf, (size_t)got, 0, &at, &count) < 0) {
      /* the head may end before the vector's length: the whole payload */
      got = packet_payload(data + offsets[i], offsets[i + 1] - offsets[i], &buf, &cap, max_payload, SIZE_MAX);
      if (got < 0 || event_vector(buf, (size_t)got, 1, &at, &count) < 0) st = not_taken(i);
    }
    total += count;
  }
  free(buf);
  *events = total;
  return st;
}

EVAEDGE_API evaedge_status evaedge_aedat4_lz4_decode(const uint8_t *data, const uint64_t *offsets, size_t n,
                                                     int64_t t_before_us, size_t max_payload,
                                                     const evaedge_columns *out, evaedge_aedat4_report *report,
                                                     size_t *count) {
  if (!data || !offsets || !out || !report || !count)
    return ee_fail(EVAEDGE_ERR_ARGUMENT, "evaedge_aedat4_lz4_decode: NULL");
  size_t cap = 1 << 16, k = 0;
  uint8_t *buf = malloc(cap);
  if (!buf) return ee_fail(EVAEDGE_ERR_MEMORY, "out of memory");
  evaedge_aedat4_report total = {0, INT32_MAX, INT32_MAX, 0};
  evaedge_status st = EVAEDGE_OK;
  int64_t t_max = t_before_us;
  for (size_t i = 0; i < n && !st; i++) {
    size_t at, m;
    long long got = packet_payload(data + offsets[i], offsets[i + 1] - offsets[i], &buf, &cap, max_payload, SIZE_MAX);
    if (got < 0 || (size_t)got > max_payload || event_vector(buf, (size_t)got, 1, &at, &m) < 0) {
      st = not_taken(i);
      break;
    }
    if (m > out->capacity - k) { st = ee_fail(EVAEDGE_ERR_BUFFER, "evaedge_aedat4_lz4_decode: no room"); break; }
    evaedge_columns part = {out->x + k, out->y + k, out->t_us + k, out->p + k, m};
    evaedge_aedat4_report r;
    st = evaedge_aedat4_decode(buf + at, m, t_max, &part, &r);
    if (st) break;
    if (m) t_max = part.t_us[m - 1];
    if (r.max_back_us > total.max_back_us) total.max_back_us = r.max_back_us;
    if (r.min_x < total.min_x) total.min_x = r.min_x;
    if (r.min_y < total.min_y) total.min_y = r.min_y;
    if (r.max_on > total.max_on) total.max_on = r.max_on;
    k += m;
  }
  free(buf);
  *report = total;
  *count = k;
  return st;
}
