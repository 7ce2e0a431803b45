#!/usr/bin/env bash
# colmin against a real OpenAI-compatible server: llama-cpp-python's, with SmolLM2-135M.
#
#   scripts/llama-cpp-server-check.sh
#   LLAMA_VENV=/work/venv-llama scripts/llama-cpp-server-check.sh   # reuse a venv that has it
#
# It creates (or reuses) a venv with llama-cpp-python[server] (installing it compiles
# llama.cpp: about 10-15 minutes on 2 cores, once), fetches SmolLM2 (scripts/fetch-smollm2.sh),
# starts the server on loopback (with `--interrupt_requests False`: by default it ends a running
# streamed answer as soon as another request arrives, which cuts off a round's concurrent
# calls), and runs against it:
#   1. `colmin doctor --config --negotiate` (the probes, then one three-round negotiation with
#      every role's real prompts and schemas) and one `colmin run` episode, in the paper's
#      setting (every role asked, one call at a time);
#   2. one episode in the default setting (modelled latency, a round's negotiator calls at once);
#   3. one episode under `--latency realtime`, where the 135M model on a CPU is slower than the
#      negotiation's budget: the calls past it are abandoned, and the server must see them go
#      (its log says "Disconnected from client") and be free again soon after.
# It fails unless every probe passes, the answers come back schema-constrained (the
# structured-output form found is not `none`), episodes 1 and 2 record no fallback, and in 3 the
# server saw abandoned requests go. Needs python3 >= 3.9 and a release build of colmin (`cargo
# build --release -p colmin`), or COLMIN=path/to/colmin.
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
venv="${LLAMA_VENV:-$root/target/llama-venv}"
version="${LLAMA_CPP_PYTHON_VERSION:-0.3.38}"
colmin="${COLMIN:-$root/target/release/colmin}"
port="${LLAMA_PORT:-8766}"
scenario="${SCENARIO:-ic_straight_left_01}"
work="$(mktemp -d)"
server_pid=""
cleanup() { [ -n "$server_pid" ] && kill "$server_pid" 2>/dev/null; wait 2>/dev/null; rm -rf "$work"; }
trap cleanup EXIT
fail() { echo "llama-cpp-server-check: FAIL: $*" >&2; exit 1; }

[ -x "$colmin" ] || fail "no colmin binary at $colmin (cargo build --release -p colmin)"
if ! "$venv/bin/python" -c 'import llama_cpp.server' 2>/dev/null; then
  echo "installing llama-cpp-python[server]==$version into $venv (compiles llama.cpp)..." >&2
  python3 -m venv "$venv"
  "$venv/bin/pip" install --quiet "llama-cpp-python[server]==$version" >&2
fi
echo "llama-cpp-python $("$venv/bin/python" -c 'import llama_cpp; print(llama_cpp.__version__)')"
model="$("$root/scripts/fetch-smollm2.sh")"

"$venv/bin/python" -m llama_cpp.server --model "$model" --model_alias smollm2 --host 127.0.0.1 \
  --port "$port" --n_ctx 8192 --interrupt_requests False >"$work/server.log" 2>&1 &
server_pid=$!
url="http://127.0.0.1:$port/v1"
for _ in $(seq 120); do
  curl -sf "$url/models" >/dev/null 2>&1 && break
  kill -0 "$server_pid" 2>/dev/null || { cat "$work/server.log" >&2; fail "the server did not start"; }
  sleep 1
done
curl -sf "$url/models" >/dev/null || fail "the server does not answer at $url"

# Every role on the server; streamed, so that an abandoned request is cancelled (this server
# stops generating a running request only when a streamed request's connection closes; a plain
# one runs to its end). In the paper's setting
# (configs/paper.toml's three settings), so that every role is asked, the candidates model
# included, and in `ideal` latency: on 2 CPU cores the 135M model needs longer than a
# negotiation's budget, and ideal latency sets no deadline; a generous timeout.
roles="$work/roles.toml"
for role in negotiator candidates consensus shallow_reflection deep_reflection; do
  printf '[models.%s]\nbase_url = "%s"\nmodel = "smollm2"\ntimeout_s = 600.0\nmax_retries = 1\nstream = true\n\n' \
    "$role" "$url" >>"$roles"
done
config="$work/llama.toml"
cp "$roles" "$config"
printf '[latency]\nmode = "ideal"\n\n[negotiation]\nfeedback = "model"\nspeaking = "in_turn"\ncandidate_plans = "model"\n' \
  >>"$config"

