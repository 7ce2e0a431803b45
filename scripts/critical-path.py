#!/usr/bin/env python3
"""Where a benchmark's negotiation tokens and sequential model calls go.

    scripts/critical-path.py RESULTS_DIR [--method colmin]

Reads RESULTS_DIR/transcripts.jsonl (written by `colmin bench --out RESULTS_DIR`) and prints,
per method and traffic setting: negotiations, the share that converged, the rounds they ran
(how many negotiations ended after 1, 2, 3 ... rounds, with their mean tokens and sequential
calls), and the tokens by role (prompt + completion, per negotiation), from each transcript's
`accounting` (`role_tokens`, `critical_calls`); and, under modelled or realtime latency, what
became of the converged plans (applied, or refused at arrival: too late, after its members
had gone, or for safety or order) and how many negotiations ended out of time
(`negotiation.late_rounds`); and how many final plans took effect, and how many of those
give every member the intent it already held under the interim plan. Standard library only.
"""

import argparse
import collections
import json
import pathlib
import sys


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("dir", type=pathlib.Path)
    ap.add_argument("--method", action="append", help="only these methods (default: every model-driven one)")
    a = ap.parse_args()
    path = a.dir / "transcripts.jsonl"
    if not path.is_file():
        print(f"{path}: no such file (run `colmin bench --out {a.dir}` first)", file=sys.stderr)
        return 1
    groups: dict = collections.defaultdict(list)
    with path.open() as f:
        for n, line in enumerate(f, 1):
            line = line.strip()
            if not line:
                continue
            try:
                rec = json.loads(line)
            except json.JSONDecodeError as e:
                print(f"{path}:{n}: not JSON ({e}), skipped", file=sys.stderr)
                continue
            method = rec.get("method", "?")
            if a.method and method not in a.method:
                continue
            for neg in rec.get("negotiations", []):
                t = neg.get("transcript")
                if isinstance(t, dict) and isinstance(t.get("accounting"), dict) and "rounds" in t:
                    t = dict(t, _not_executed=neg.get("not_executed"), _arrived=bool(neg.get("arrivals")),
                             _plan=neg.get("plan") or {}, _interim=neg.get("interim") or {})
                    groups[(method, rec.get("traffic", "?"))].append(t)
    if not groups:
        print("no model-driven negotiations found", file=sys.stderr)
        return 1
    for (method, traffic), ts in sorted(groups.items()):
        n = len(ts)
        tokens = lambda t: t["accounting"].get("prompt_tokens", 0) + t["accounting"].get("completion_tokens", 0)
        calls = lambda t: sum(t["accounting"].get("calls", {}).values())
        critical = lambda t: t["accounting"].get("critical_calls", calls(t))
        converged = sum(1 for t in ts if t.get("converged"))
        print(f"\n## {method}, traffic {traffic}: {n} negotiations, {100 * converged / n:.1f} % converged")
        print(f"per negotiation: {sum(map(tokens, ts)) / n:,.0f} tokens, {sum(map(calls, ts)) / n:.2f} calls, "
              f"{sum(map(critical, ts)) / n:.2f} sequential")
        if any(t["_arrived"] for t in ts):
            conv = [t for t in ts if t.get("converged")]
            why = collections.Counter()
            for t in conv:
                w = t["_not_executed"] or "applied"
                why["too late" if "too late" in w else "members gone" if "still driving" in w
                    else "applied" if w == "applied" else "refused (safety, order)"] += 1
            shown = ", ".join(f"{k} {v}" for k, v in sorted(why.items()))
            late = sum(1 for t in ts if t.get("out_of_time"))
            print(f"converged plans: {shown}; converged and applied {100 * why['applied'] / n:.1f} % of the "
                  f"negotiations; ended out of time: {late}")
            took = [t for t in ts if t["_arrived"] and not t["_not_executed"]]
            same = sum(1 for t in took if t["_interim"]
                       and all(t["_plan"].get(k) == v for k, v in t["_interim"].items()))
            print(f"plans that took effect: {len(took)} of {n}, {same} of them the interim plan's intents for "
                  f"every member")
        print("\n| rounds | negotiations | converged | tokens | calls | sequential calls |")
        print("|---:|---:|---:|---:|---:|---:|")
        by_rounds = collections.defaultdict(list)
        for t in ts:
            by_rounds[len(t["rounds"])].append(t)
        for r, g in sorted(by_rounds.items()):
            m = len(g)
            conv = sum(1 for t in g if t.get("converged"))
            print(f"| {r} | {m} ({100 * m / n:.1f} %) | {conv} | {sum(map(tokens, g)) / m:,.0f} | "
                  f"{sum(map(calls, g)) / m:.2f} | {sum(map(critical, g)) / m:.2f} |")
        roles = collections.defaultdict(lambda: [0, 0])
        role_calls = collections.Counter()
        for t in ts:
            for role, pc in t["accounting"].get("role_tokens", {}).items():
                roles[role][0] += pc[0]
                roles[role][1] += pc[1]
            role_calls.update(t["accounting"].get("calls", {}))
        if roles:
            total = sum(p + c for p, c in roles.values()) or 1
            print("\n| role | calls | prompt tokens | completion tokens | share of tokens | tokens per call |")
            print("|---|---:|---:|---:|---:|---:|")
            for role, (p, c) in sorted(roles.items(), key=lambda kv: -sum(kv[1])):
                k = role_calls.get(role, 0) or 1
                print(f"| {role} | {role_calls.get(role, 0) / n:.2f} | {p / n:,.0f} | {c / n:,.0f} | "
                      f"{100 * (p + c) / total:.1f} % | {(p + c) / k:,.0f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
