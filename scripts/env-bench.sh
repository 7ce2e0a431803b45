#!/usr/bin/env bash
# Env steps per second from Python against highway-env's intersection-v0, in the same run
# (docs/python.md, "Speed"): a venv with highway-env and the package's
# dependencies from PyPI, `pip install ./python` (a release build), then scripts/env-bench.py.
#
#   scripts/env-bench.sh [env-bench.py arguments, e.g. --seconds 10 --num-envs 4 16]
set -euo pipefail
cd "$(dirname "$0")/.."
root="$(pwd)"
venv="${COLMIN_PY_VENV:-$root/target/bench-venv}"
py="${PYTHON:-python3}"
if [ ! -x "$venv/bin/python" ]; then
  "$py" -m venv "$venv"
fi
"$venv/bin/python" -m pip install --quiet --disable-pip-version-check highway-env
# The documented install: a release build of the extension, as a user gets it.
"$venv/bin/python" -m pip install --quiet --disable-pip-version-check ./python
"$venv/bin/python" scripts/env-bench.py "$@"