echo "== colmin doctor --config $config"
"$colmin" doctor --config "$config" --negotiate | tee "$work/doctor.txt" || fail "colmin doctor found a problem"
[ "$(grep -c '^ok ' "$work/doctor.txt")" -eq 5 ] || fail "not every role passed"
grep -q 'structured output none' "$work/doctor.txt" && fail "the answers are not schema-constrained"
grep -q 'structured output json_object' "$work/doctor.txt" || fail "the server did not take json_object with a schema"

# The model calls, fallbacks and repairs of an episode's transcripts (a file); exits 1 on a
# fallback, or on no call at all.
fallbacks() {
  python3 - "$1" <<'PY'
import json, sys
calls = fallbacks = repairs = 0
reasons = {}
def walk(v):
    """Every transcript in a line (a dict with `repairs` and `accounting`), wherever it sits."""
    if isinstance(v, dict):
        if "repairs" in v and "accounting" in v:
            yield v
        else:
            for x in v.values():
                yield from walk(x)
    elif isinstance(v, list):
        for x in v:
            yield from walk(x)
with open(sys.argv[1]) as f:
    for line in f:
        for t in walk(json.loads(line)):
            calls += sum(t["accounting"].get("calls", {}).values())
            for r in t["repairs"]:
                if r.get("fallback"):
                    fallbacks += 1
                    reasons[r["reason"][:70]] = reasons.get(r["reason"][:70], 0) + 1
                else:
                    repairs += 1
print(f"model calls {calls}, format fallbacks {fallbacks}, repairs {repairs}")
for reason, n in sorted(reasons.items(), key=lambda kv: -kv[1]):
    print(f"  {n} x {reason}")
sys.exit(1 if fallbacks or calls == 0 else 0)
PY
}

# `colmin run` of the scenario with configuration $1 into $work/$2; prints its end.
episode() {
  local start
  start=$(date +%s)
  "$colmin" run "$scenario" --method colmin --config "$1" --out "$work/$2" --transcript \
    >"$work/$2.txt" 2>"$work/$2.err" || { cat "$work/$2.err" >&2; fail "colmin run failed"; }
  tail -n 15 "$work/$2.txt"
  echo "(episode: $(( $(date +%s) - start )) s wall time)"
  [ -s "$work/$2/transcripts.jsonl" ] || fail "no transcripts written"
}

echo "== 1. colmin run $scenario --method colmin --config $config (the paper's setting)"
episode "$config" run
fallbacks "$work/run/transcripts.jsonl" || fail "the episode recorded format fallbacks"

echo "== 2. the same in the default setting (modelled latency, a round's calls at once)"
episode "$roles" default
fallbacks "$work/default/transcripts.jsonl" || fail "the episode in the default setting recorded fallbacks"

echo "== 3. the same under --latency realtime: the calls past the budget are abandoned"
realtime="$work/realtime.toml"
cp "$roles" "$realtime"
printf '[latency]\nmode = "realtime"\n' >>"$realtime"
gone_before=$(grep -c "Disconnected from client" "$work/server.log" || true)
episode "$realtime" realtime
late=$(grep -o '[0-9]* x [a-z_]*: model error: model timed out: no answer within the budget' "$work/realtime.err" \
  | awk '{n += $1} END {print n + 0}')
# Until the server is free again: a tiny request's answer, timed from the episode's end.
freed=$(date +%s.%N)
curl -sf "$url/chat/completions" -H 'content-type: application/json' \
  -d '{"model":"smollm2","messages":[{"role":"user","content":"Say ok."}],"max_tokens":4}' >/dev/null \
  || fail "the server does not answer after the realtime episode"
freed=$(python3 -c "import sys; print(f'{float(sys.argv[2]) - float(sys.argv[1]):.2f}')" "$freed" "$(date +%s.%N)")
gone=$(( $(grep -c "Disconnected from client" "$work/server.log" || true) - gone_before ))
echo "calls abandoned at the budget: $late; requests the server saw go: $gone; free again after ${freed} s"
[ "$late" -gt 0 ] || fail "no call was abandoned under realtime latency (is the server faster than the budget?)"
[ "$gone" -gt 0 ] || fail "the server saw none of the abandoned requests go"
echo "llama-cpp-server-check: PASS"
