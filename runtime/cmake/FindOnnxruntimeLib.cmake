# Finds onnxruntime's C header and library for the evaedge build. Sets ORT_INCLUDE_DIR, ORT_LIBRARY
# (a file path) and ORT_LIB_DIR. Order: ONNXRUNTIME_ROOT, a config package, the default paths.
# ONNXRUNTIME_ROOT is a host path even when cross-compiling: never re-rooted under the sysroot.
if(ONNXRUNTIME_ROOT)
  find_path(ORT_INCLUDE_DIR onnxruntime_c_api.h
    HINTS "${ONNXRUNTIME_ROOT}/include" "${ONNXRUNTIME_ROOT}/include/onnxruntime"
    NO_DEFAULT_PATH NO_CMAKE_FIND_ROOT_PATH)
  find_library(ORT_LIBRARY NAMES onnxruntime HINTS "${ONNXRUNTIME_ROOT}/lib" NO_DEFAULT_PATH NO_CMAKE_FIND_ROOT_PATH)
  set(_ort_where "ONNXRUNTIME_ROOT='${ONNXRUNTIME_ROOT}'")
else()
  find_package(onnxruntime CONFIG QUIET)  # official releases ship lib/cmake/onnxruntime
  if(TARGET onnxruntime::onnxruntime)
    get_target_property(_ort_inc onnxruntime::onnxruntime INTERFACE_INCLUDE_DIRECTORIES)
    find_path(ORT_INCLUDE_DIR onnxruntime_c_api.h HINTS ${_ort_inc} PATH_SUFFIXES onnxruntime)
    foreach(_cfg IMPORTED_LOCATION_RELEASE IMPORTED_LOCATION IMPORTED_LOCATION_NOCONFIG)
      get_target_property(_ort_lib onnxruntime::onnxruntime ${_cfg})
      if(_ort_lib AND NOT ORT_LIBRARY)
        set(ORT_LIBRARY "${_ort_lib}" CACHE FILEPATH "onnxruntime library" FORCE)
      endif()
    endforeach()
    set(_ort_where "the onnxruntime config package in '${onnxruntime_DIR}'")
  else()
    find_path(ORT_INCLUDE_DIR onnxruntime_c_api.h PATH_SUFFIXES onnxruntime onnxruntime/core/session)
    find_library(ORT_LIBRARY NAMES onnxruntime)
    set(_ort_where "the default paths (set ONNXRUNTIME_ROOT, or CMAKE_PREFIX_PATH to a config package)")
  endif()
endif()
if(NOT ORT_INCLUDE_DIR OR NOT ORT_LIBRARY)
  message(FATAL_ERROR "onnxruntime (onnxruntime_c_api.h and libonnxruntime.so) not found in ${_ort_where}; "
                      "run scripts/build_c.sh, or point ONNXRUNTIME_ROOT at a release with include/ and lib/")
endif()
get_filename_component(ORT_LIB_DIR "${ORT_LIBRARY}" DIRECTORY)
message(STATUS "onnxruntime: ${ORT_LIBRARY} (header in ${ORT_INCLUDE_DIR})")
