#!/usr/bin/env bash
# Every table of the README and docs/benchmark.md, from one release build: the benchmark (every
# method, both traffic settings), the reference negotiators, the candidate count, the embedded
# vehicles' stubbornness and modelled latency, each over SEEDS seeds (default 5).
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
# The benchmark: every method, both traffic settings, the embedded model.
run methods
# The reference negotiators in every role, against the embedded model.
run negotiators --traffic none --method none --method rule --method single --method colmin \
  --llm builtin:embedded,builtin:random,builtin:aggressive,builtin:timid
# The candidate count K.
run candidates --method colmin --candidates 1,2,3,4
# The embedded vehicles' stubbornness.
for b in 0 0.3 0.6 0.9; do
  run "bias-$b" --traffic none --method lmin --method lmin+esrm --method colmin --bias "$b"
done
# Negotiations that take simulated time.
run latency --method colmin --method rule --latency ideal,modelled
# The reference negotiator against the embedded model under both latency modes.
run latency-models --traffic none --method colmin --method single \
  --llm builtin:embedded,builtin:random --latency ideal,modelled
# The same, and colmin against rule with participants, with the shorter protocol (the
# candidate step by rules, a round's negotiator calls at once).
run latency-models-short --traffic none --method colmin \
  --llm builtin:embedded,builtin:random --latency ideal,modelled \
  --set negotiation.candidate_plans=rules --set negotiation.speaking=at_once
run latency-short --method colmin --method rule --latency ideal,modelled \
  --set negotiation.candidate_plans=rules --set negotiation.speaking=at_once
# Every method in the realistic configuration (modelled latency, the shorter protocol).
run realistic --config configs/realistic.toml
run negotiators-realistic --config configs/realistic.toml --traffic none --method none --method rule \
  --method single --method colmin --llm builtin:embedded,builtin:random,builtin:aggressive,builtin:timid
