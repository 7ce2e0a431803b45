#!/usr/bin/env bash
# colmin against a real OpenAI-compatible server: llama-cpp-python's, with SmolLM2-135M.
#
#   scripts/llama-cpp-server-check.sh
#   LLAMA_VENV=/work/venv-llama scripts/llama-cpp-server-check.sh   # reuse a venv that has it
#
# It creates (or reuses) a venv with llama-cpp-python[server] (installing it compiles
# llama.cpp: about 10-15 minutes on 2 cores, once), fetches SmolLM2 (scripts/fetch-smollm2.sh),
# starts the server on loopback, and runs `colmin doctor --config --negotiate` (the probes, then
# one three-round negotiation with every role's real prompts and schemas) and one `colmin run` episode
# against it. It fails unless every probe passes, the answers come back schema-constrained (the
# structured-output form found is not `none`), and the episode records no format fallback
# (no "unusable answer" or "model error" other than a deadline). Needs python3 >= 3.9 and a
# release build of colmin (`cargo build --release -p colmin`), or COLMIN=path/to/colmin.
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
  --port "$port" --n_ctx 8192 >"$work/server.log" 2>&1 &
server_pid=$!
url="http://127.0.0.1:$port/v1"
for _ in $(seq 120); do
  curl -sf "$url/models" >/dev/null 2>&1 && break
  kill -0 "$server_pid" 2>/dev/null || { cat "$work/server.log" >&2; fail "the server did not start"; }
  sleep 1
done
curl -sf "$url/models" >/dev/null || fail "the server does not answer at $url"

# Every role on the server; streamed, so that an abandoned request is cancelled (this server
# stops generating only when a streamed request's connection closes). In the paper's setting
# (configs/paper.toml's three settings), so that every role is asked, the candidates model
# included, and in `ideal` latency: on 2 CPU cores the 135M model needs longer than a
# negotiation's budget, and ideal latency sets no deadline; a generous timeout.
config="$work/llama.toml"
for role in negotiator candidates consensus shallow_reflection deep_reflection; do
  printf '[models.%s]\nbase_url = "%s"\nmodel = "smollm2"\ntimeout_s = 600.0\nmax_retries = 1\nstream = true\n\n' \
    "$role" "$url" >>"$config"
done
printf '[latency]\nmode = "ideal"\n\n[negotiation]\nfeedback = "model"\nspeaking = "in_turn"\ncandidate_plans = "model"\n' \
  >>"$config"

echo "== colmin doctor --config $config"
"$colmin" doctor --config "$config" --negotiate | tee "$work/doctor.txt" || fail "colmin doctor found a problem"
[ "$(grep -c '^ok ' "$work/doctor.txt")" -eq 5 ] || fail "not every role passed"
grep -q 'structured output none' "$work/doctor.txt" && fail "the answers are not schema-constrained"
grep -q 'structured output json_object' "$work/doctor.txt" || fail "the server did not take json_object with a schema"

echo "== colmin run $scenario --method colmin --config $config"
start=$(date +%s)
"$colmin" run "$scenario" --method colmin --config "$config" --out "$work/run" --transcript \
  >"$work/run.txt" 2>"$work/run.err" || { cat "$work/run.err" >&2; fail "colmin run failed"; }
tail -n 15 "$work/run.txt"
echo "(episode: $(( $(date +%s) - start )) s wall time)"
transcripts="$work/run/transcripts.jsonl"
[ -s "$transcripts" ] || fail "no transcripts written"
python3 - "$transcripts" <<'PY' || fail "the episode recorded format fallbacks"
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
echo "llama-cpp-server-check: PASS"
