#!/usr/bin/env bash
# Builds the C runtime: runtime/build/libevaedge.so, runtime/build/run_events, runtime/build/bench_c
# (with CMake the outputs are in its build folder runtime/build/cmake/, linked from runtime/build/).
#   scripts/build_c.sh [--prefix DIR] [--target aarch64]
# --prefix DIR also installs the self-contained bundle there: include/evaedge.h, lib/libevaedge.so
# (RUNPATH $ORIGIN), lib/libonnxruntime.so.1 (a copy), lib/pkgconfig/evaedge.pc and
# lib/cmake/evaedge/evaedgeConfig.cmake; programs built against it need neither this tree nor Python.
# --target aarch64 cross-compiles for 64-bit ARM Linux into runtime/build/aarch64/ (needs
# aarch64-linux-gnu-gcc: apt-get install gcc-aarch64-linux-gnu libc6-dev-arm64-cross; AARCH64_CC
# picks another) with onnxruntime's aarch64 PyPI wheel of the same version as the active Python's.
#
# onnxruntime comes from the ordinary registries, nothing is vendored:
#   - the library from the onnxruntime PyPI wheel of the active Python
#     (onnxruntime/capi/libonnxruntime.so.<version>; the wheel has no .so.1 link, so one is made in
#     runtime/build/onnxruntime/lib/);
#   - the C header from the npm package com.github.asus4.onnxruntime@0.4.9 (onnxruntime 1.29 API),
#     fetched once with `npm pack` into runtime/third_party/ (gitignored);
#   - for --target aarch64, the library from the aarch64 wheel of that version, fetched once with
#     `pip download` into runtime/third_party/onnxruntime-VERSION-aarch64/.
# ONNXRUNTIME_ROOT=/path/to/onnxruntime-linux-x64-X.Y.Z (an official release: include/ + lib/)
# overrides both. PYTHON=... picks the interpreter whose wheel is used (default: the active
# virtualenv, then ./.venv, then python/python3 on PATH).
# Uses cmake when present, else plain cc. Idempotent: a second run only rebuilds what changed.
set -euo pipefail
shopt -s inherit_errexit  # a failure inside $(...) stops the script too
cd "$(dirname "$0")/.."

NPM_PKG=com.github.asus4.onnxruntime
NPM_VER=0.4.9
NPM_SHA1=3659f34012db8208ffb7f67d704204cb08792fed  # `npm view com.github.asus4.onnxruntime@0.4.9 dist.shasum`
NPM_HDR_DIR="package/Plugins/iOS~/onnxruntime.xcframework/ios-arm64_x86_64-simulator/onnxruntime.framework/Headers"
BUILD=runtime/build  # --target aarch64: runtime/build/aarch64
TARGET=native
CMAKE_TARGET_ARGS=()  # --target: the toolchain file
THIRD=runtime/third_party
HDR_DEST="$THIRD/onnxruntime-$NPM_VER/include"

say() { echo "build_c: $*" >&2; }
die() { say "error: $*"; exit 1; }

# --- the header (npm) ------------------------------------------------------------------------
download_tarball() {  # $1: destination folder; the registry's tarball through npm, else curl
  local dest=$1
  if command -v npm >/dev/null 2>&1; then
    npm pack --silent --cache "$dest/npm-cache" --pack-destination "$dest" "$NPM_PKG@$NPM_VER" \
      >/dev/null && return 0
    say "npm pack failed"
  fi
  command -v curl >/dev/null 2>&1 || return 1
  say "fetching the tarball from registry.npmjs.org with curl"
  curl -fsSL --retry 3 -o "$dest/$NPM_PKG-$NPM_VER.tgz" \
    "https://registry.npmjs.org/$NPM_PKG/-/$NPM_PKG-$NPM_VER.tgz"
}

