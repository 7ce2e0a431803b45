#!/usr/bin/env bash
# Faults at scale: the benchmark against `colmin fake-server`, a loopback chat-completions
# server that answers every role competently and fails a fraction of the calls (5xx, 429 with
# Retry-After, closed connections, bodies cut off, hangs, prose, fenced and truncated JSON, empty
# answers, wrong ids, answers over 64 KiB, bodies over 4 MiB, bodies that are not a completion),
# run twice, each run against a fresh server on the same port. Prints wall time, episodes,
# fallbacks by role, repairs, injected faults by kind, and whether the two runs' results and
# transcripts are byte-identical.
#
#   scripts/faults-bench.sh [OUT]          # default: results/faults-<UTC time>
#
# Settings (environment): FAIL_RATE (0.3), SEED (1), METHODS ("colmin single"), TRAFFIC (both),
# SEEDS (1), JOBS (8: the episodes mostly wait on the server), FILTER (a scenario substring;
# default: the whole suite), TIMEOUT (client timeout_s, 1.0), RETRIES (client max_retries, 2),
# COLMIN (the binary; default target/release/colmin, built if missing).
set -euo pipefail
cd "$(dirname "$0")/.."
out="${1:-results/faults-$(date -u +%Y%m%d-%H%M%S)}"
fail_rate="${FAIL_RATE:-0.3}"
seed="${SEED:-1}"
methods="${METHODS:-colmin single}"
traffic="${TRAFFIC:-both}"
seeds="${SEEDS:-1}"
jobs="${JOBS:-8}"
timeout="${TIMEOUT:-1.0}"
retries="${RETRIES:-2}"
colmin="${COLMIN:-target/release/colmin}"
if [ -z "${COLMIN:-}" ] && [ ! -x "$colmin" ]; then
  cargo build --release -p colmin >&2
fi
mkdir -p "$out"

method_args=()
for m in $methods; do method_args+=(--method "$m"); done
filter_args=()
if [ -n "${FILTER:-}" ]; then filter_args=(--filter "$FILTER"); fi

port=0
for run in a b; do
  log="$out/server-$run.jsonl"
  rm -f "$log"
  # The server stops when its stdin closes: it is a coprocess whose stdin this script holds.
  coproc SERVER { exec "$colmin" fake-server --port "$port" --fail-rate "$fail_rate" --seed "$seed" \
    --log "$log" 2>"$out/server-$run.stderr"; }
  read -r url <&"${SERVER[0]}"
  port="${url#http://127.0.0.1:}"
  port="${port%/v1}"
  config="$out/config.toml"
  : >"$config"
  for role in negotiator candidates consensus shallow_reflection deep_reflection; do
    cat >>"$config" <<EOF
[models.$role]
base_url = "$url"
model = "fake-model"
timeout_s = $timeout
max_retries = $retries
backoff_initial_s = 0.01
backoff_max_s = 0.02
max_in_flight = 16

EOF
  done
  # The paper's setting (configs/paper.toml's three settings), so that every role is asked, the
  # candidates model included.
  printf '[latency]\nmode = "ideal"\n\n[negotiation]\nfeedback = "model"\nspeaking = "in_turn"\ncandidate_plans = "model"\n' \
    >>"$config"
  start=$(date +%s.%N)
  "$colmin" bench "${method_args[@]}" "${filter_args[@]}" --traffic "$traffic" --seeds "$seeds" --jobs "$jobs" \
    --quiet --replays none --config "$config" --out "$out/$run" >"$out/$run.stdout" 2>"$out/$run.stderr"
  end=$(date +%s.%N)
  echo "$start $end" >"$out/$run.wall"
  server_pid=$SERVER_PID
  exec {SERVER[1]}>&-
  wait "$server_pid"
done

python3 - "$out" "$retries" <<'PY'
import json, sys, collections
out, retries = sys.argv[1], int(sys.argv[2])
effects = {"retried": ["http_500", "http_503", "http_429_retry_after_0", "http_429_retry_after_1",
                       "connection_closed", "body_cut_off", "hang"],
           "model_error": ["huge_body", "not_openai"],
           "unusable": ["prose", "truncated_json", "empty_answer", "oversized_answer"]}
def lines(p):
    with open(p) as f:
        return [json.loads(l) for l in f if l.strip()]
report = []
for run in "ab":
    start, end = map(float, open(f"{out}/{run}.wall").read().split())
    results = lines(f"{out}/{run}/results.jsonl")
    manifest = json.load(open(f"{out}/{run}/run.json"))
    grid = len(manifest["scenarios"]) * len(manifest["traffic"]) * len(manifest["methods"]) * len(manifest["seeds"])
    fallbacks = collections.Counter()
    repairs = calls = negotiations = 0
    for r in results:
        p = r.get("process") or {}
        fallbacks.update(p.get("fallbacks", {}))
        repairs += p.get("repairs", 0)
        calls += p.get("calls", 0)
        negotiations += p.get("negotiations", 0)
    reasons = collections.Counter()
    for t in lines(f"{out}/{run}/transcripts.jsonl"):
        for n in t["negotiations"]:
            for rep in (n["transcript"] or {}).get("repairs", []):
                if rep["fallback"]:
                    reasons[rep["reason"].split(" (")[0].split(":")[0]] += 1
    log = lines(f"{out}/server-{run}.jsonl")
    summary = [l["summary"] for l in log if "summary" in l][0]
    faults = [l for l in log if "summary" not in l]
    # What the faults predict: one "unusable answer" fallback per spoilt answer, one "model
    # error" per unreadable body and per call whose last allowed attempt failed too.
    unusable = sum(1 for f in faults if f["kind"] in effects["unusable"])
    model_error = sum(1 for f in faults if f["kind"] in effects["model_error"]) + sum(
        1 for f in faults if f["kind"] in effects["retried"] and f["retry"] == retries)
    report.append(f"run {run}: {end - start:.1f} s wall, {len(results)} of {grid} episodes, "
                  f"{negotiations} negotiations, {calls} model calls")
    report.append(f"  server: {summary['chat_calls']} chat calls, {summary['faults']} faults "
                  f"({100 * summary['fault_rate']:.1f} %), {summary['duplicate_bodies']} duplicate bodies")
    report.append("  faults by kind: " + ", ".join(f"{k} {v}" for k, v in sorted(summary["by_kind"].items())))
    report.append("  fallbacks by role: " + ", ".join(f"{k} {v}" for k, v in sorted(fallbacks.items()))
                  + f" (total {sum(fallbacks.values())}); repairs {repairs}")
    report.append("  fallback reasons: " + ", ".join(f"{k} {v}" for k, v in sorted(reasons.items()))
                  + f"; predicted by the server's log: model error {model_error}, unusable answer {unusable}"
                  + f"; client retries: {summary['chat_calls'] - calls}")
same = all(open(f"{out}/a/{f}", "rb").read() == open(f"{out}/b/{f}", "rb").read()
           for f in ["results.jsonl", "transcripts.jsonl"])
report.append("results.jsonl and transcripts.jsonl of the two runs: " + ("identical" if same else "DIFFERENT"))
text = "\n".join(report)
print(text)
open(f"{out}/faults-report.txt", "w").write(text + "\n")
sys.exit(0 if same else 1)
PY
