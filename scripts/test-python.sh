#!/usr/bin/env bash
# The Python package (python/): a fresh virtual environment from PyPI, the extension built by
# `maturin develop` into the workspace's target/ (python/ is a workspace member, so the
# dependencies `cargo test --workspace` built are reused), and its pytest suite (PettingZoo's
# and Gymnasium's API checks, rewards and ends, determinism, the vector environment, equality
# with `colmin run`, `colmin.negotiate` against `colmin serve`, errors, the docs' loop).
# .ci/run calls it after the Rust tests.
#
#   scripts/test-python.sh            # debug build, as CI runs it
#   COLMIN_PY_RELEASE=1 scripts/test-python.sh   # release build
set -euo pipefail
cd "$(dirname "$0")/.."
root="$(pwd)"
venv="${COLMIN_PY_VENV:-$root/target/python-venv}"
py="${PYTHON:-python3}"
t0=$(date +%s)
if ! "$py" -c 'import venv, ensurepip' >/dev/null 2>&1; then
  echo "python3-venv is missing: installing it (Debian's package)" >&2
  apt-get install -y -q python3-venv >/dev/null || { apt-get update -q >/dev/null && apt-get install -y -q python3-venv >/dev/null; }
fi
rm -rf "$venv"
"$py" -m venv "$venv"
"$venv/bin/python" -m pip install --quiet --disable-pip-version-check maturin pettingzoo gymnasium numpy pytest
t1=$(date +%s)
# The command the equality tests compare with (already built by `cargo test --workspace`).
[ -x target/debug/colmin ] || cargo build -q -p colmin
profile=()
if [ "${COLMIN_PY_RELEASE:-0}" = 1 ]; then profile=(--release); fi
(cd python && VIRTUAL_ENV="$venv" PATH="$venv/bin:$PATH" maturin develop -q "${profile[@]}" --manifest-path Cargo.toml)
t2=$(date +%s)
"$venv/bin/python" -m pytest python/tests -q -p no:cacheprovider
t3=$(date +%s)
echo "python: venv $((t1 - t0)) s, build $((t2 - t1)) s, tests $((t3 - t2)) s"
