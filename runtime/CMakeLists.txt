# The evaedge C runtime: libevaedge.so on onnxruntime's C API, the example and the benchmark.
# Usually driven by scripts/build_c.sh; by hand:
#   cmake -S runtime -B runtime/build/cmake -DONNXRUNTIME_ROOT=/path/to/onnxruntime && cmake --build runtime/build/cmake
# ONNXRUNTIME_ROOT holds include/onnxruntime_c_api.h (or include/onnxruntime/...) and lib/libonnxruntime.so.
cmake_minimum_required(VERSION 3.16)
project(evaedge VERSION 0.1.0 LANGUAGES C)

set(ONNXRUNTIME_ROOT "" CACHE PATH "onnxruntime root with include/ and lib/")
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()
set(CMAKE_C_STANDARD 11)
set(CMAKE_C_STANDARD_REQUIRED ON)
set(CMAKE_C_EXTENSIONS OFF)
set(CMAKE_C_FLAGS_RELEASE "-O3")
# No fused multiply-add contraction: the UVG normalisation must round exactly like evaedge/uvg.py.
add_compile_options(-ffp-contract=off)
# Outputs next to each other in runtime/build/, where scripts and tests look for them.
set(EVAEDGE_OUT "${CMAKE_CURRENT_SOURCE_DIR}/build")
set(CMAKE_LIBRARY_OUTPUT_DIRECTORY "${EVAEDGE_OUT}")
set(CMAKE_RUNTIME_OUTPUT_DIRECTORY "${EVAEDGE_OUT}")

find_path(ORT_INCLUDE_DIR onnxruntime_c_api.h
  HINTS "${ONNXRUNTIME_ROOT}/include" "${ONNXRUNTIME_ROOT}/include/onnxruntime" NO_DEFAULT_PATH)
find_library(ORT_LIBRARY NAMES onnxruntime HINTS "${ONNXRUNTIME_ROOT}/lib" NO_DEFAULT_PATH)
if(NOT ORT_INCLUDE_DIR OR NOT ORT_LIBRARY)
  message(FATAL_ERROR "onnxruntime not found under ONNXRUNTIME_ROOT='${ONNXRUNTIME_ROOT}' "
                      "(run scripts/build_c.sh, or point it at a release with include/ and lib/)")
endif()
get_filename_component(ORT_LIB_DIR "${ORT_LIBRARY}" DIRECTORY)
find_package(Threads REQUIRED)

set(WARNINGS -Wall -Wextra -Wshadow -Wstrict-prototypes)

add_library(evaedge SHARED src/error.c src/contract.c src/runtime.c src/uvg.c src/uvg_api.c src/stream.c)
target_include_directories(evaedge PUBLIC include PRIVATE "${ORT_INCLUDE_DIR}")
target_compile_options(evaedge PRIVATE ${WARNINGS})
target_link_libraries(evaedge PRIVATE "${ORT_LIBRARY}" Threads::Threads m)
# Only evaedge_* leaves the library: hidden by default, EVAEDGE_API opens, the map script enforces.
# No VERSION/SOVERSION: one plain libevaedge.so (soname libevaedge.so), simple to copy and dlopen.
# The rpath set by hand (CMake's own pads it with an empty entry, which means the current directory).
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
  set_target_properties(${prog} PROPERTIES SKIP_BUILD_RPATH ON)
  target_link_options(${prog} PRIVATE "-Wl,-rpath,${EVAEDGE_OUT}")
endforeach()

install(TARGETS evaedge LIBRARY DESTINATION lib)
install(FILES include/evaedge.h DESTINATION include)
