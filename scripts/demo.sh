#!/usr/bin/env bash
# Set-up and demo in one command, on a fresh machine: installs the runtime alone (no torch, no
# extras) into .venv-demo and runs `evaedge demo` on the embedded default model, writing into
# out/demo (ignored by git; `--out DIR` elsewhere: the last --out given wins).
set -euo pipefail
cd "$(dirname "$0")/.."
python=${PYTHON:-python3}
[ -x .venv-demo/bin/python ] || "$python" -m venv .venv-demo
. .venv-demo/bin/activate
pip install -q --disable-pip-version-check .
evaedge demo --out out/demo "$@"
