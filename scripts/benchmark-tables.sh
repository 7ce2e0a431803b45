#!/usr/bin/env bash
# Every table of the README and docs/benchmark.md, from one release build: the benchmark (every
# method, both traffic settings) in the default setting and in the paper's, the reference
# negotiators, the candidate count, the embedded vehicles' stubbornness and each protocol with
# and without latency, each over SEEDS seeds (default 5).
#
#   scripts/benchmark-tables.sh [SEEDS] [OUT_DIR]      (default: 5, results/tables)
#
# Each run's summary.md (with 95 % intervals) is in OUT_DIR/<name>/; the script prints where.
set -euo pipefail
cd "$(dirname "$0")/.."
seeds="${1:-5}"
out="${2:-results/tables}"
cargo build --release -p colmin
bin=./target/release/colmin
run() {
  local name="$1"
  shift
  rm -rf "${out:?}/$name"
  local start
  start=$(date +%s)
  "$bin" bench --seeds "$seeds" --quiet --replays none --out "$out/$name" "$@" >/dev/null
  echo "$name: $(( $(date +%s) - start )) s wall, $out/$name/summary.md"
}
# The default is the realistic setting (modelled latency, a round's negotiator calls at once,
# the candidate step by rules); configs/paper.toml is the paper's (ideal latency, in turn,
# candidates by the model).
paper=(--config configs/paper.toml)
# The benchmark: every method, both traffic settings, the embedded model.
run methods
run paper "${paper[@]}"
# The reference negotiators in every role, against the embedded model.
negotiators=(--traffic none --method none --method rule --method single --method colmin
  --llm builtin:embedded,builtin:random,builtin:aggressive,builtin:timid)
run negotiators "${negotiators[@]}"
run negotiators-paper "${paper[@]}" "${negotiators[@]}"
# The candidate count K and the embedded vehicles' stubbornness, in the paper's setting (under
# the default the reflections change nothing: README.md).
run candidates "${paper[@]}" --method colmin --candidates 1,2,3,4
for b in 0 0.3 0.6 0.9; do
  run "bias-$b" "${paper[@]}" --traffic none --method lmin --method lmin+esrm --method colmin --bias "$b"
done
# Each protocol without and with latency: colmin against rule, and the reference negotiator
# against the embedded model.
run latency --method colmin --method rule --latency ideal,modelled
run latency-paper "${paper[@]}" --method colmin --method rule --latency ideal,modelled
run latency-models --traffic none --method colmin --llm builtin:embedded,builtin:random --latency ideal,modelled
run latency-models-paper "${paper[@]}" --traffic none --method colmin --method single \
  --llm builtin:embedded,builtin:random --latency ideal,modelled
