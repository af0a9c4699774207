# CMake toolchain file: cross-compiles the C runtime for 64-bit ARM Linux (Raspberry Pi 4/5, Jetson,
# i.MX 8) with Debian's cross compiler (apt-get install gcc-aarch64-linux-gnu libc6-dev-arm64-cross,
# or crossbuild-essential-arm64). scripts/build_c.sh --target aarch64 passes it:
#   cmake -S runtime -B build-arm64 -DCMAKE_TOOLCHAIN_FILE=runtime/cmake/aarch64-linux-gnu.cmake \
#         -DONNXRUNTIME_ROOT=/path/to/onnxruntime-linux-aarch64
# AARCH64_CC overrides the compiler (e.g. a Yocto or Linaro toolchain); AARCH64_SYSROOT its sysroot.
set(CMAKE_SYSTEM_NAME Linux)
set(CMAKE_SYSTEM_PROCESSOR aarch64)
if(DEFINED ENV{AARCH64_CC})
  set(CMAKE_C_COMPILER "$ENV{AARCH64_CC}")
else()
  set(CMAKE_C_COMPILER aarch64-linux-gnu-gcc)
endif()
if(DEFINED ENV{AARCH64_SYSROOT})
  set(CMAKE_FIND_ROOT_PATH "$ENV{AARCH64_SYSROOT}")
else()
  set(CMAKE_FIND_ROOT_PATH /usr/aarch64-linux-gnu)
endif()
# Libraries and headers of the target only; build tools (none here) from the host.
set(CMAKE_FIND_ROOT_PATH_MODE_PROGRAM NEVER)
set(CMAKE_FIND_ROOT_PATH_MODE_LIBRARY ONLY)
set(CMAKE_FIND_ROOT_PATH_MODE_INCLUDE ONLY)
set(CMAKE_FIND_ROOT_PATH_MODE_PACKAGE ONLY)
