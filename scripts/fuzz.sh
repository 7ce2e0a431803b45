#!/usr/bin/env bash
# Fuzzes every parser of colmin that takes untrusted text (model answers, the JSON extraction
# under them, scenario and configuration files, results files and the run manifest) with
# cargo-fuzz (libFuzzer), one target after another, and prints target / seconds / executions /
# coverage / features / crashes.
#
#   scripts/fuzz.sh [SECONDS_PER_TARGET] [TARGET...]     (default: 240 s each, every target)
#
# Needs cargo-fuzz (`cargo install cargo-fuzz`). On a stable toolchain it sets RUSTC_BOOTSTRAP=1
# for the nightly-only flags cargo-fuzz passes. Each target starts from its committed corpus
# (fuzz/corpus/T) and its regressions (fuzz/regressions/T, inputs that once crashed it) and
# writes what it finds to fuzz/work/T (not committed); a crash, timeout or out-of-memory input
# lands in fuzz/artifacts/T and makes this script exit non-zero. Logs: fuzz/logs/T.log.
# To fold the inputs that reach new edges into the committed corpus (what was done for the
# README's run):
#   fuzz/target/x86_64-unknown-linux-gnu/release/T -merge=1 -use_counters=0 -max_len=N \
#     fuzz/corpus/T fuzz/work/T
# or to minimise it whole: cargo fuzz cmin -s none T fuzz/corpus/T -- -max_len=N
set -euo pipefail
cd "$(dirname "$0")/.."

secs="${1:-240}"
shift || true
if ! [[ "$secs" =~ ^[0-9]+$ ]] || [ "$secs" -lt 1 ]; then
  echo "usage: scripts/fuzz.sh [SECONDS_PER_TARGET] [TARGET...]" >&2
  exit 2
fi
if ! cargo fuzz --version >/dev/null 2>&1; then
  echo "cargo-fuzz is required: cargo install cargo-fuzz" >&2
  exit 2
fi
if ! rustc --version | grep -q nightly; then
  export RUSTC_BOOTSTRAP=1
fi

# No sanitizer: the crates fuzzed have no unsafe code, so what is looked for is panics (with
# debug assertions and overflow checks on), timeouts and running out of memory; without
# AddressSanitizer the targets run about twice as fast.
flags=(--sanitizer none)
all=(parse_proposals parse_candidates parse_consensus parse_feedback parse_guidance extract_json
  scenario config results_jsonl transcripts_jsonl timings_jsonl manifest)
if [ "$#" -gt 0 ]; then targets=("$@"); else targets=("${all[@]}"); fi

# The longest input of a target, bytes, and its dictionary.
max_len() {
  case "$1" in
    parse_* | extract_json) echo 65540 ;; # the extractor's 64 KiB limit, plus header bytes
    scenario | config) echo 131072 ;;
    *) echo 262144 ;;
  esac
}
dict() {
  case "$1" in
    parse_* | extract_json) echo fuzz/dicts/model.dict ;;
    scenario) echo fuzz/dicts/scenario.dict ;;
    config) echo fuzz/dicts/config.dict ;;
    *) echo fuzz/dicts/results.dict ;;
  esac
}

echo "building ${#targets[@]} fuzz targets" >&2
cargo fuzz build "${flags[@]}" >&2

mkdir -p fuzz/logs
rows=()
failed=0
for t in "${targets[@]}"; do
  mkdir -p "fuzz/work/$t" "fuzz/corpus/$t" "fuzz/artifacts/$t"
  dirs=("fuzz/work/$t" "fuzz/corpus/$t")
  if [ -d "fuzz/regressions/$t" ]; then dirs+=("fuzz/regressions/$t"); fi
  before=$(find "fuzz/artifacts/$t" -type f | wc -l)
  log="fuzz/logs/$t.log"
  echo "fuzzing $t for $secs s (log: $log)" >&2
  rc=0
  cargo fuzz run "${flags[@]}" "$t" "${dirs[@]}" -- \
    -max_total_time="$secs" -print_final_stats=1 -max_len="$(max_len "$t")" -dict="$(dict "$t")" \
    -timeout=10 -rss_limit_mb=2048 -close_fd_mask=1 >"$log" 2>&1 || rc=$?
  after=$(find "fuzz/artifacts/$t" -type f | wc -l)
  crashes=$((after - before))
  if [ "$rc" -ne 0 ] && [ "$crashes" -eq 0 ]; then crashes="error (rc $rc)"; fi
  if [ "$crashes" != 0 ]; then failed=1; fi
  execs=$(grep -o 'stat::number_of_executed_units: *[0-9]*' "$log" | grep -o '[0-9]*$' | tail -n 1)
  # The last status line: "#N ... cov: C ft: F corp: ..."
  cov=$(grep -o 'cov: [0-9]* ft: [0-9]*' "$log" | tail -n 1)
  rows+=("$(printf '%-18s %6s %12s %8s %8s   %s' "$t" "$secs" "${execs:-?}" \
    "$(echo "$cov" | awk '{print $2}')" "$(echo "$cov" | awk '{print $4}')" "$crashes")")
done

printf '\n%-18s %6s %12s %8s %8s   %s\n' target seconds executions coverage features crashes
for r in "${rows[@]}"; do echo "$r"; done
if [ "$failed" -ne 0 ]; then
  echo "crashes: see fuzz/artifacts/ and fuzz/logs/" >&2
  exit 1
fi