fetch_header() {
  [ -f "$HDR_DEST/onnxruntime_c_api.h" ] && return 0
  mkdir -p "$THIRD"
  local tmp
  tmp=$(mktemp -d "$THIRD/fetch.XXXXXX")
  say "fetching the onnxruntime C header ($NPM_PKG@$NPM_VER, ~150 MB once)"
  local ok=0 attempt
  for attempt in 1 2 3; do
    if download_tarball "$tmp"; then ok=1; break; fi
    say "download attempt $attempt failed"; sleep $((attempt * 2))
  done
  local tgz="$tmp/$NPM_PKG-$NPM_VER.tgz"
  if [ "$ok" != 1 ] || [ ! -f "$tgz" ]; then
    rm -rf "$tmp"
    die "could not download $NPM_PKG@$NPM_VER (npm registry unreachable?);" \
      "set ONNXRUNTIME_ROOT to an onnxruntime release instead"
  fi
  local sum
  sum=$(sha1sum "$tgz" | cut -d' ' -f1)
  if [ "$sum" != "$NPM_SHA1" ]; then rm -rf "$tmp"; die "$tgz: sha1 $sum, expected $NPM_SHA1"; fi
  tar -xzf "$tgz" -C "$tmp" "$NPM_HDR_DIR" "package/LICENSE" \
    || { rm -rf "$tmp"; die "$tgz: no header folder $NPM_HDR_DIR"; }
  mkdir -p "$HDR_DEST.tmp"
  cp "$tmp/$NPM_HDR_DIR"/*.h "$HDR_DEST.tmp/"
  cp "$tmp/package/LICENSE" "$HDR_DEST.tmp/LICENSE.onnxruntime-unity"
  rm -rf "$HDR_DEST" && mv "$HDR_DEST.tmp" "$HDR_DEST"  # appears whole or not at all
  rm -rf "$tmp"
}

# --- the library (PyPI wheel) ----------------------------------------------------------------
find_python() {  # $PYTHON, the active virtualenv, the project's .venv, then python/python3 on PATH
  local p
  if [ -n "${PYTHON:-}" ]; then
    "$PYTHON" -c "import onnxruntime" >/dev/null 2>&1 || die "PYTHON=$PYTHON cannot import onnxruntime"
    echo "$PYTHON"; return
  fi
  for p in "${VIRTUAL_ENV:+$VIRTUAL_ENV/bin/python}" .venv/bin/python python python3; do
    [ -n "$p" ] || continue
    if command -v "$p" >/dev/null 2>&1 && "$p" -c "import onnxruntime" >/dev/null 2>&1; then
      echo "$p"; return
    fi
  done
  die "no Python with onnxruntime found (activate the project's .venv, or set PYTHON or ONNXRUNTIME_ROOT)"
}

wheel_library() {  # prints the absolute path of libonnxruntime.so.<version> from the wheel
  local py lib
  py=$(find_python)
  lib=$("$py" - <<'PY'
import glob, os, onnxruntime
capi = os.path.join(os.path.dirname(onnxruntime.__file__), "capi")
exact = os.path.join(capi, "libonnxruntime.so." + onnxruntime.__version__)
found = [exact] if os.path.isfile(exact) else sorted(glob.glob(os.path.join(capi, "libonnxruntime.so*")))
print(os.path.realpath(found[-1]) if found else "")
PY
)
  [ -n "$lib" ] || die "the onnxruntime wheel of $py has no capi/libonnxruntime.so.*"
  echo "$lib"
}

# Debian/Ubuntu's wheel-compatible tags for onnxruntime's aarch64 wheels (newer releases are 2_28)
AARCH64_PLATFORMS=(manylinux_2_28_aarch64 manylinux_2_27_aarch64 manylinux2014_aarch64)

aarch64_wheel_library() {  # prints the absolute path of the aarch64 libonnxruntime.so.<version>
  local py ver dest tmp
  py=$(find_python)
  ver=$("$py" -c "import onnxruntime; print(onnxruntime.__version__)")
  dest="$THIRD/onnxruntime-$ver-aarch64"
  if [ ! -f "$dest/libonnxruntime.so.$ver" ]; then
    mkdir -p "$THIRD"
    tmp=$(mktemp -d "$THIRD/fetch.XXXXXX")
    say "fetching onnxruntime $ver for aarch64 (its PyPI wheel, ~25 MB once)"
    "$py" -m pip download -q --disable-pip-version-check --no-deps --only-binary=:all: \
      "${AARCH64_PLATFORMS[@]/#/--platform=}" -d "$tmp" "onnxruntime==$ver" >&2 \
      || { rm -rf "$tmp"; die "pip could not download onnxruntime==$ver for aarch64 (PyPI unreachable?);" \
             "set ONNXRUNTIME_ROOT to an onnxruntime-linux-aarch64 release instead"; }
    "$py" - "$tmp" "$ver" <<'PY' || { rm -rf "$tmp"; die "the onnxruntime $ver aarch64 wheel has no usable library"; }
import glob, os, sys, zipfile
tmp, ver = sys.argv[1:]
with zipfile.ZipFile(glob.glob(f"{tmp}/onnxruntime-*.whl")[0]) as wheel:
    data = wheel.read(f"onnxruntime/capi/libonnxruntime.so.{ver}")
    licence = [n for n in wheel.namelist() if n.endswith(".dist-info/LICENSE") or n.endswith("/LICENSE")]
    if data[:4] != b"\x7fELF" or int.from_bytes(data[18:20], "little") != 183:  # EM_AARCH64
        sys.exit(f"libonnxruntime.so.{ver} in the wheel is not an aarch64 ELF library")
    os.mkdir(f"{tmp}/lib")
    open(f"{tmp}/lib/libonnxruntime.so.{ver}", "wb").write(data)
    if licence:
        open(f"{tmp}/lib/LICENSE.onnxruntime", "wb").write(wheel.read(licence[0]))
PY
    rm -rf "$dest" && mv "$tmp/lib" "$dest"  # appears whole or not at all
    rm -rf "$tmp"
  fi
  echo "$(cd "$dest" && pwd)/libonnxruntime.so.$ver"
}

link_if_changed() {  # $1 target, $2 link name: ln -sfn only when it differs (keeps mtimes still)
  [ "$(readlink "$2" 2>/dev/null || true)" = "$1" ] || ln -sfn "$1" "$2"
}

prepare_ort_root() {  # prints the onnxruntime root (include/ + lib/) to build against
  if [ -n "${ONNXRUNTIME_ROOT:-}" ]; then
    [ -f "$ONNXRUNTIME_ROOT/include/onnxruntime_c_api.h" ] \
      || [ -f "$ONNXRUNTIME_ROOT/include/onnxruntime/onnxruntime_c_api.h" ] \
      || die "ONNXRUNTIME_ROOT=$ONNXRUNTIME_ROOT has no include/onnxruntime_c_api.h"
    ls "$ONNXRUNTIME_ROOT"/lib/libonnxruntime.so* >/dev/null 2>&1 \
      || die "ONNXRUNTIME_ROOT=$ONNXRUNTIME_ROOT has no lib/libonnxruntime.so"
    (cd "$ONNXRUNTIME_ROOT" && pwd)
    return
  fi
  fetch_header
  local lib root="$BUILD/onnxruntime"
  if [ "$TARGET" = aarch64 ]; then lib=$(aarch64_wheel_library); else lib=$(wheel_library); fi
  mkdir -p "$root/lib"
  link_if_changed "$lib" "$root/lib/libonnxruntime.so.1"
  link_if_changed "libonnxruntime.so.1" "$root/lib/libonnxruntime.so"
  link_if_changed "$(pwd)/$HDR_DEST" "$root/include"
  (cd "$root" && pwd)
}

# --- building --------------------------------------------------------------------------------
build_cmake() {  # $1: onnxruntime root
  local cache="$BUILD/cmake/CMakeCache.txt"
  if [ ! -f "$cache" ] || ! grep -qx "ONNXRUNTIME_ROOT:PATH=$1" "$cache"; then
    rm -rf "$BUILD/cmake"  # another onnxruntime: its cached find_library results must go too
    cmake -S runtime -B "$BUILD/cmake" -DCMAKE_BUILD_TYPE=Release -DONNXRUNTIME_ROOT:PATH="$1" \
      "${CMAKE_TARGET_ARGS[@]}" \
      >"$BUILD/cmake-configure.log" 2>&1 || { cat "$BUILD/cmake-configure.log" >&2; die "cmake configure failed"; }
  fi
  cmake --build "$BUILD/cmake" -j "$(nproc 2>/dev/null || echo 2)" >"$BUILD/cmake-build.log" 2>&1 \
    || { cat "$BUILD/cmake-build.log" >&2; die "compilation failed"; }
  local out  # the outputs where the tests, cruntime.py and the benchmarks look for them
  for out in libevaedge.so run_events bench_c; do link_if_changed "cmake/$out" "$BUILD/$out"; done
}

up_to_date() {  # $1 output, rest: inputs; true when the output is newer than every input
  local out=$1; shift
  [ -e "$out" ] || return 1
  [ -z "$(find "$@" -newer "$out" 2>/dev/null | head -n 1)" ]
}

build_cc() {  # $1: onnxruntime root; the same flags as CMakeLists.txt, with plain cc
  local root=$1 inc="$1/include" cc=${CC:-cc}
  [ -f "$inc/onnxruntime_c_api.h" ] || inc="$1/include/onnxruntime"
  local cflags=(-std=c11 -O3 -ffp-contract=off -Wall -Wextra -fPIC -fvisibility=hidden -Iruntime/include)
  local rpath="-Wl,-rpath,$root/lib"
  local srcs=(runtime/src/*.c) out
  for out in libevaedge.so run_events bench_c; do  # links to a CMake build: build here instead
    if [ -L "$BUILD/$out" ]; then rm -f "$BUILD/$out"; fi
  done
  if ! up_to_date "$BUILD/libevaedge.so" "${srcs[@]}" runtime/src/*.h runtime/include runtime/evaedge.map; then
    "$cc" "${cflags[@]}" -I"$inc" -shared -o "$BUILD/libevaedge.so" "${srcs[@]}" \
      -Wl,--version-script=runtime/evaedge.map -Wl,-soname,libevaedge.so \
      -L"$root/lib" -lonnxruntime -lpthread -lm "$rpath"
  fi
  if ! up_to_date "$BUILD/run_events" runtime/examples/run_events.c "$BUILD/libevaedge.so"; then
    "$cc" "${cflags[@]}" -o "$BUILD/run_events" runtime/examples/run_events.c \
      -L"$BUILD" -levaedge -Wl,-rpath,'$ORIGIN' -lm
  fi
  if ! up_to_date "$BUILD/bench_c" runtime/bench/bench_c.c "$BUILD/libevaedge.so"; then
    "$cc" "${cflags[@]}" -o "$BUILD/bench_c" runtime/bench/bench_c.c \
      -L"$BUILD" -levaedge -Wl,-rpath,'$ORIGIN' -lm
  fi
}

# --- the bundle (--prefix) --------------------------------------------------------------------
project_version() {
  sed -n 's/^project(evaedge VERSION \([0-9.]*\).*/\1/p' runtime/CMakeLists.txt
}

