#!/usr/bin/env bash
# Set-up and tests in one command, on a fresh machine: makes .venv, installs evaedge with every
# extra (torch pinned to the CPU build 2.13.0), builds the C runtime, installs the aarch64 cross
# compiler and qemu-user where apt can (scripts/setup_cross.sh), runs the whole test suite.
# Extra arguments go to pytest (e.g. ./scripts/test.sh -k uvg).
set -euo pipefail
cd "$(dirname "$0")/.."
python=${PYTHON:-python3}
[ -x .venv/bin/python ] || "$python" -m venv .venv
. .venv/bin/activate
pip install -q --disable-pip-version-check --upgrade pip
pip install -q --disable-pip-version-check -e ".[export,train,formats,video,live,test]"
if [ -x scripts/build_c.sh ]; then ./scripts/build_c.sh; fi
if [ -x scripts/setup_cross.sh ]; then ./scripts/setup_cross.sh; fi  # the aarch64 bundle test
set +e
python -m pytest -q "$@"
rc=$?
set -e
# exit code 5 = no tests collected: an empty run checks nothing, so it is not a pass here.
if [ "$rc" -eq 5 ]; then echo "test.sh: pytest collected no tests" >&2; exit 1; fi
exit "$rc"
