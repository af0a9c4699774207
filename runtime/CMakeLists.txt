# The evaedge C runtime: libevaedge.so on onnxruntime's C API, the example and the benchmark.
# Out of source: every output lands in the build folder (-B), never in runtime/.
#   cmake -S runtime -B build -DONNXRUNTIME_ROOT=/path/to/onnxruntime && cmake --build build
#   cmake --install build --prefix DIR      # a self-contained bundle (see runtime/README.md)
# scripts/build_c.sh does both (its build folder is runtime/build/cmake, linked where the tests look).
# onnxruntime is found, in this order: ONNXRUNTIME_ROOT (the CMake variable or the environment
# variable; include/onnxruntime_c_api.h or include/onnxruntime/..., lib/libonnxruntime.so), an
# onnxruntime CMake config package (CMAKE_PREFIX_PATH / onnxruntime_DIR), then the default paths.
cmake_minimum_required(VERSION 3.21)  # file(RPATH_SET)
project(evaedge VERSION 0.1.0 LANGUAGES C)

set(ONNXRUNTIME_ROOT "$ENV{ONNXRUNTIME_ROOT}" CACHE PATH "onnxruntime root with include/ and lib/")
option(EVAEDGE_BUNDLE_ONNXRUNTIME "install libonnxruntime.so.1 beside libevaedge.so" ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()
set(CMAKE_C_STANDARD 11)
set(CMAKE_C_STANDARD_REQUIRED ON)
set(CMAKE_C_EXTENSIONS OFF)
set(CMAKE_C_FLAGS_RELEASE "-O3")
# No fused multiply-add contraction: the UVG normalisation must round exactly like evaedge/uvg.py.
add_compile_options(-ffp-contract=off)

include(cmake/FindOnnxruntimeLib.cmake)  # -> ORT_INCLUDE_DIR, ORT_LIBRARY, ORT_LIB_DIR
find_package(Threads REQUIRED)

set(WARNINGS -Wall -Wextra -Wshadow -Wstrict-prototypes)

add_library(evaedge SHARED src/error.c src/contract.c src/runtime.c src/uvg.c src/uvg_api.c src/stream.c
            src/decode.c src/lz4_packets.c)
target_include_directories(evaedge PUBLIC "$<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>"
                           PRIVATE "${ORT_INCLUDE_DIR}")
target_compile_options(evaedge PRIVATE ${WARNINGS})
target_link_libraries(evaedge PRIVATE "${ORT_LIBRARY}" Threads::Threads m)
# Only evaedge_* leaves the library: hidden by default, EVAEDGE_API opens, the map script enforces.
# No VERSION/SOVERSION: one plain libevaedge.so (soname libevaedge.so), simple to copy and dlopen.
# RUNPATH by hand, in the build tree onnxruntime's folder (CMake's own build rpath ends in an empty
# entry, which means the current directory); rewritten to $ORIGIN on install (below), where
# onnxruntime is copied beside the library, so the bundle needs nothing outside itself.
set_target_properties(evaedge PROPERTIES
  C_VISIBILITY_PRESET hidden
  SKIP_BUILD_RPATH ON
  LINK_DEPENDS "${CMAKE_CURRENT_SOURCE_DIR}/evaedge.map")
target_link_options(evaedge PRIVATE "-Wl,--version-script=${CMAKE_CURRENT_SOURCE_DIR}/evaedge.map"
                    "-Wl,-rpath,${ORT_LIB_DIR}")

foreach(prog IN ITEMS run_events bench_c)
  if(prog STREQUAL "run_events")
    add_executable(${prog} examples/run_events.c)
  else()
    add_executable(${prog} bench/bench_c.c)
  endif()
  target_compile_options(${prog} PRIVATE ${WARNINGS})
  target_link_libraries(${prog} PRIVATE evaedge m)
  # Build-tree programs (not installed: the bundle is the library; apps build against it).
  set_target_properties(${prog} PROPERTIES SKIP_BUILD_RPATH ON)
  target_link_options(${prog} PRIVATE "-Wl,-rpath,${CMAKE_CURRENT_BINARY_DIR}")
endforeach()

# --- the bundle: include/, lib/ (evaedge + onnxruntime), lib/pkgconfig, lib/cmake/evaedge ----------
# The layout is fixed (lib/, not lib64/ or a multiarch path): scripts/build_c.sh --prefix without
# CMake writes the very same files.
install(TARGETS evaedge LIBRARY DESTINATION lib)
install(FILES include/evaedge.h DESTINATION include)
install(CODE [[
  set(_dest "$ENV{DESTDIR}${CMAKE_INSTALL_PREFIX}")
  file(RPATH_SET FILE "${_dest}/lib/libevaedge.so" NEW_RPATH "$ORIGIN")
]])
if(EVAEDGE_BUNDLE_ONNXRUNTIME)
  get_filename_component(ORT_LIBRARY_FILE "${ORT_LIBRARY}" REALPATH)
  install(FILES "${ORT_LIBRARY_FILE}" DESTINATION lib RENAME libonnxruntime.so.1)
endif()
configure_file(cmake/evaedge.pc.in "${CMAKE_CURRENT_BINARY_DIR}/evaedge.pc" @ONLY)
configure_file(cmake/evaedgeConfig.cmake.in "${CMAKE_CURRENT_BINARY_DIR}/evaedgeConfig.cmake" @ONLY)
configure_file(cmake/evaedgeConfigVersion.cmake.in "${CMAKE_CURRENT_BINARY_DIR}/evaedgeConfigVersion.cmake"
               @ONLY)
install(FILES "${CMAKE_CURRENT_BINARY_DIR}/evaedge.pc" DESTINATION lib/pkgconfig)
install(FILES "${CMAKE_CURRENT_BINARY_DIR}/evaedgeConfig.cmake"
              "${CMAKE_CURRENT_BINARY_DIR}/evaedgeConfigVersion.cmake" DESTINATION lib/cmake/evaedge)