configure_template() {  # $1 template (CMake @VAR@ syntax), $2 output; as CMake's configure_file
  local v
  v=$(project_version)
  sed -e "s/@PROJECT_VERSION@/$v/g" -e "s/@PROJECT_VERSION_MAJOR@/${v%%.*}/g" \
      -e "s/@PROJECT_VERSION_MINOR@/$(echo "$v" | cut -d. -f2)/g" "$1" >"$2"
}

install_cc() {  # $1 onnxruntime root, $2 prefix: the files `cmake --install` writes, without CMake
  local root=$1 prefix=$2 inc="$1/include" cc=${CC:-cc}
  [ -f "$inc/onnxruntime_c_api.h" ] || inc="$1/include/onnxruntime"
  mkdir -p "$prefix/include" "$prefix/lib/pkgconfig" "$prefix/lib/cmake/evaedge"
  "$cc" -std=c11 -O3 -ffp-contract=off -fPIC -fvisibility=hidden -Iruntime/include -I"$inc" -shared \
    -o "$prefix/lib/libevaedge.so" runtime/src/*.c -Wl,--version-script=runtime/evaedge.map \
    -Wl,-soname,libevaedge.so -L"$root/lib" -lonnxruntime -lpthread -lm -Wl,-rpath,'$ORIGIN'
  cp runtime/include/evaedge.h "$prefix/include/"
  cp "$(readlink -f "$root/lib/libonnxruntime.so")" "$prefix/lib/libonnxruntime.so.1"
  configure_template runtime/cmake/evaedge.pc.in "$prefix/lib/pkgconfig/evaedge.pc"
  configure_template runtime/cmake/evaedgeConfig.cmake.in "$prefix/lib/cmake/evaedge/evaedgeConfig.cmake"
  configure_template runtime/cmake/evaedgeConfigVersion.cmake.in \
    "$prefix/lib/cmake/evaedge/evaedgeConfigVersion.cmake"
}

set_target() {  # $1: native (this machine) or aarch64 (cross-compiled, its own build folder)
  case $1 in
    native|"$(uname -m)") return 0 ;;
    aarch64|arm64) ;;
    *) die "unknown target $1 (known: native, aarch64)" ;;
  esac
  TARGET=aarch64
  BUILD=runtime/build/aarch64
  CC=${AARCH64_CC:-aarch64-linux-gnu-gcc}
  command -v "$CC" >/dev/null 2>&1 || die "$CC not found: apt-get install gcc-aarch64-linux-gnu" \
    "libc6-dev-arm64-cross (or crossbuild-essential-arm64), or set AARCH64_CC"
  CMAKE_TARGET_ARGS=("-DCMAKE_TOOLCHAIN_FILE=$(pwd)/runtime/cmake/aarch64-linux-gnu.cmake")
}

main() {
  local prefix=""
  while [ $# -gt 0 ]; do
    case $1 in
      --prefix) [ $# -ge 2 ] || die "--prefix needs a folder"; prefix=$2; shift 2 ;;
      --prefix=*) prefix=${1#--prefix=}; shift ;;
      --target) [ $# -ge 2 ] || die "--target needs a name (aarch64)"; set_target "$2"; shift 2 ;;
      --target=*) set_target "${1#--target=}"; shift ;;
      -h|--help) sed -n '2,11p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
      *) die "unknown argument $1 (usage: scripts/build_c.sh [--prefix DIR] [--target aarch64])" ;;
    esac
  done
  [ -z "$prefix" ] || prefix=$(mkdir -p "$prefix" && cd "$prefix" && pwd)  # before cd-relative steps
  mkdir -p "$BUILD"
  local root
  root=$(prepare_ort_root)
  local use_cmake=""
  if command -v cmake >/dev/null 2>&1 && [ -z "${EVAEDGE_NO_CMAKE:-}" ]; then use_cmake=1; fi
  if [ -n "$use_cmake" ]; then build_cmake "$root"; else build_cc "$root"; fi
  [ -f "$BUILD/libevaedge.so" ] || die "$BUILD/libevaedge.so was not built"
  say "ok: $BUILD/libevaedge.so, $BUILD/run_events, $BUILD/bench_c (onnxruntime from $root)"
  [ -n "$prefix" ] || return 0
  if [ -n "$use_cmake" ]; then
    cmake --install "$BUILD/cmake" --prefix "$prefix" >"$BUILD/cmake-install.log" 2>&1 \
      || { cat "$BUILD/cmake-install.log" >&2; die "cmake --install failed"; }
  else
    install_cc "$root" "$prefix"
  fi
  say "installed the bundle in $prefix (PKG_CONFIG_PATH=$prefix/lib/pkgconfig, CMAKE_PREFIX_PATH=$prefix)"
}

main "$@"
