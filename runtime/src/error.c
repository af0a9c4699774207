/* Status codes, the thread-local error message, versions, the clock. */
#define _POSIX_C_SOURCE 200809L
#include <stdarg.h>
#include <stdio.h>
#include <time.h>

#include "internal.h"

static _Thread_local char last_error[1024];

evaedge_status ee_fail(evaedge_status status, const char *fmt, ...) {
  va_list args;
  va_start(args, fmt);
  vsnprintf(last_error, sizeof last_error, fmt, args);
  va_end(args);
  return status;
}

#ifndef EE_NO_ORT
evaedge_status ee_ort_fail(const OrtApi *ort, OrtStatus *st, evaedge_status as, const char *what) {
  evaedge_status out = ee_fail(as, "%s: %s", what, ort->GetErrorMessage(st));
  ort->ReleaseStatus(st);
  return out;
}
#endif

int64_t ee_now_ns(void) {
  struct timespec ts;
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return (int64_t)ts.tv_sec * 1000000000 + ts.tv_nsec;
}

EVAEDGE_API const char *evaedge_last_error(void) { return last_error; }

EVAEDGE_API const char *evaedge_status_name(evaedge_status status) {
  switch (status) {
    case EVAEDGE_OK: return "EVAEDGE_OK";
    case EVAEDGE_ERR_ARGUMENT: return "EVAEDGE_ERR_ARGUMENT";
    case EVAEDGE_ERR_IO: return "EVAEDGE_ERR_IO";
    case EVAEDGE_ERR_MODEL: return "EVAEDGE_ERR_MODEL";
    case EVAEDGE_ERR_CONTRACT: return "EVAEDGE_ERR_CONTRACT";
    case EVAEDGE_ERR_ORT: return "EVAEDGE_ERR_ORT";
    case EVAEDGE_ERR_MEMORY: return "EVAEDGE_ERR_MEMORY";
    case EVAEDGE_ERR_BUFFER: return "EVAEDGE_ERR_BUFFER";
    case EVAEDGE_ERR_EVENTS: return "EVAEDGE_ERR_EVENTS";
    case EVAEDGE_NO_FRAME: return "EVAEDGE_NO_FRAME";
  }
  return "EVAEDGE_ERR_UNKNOWN";
}

EVAEDGE_API const char *evaedge_version(void) { return EE_VERSION; }

#ifndef EE_NO_ORT
EVAEDGE_API const char *evaedge_ort_version(void) {
  return OrtGetApiBase()->GetVersionString();
}
#endif
