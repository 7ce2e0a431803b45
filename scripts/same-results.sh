#!/usr/bin/env bash
# Whether a change left the benchmark's results unchanged, byte for byte.
#
#   scripts/same-results.sh BASELINE_DIR [SEEDS]
#
# Builds this tree's release binary, runs the benchmark (every method, both traffic settings,
# seeds 0..SEEDS-1, default 3, embedded model) into a temporary directory and compares its
# results.jsonl and transcripts.jsonl with BASELINE_DIR's (wall-clock figures live apart, in
# timings.jsonl, and are not compared). Make the baseline from the revision before the change:
#
#   git worktree add /tmp/base REV && (cd /tmp/base && cargo build --release -p colmin)
#   /tmp/base/target/release/colmin bench --seeds 3 --quiet --replays none --out /tmp/base-bench
#
# Prints IDENTICAL and exits 0, or names the files that differ and exits 1.
set -euo pipefail
base="${1:?usage: scripts/same-results.sh BASELINE_DIR [SEEDS]}"
seeds="${2:-3}"
cd "$(dirname "$0")/.."
cargo build --release -p colmin -q
out="$(mktemp -d)"
trap 'rm -rf "$out"' EXIT
./target/release/colmin bench --seeds "$seeds" --quiet --replays none --out "$out/bench" >/dev/null 2>&1
same=1
for f in results.jsonl transcripts.jsonl; do
  if cmp -s "$out/bench/$f" "$base/$f"; then
    echo "$f: identical ($(wc -l <"$base/$f") lines)"
  else
    echo "$f: DIFFERENT"
    same=0
  fi
done
if [ "$same" = 1 ]; then echo IDENTICAL; else echo "NOT IDENTICAL"; exit 1; fi
