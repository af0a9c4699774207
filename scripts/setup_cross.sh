#!/usr/bin/env bash
# Installs what the aarch64 bundle test needs (tests/test_c_aarch64.py): Debian's cross compiler
# for 64-bit ARM and qemu-user to run its programs (about 13 MB of packages, ~15 s). Never fails
# the caller: where apt is absent, not root, or the registry is unreachable, it says so and the
# test skips with that reason.  EVAEDGE_NO_CROSS=1 skips the install.
set -uo pipefail
PACKAGES=(gcc-aarch64-linux-gnu libc6-dev-arm64-cross qemu-user)
say() { echo "setup_cross: $*" >&2; }

have_tools() { command -v aarch64-linux-gnu-gcc >/dev/null 2>&1 && command -v qemu-aarch64 >/dev/null 2>&1; }

as_root() {  # runs "$@" as root: directly, or through sudo without a password prompt
  if [ "$(id -u)" = 0 ]; then "$@"; elif command -v sudo >/dev/null 2>&1; then sudo -n "$@"; else return 1; fi
}

install_packages() {
  local apt=(env DEBIAN_FRONTEND=noninteractive apt-get -y -qq --no-install-recommends install "${PACKAGES[@]}")
  as_root "${apt[@]}" >/dev/null 2>&1 && return 0
  as_root apt-get update -qq >/dev/null 2>&1 && as_root "${apt[@]}" >/dev/null 2>&1  # stale lists
}

main() {
  [ -z "${EVAEDGE_NO_CROSS:-}" ] || { say "EVAEDGE_NO_CROSS is set: not installing"; return 0; }
  have_tools && return 0
  command -v apt-get >/dev/null 2>&1 || { say "no apt-get: install an aarch64 cross compiler and qemu-user by hand"; return 0; }
  say "installing ${PACKAGES[*]}"
  if install_packages && have_tools; then say "ok"; else say "could not install ${PACKAGES[*]} (not root, or apt unreachable)"; fi
  return 0
}

main "$@"
