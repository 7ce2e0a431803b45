#!/usr/bin/env python3
"""Issue 16's benchmark criteria (negotiation in real time) for one setting, measured in one
run, each against its target.

    scripts/realtime-criteria.py [--seeds 5] [--gap-seeds 20] [--set KEY=VALUE ...]
                                 [--config FILE] [--filter SUBSTR] [--out DIR | --from DIR]
                                 [--colmin BIN] [--perf-iterations N]

Runs `colmin bench --traffic none --method colmin --llm builtin:embedded,builtin:random
--latency ideal,modelled` over max(SEEDS, GAP_SEEDS) seeds (with the given `--set`s and
`--config`; about 15 s for 20 seeds on two cores) and `colmin perf --negotiation` under each
protocol, then prints a table:

- DS under modelled latency within 3 points of ideal, without participants, and no collision
  while a negotiation was pending (seeds 0..SEEDS-1, the embedded model);
- at most 2,500 tokens and 6 sequential model calls per negotiation, at a convergence no lower
  than the 52.8 % of the issue's filing (seeds 0-4, commit a491b37), under modelled latency;
  and that convergence as colmin reads it (docs/performance.md, "How the token target's
  convergence is read"): the negotiations that end in a converged plan which takes effect, no
  fewer than with every round run (`--set negotiation.late_rounds=run`, the behaviour before
  late rounds were skipped), measured by a second, smaller run of the same setting (embedded
  model, modelled latency, seeds 0..SEEDS-1) into OUT/every-round: "yes" where the share is no
  lower, "not separated" where it is lower within the 95 % interval of the difference (normal,
  negotiations taken as independent), "no" where it is lower beyond it;
- the negotiation's overhead outside the model at most 0.2 ms per round (wall clock, so noisy);
- the random reference negotiator further below the embedded model under modelled latency than
  under ideal, paired by route over seeds 0..GAP_SEEDS-1 (scripts/latency-gap.py's figure):
  "yes" when the 95 % interval of the change over routes is above zero, "no" when it is below,
  "not separated" when it spans zero.

The token and convergence criteria are read on their point estimates, as the issue states them
("no lower than", "at most"); the gap on its interval, since the issue asks whether it widened.

With `--from DIR` the benchmark is not run: DIR is such a run already (its seeds are taken as
they are), and DIR/every-round the run with every round, where there is one. The criteria on real servers (doctor and an episode against llama-cpp-python, a
hanging server, a server whose answers are unusable) are not benchmark figures; see
scripts/llama-cpp-server-check.sh and docs/reliability.md.
"""
import argparse
import json
import math
import os
import re
import subprocess
import sys
import tempfile

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from stats import GAP_COLUMNS, episodes, interval, latency_gaps  # noqa: E402

PROG = "realtime-criteria"
CONVERGENCE_AT_FILING = 52.8


def run(cmd):
    """Runs `cmd`, exiting with its output when it fails; returns its standard output."""
    p = subprocess.run(cmd, capture_output=True, text=True)
    if p.returncode != 0:
        sys.exit(f"{PROG}: {' '.join(cmd)} exited with {p.returncode}:\n{p.stderr.strip()[-2000:]}")
    return p.stdout


def setting_args(a, extra_sets=()):
    """The run's setting as `colmin bench` takes it: `--config`, `--filter` and each `--set`."""
    args = ["--config", a.config] if a.config else []
    args += ["--filter", a.filter] if a.filter else []
    for s in list(a.set) + list(extra_sets):
        args += ["--set", s]
    return args


def bench(a, out):
    cmd = [a.colmin, "bench", "--seeds", str(max(a.seeds, a.gap_seeds)), "--traffic", "none"]
    cmd += ["--method", "colmin", "--llm", "builtin:embedded,builtin:random", "--latency", "ideal,modelled"]
    cmd += ["--quiet", "--replays", "none", "--out", out]
    run(cmd + setting_args(a))


def bench_every_round(a, out):
    """The same setting with every round run: colmin, the embedded model, modelled latency,
    seeds 0..SEEDS-1, into `out`."""
    cmd = [a.colmin, "bench", "--seeds", str(a.seeds), "--traffic", "none", "--method", "colmin"]
    cmd += ["--latency", "modelled", "--quiet", "--replays", "none", "--out", out]
    run(cmd + setting_args(a, ["negotiation.late_rounds=run"]))


def converged_applied(out, seeds):
    """(negotiations, converged, converged and applied) of colmin with the embedded model under
    modelled latency, without participants, over seeds 0..seeds-1, from `out`/transcripts.jsonl:
    "applied" is a converged final plan that took effect when it arrived (no `not_executed`), as
    scripts/critical-path.py counts it. None where the file does not exist; exits with the file
    and line on a line that is not a transcripts line."""
    path = os.path.join(out, "transcripts.jsonl")
    if not os.path.isfile(path):
        return None
    counts = [0, 0, 0]
    with open(path, encoding="utf-8") as lines:
        for n, line in enumerate(lines, 1):
            try:
                rec = json.loads(line)
                negotiations = rec["negotiations"]
                wanted = (rec["method"] == "colmin" and rec["traffic"] == "none" and int(rec["seed"]) < seeds
                          and (rec.get("latency") or "ideal") == "modelled"
                          and (rec.get("model") or "builtin:embedded") == "builtin:embedded")
                if not wanted:
                    continue
                for neg in negotiations:
                    t = neg.get("transcript")
                    if not isinstance(t, dict):
                        continue
                    counts[0] += 1
                    if t.get("converged"):
                        counts[1] += 1
                        counts[2] += 0 if neg.get("not_executed") else 1
            except (ValueError, TypeError, KeyError, AttributeError) as e:
                sys.exit(f"{PROG}: {path}:{n}: not a transcripts line ({e!r})")
    return tuple(counts)


def share(counts, i):
    """`counts[i]` as a share of `counts[0]` (negotiations), percent."""
    return 100.0 * counts[i] / counts[0] if counts[0] else 0.0


def overhead_us(colmin, protocol, iterations):
    """`colmin perf --negotiation`'s overhead outside the model per round, microseconds."""
    cmd = [colmin, "perf", "--negotiation", "--protocol", protocol]
    if iterations:
        cmd += ["--iterations", str(iterations)]
    text = run(cmd)
    m = re.search(r"outside_model_round_us=([0-9.]+)", text)
    if not m:
        sys.exit(f"{PROG}: no outside_model_round_us in the output of perf --protocol {protocol}:\n{text}")
    return float(m.group(1))


def embedded_figures(eps, out, seeds):
    """DS per latency mode, collisions while pending, the modelled negotiation figures, and the
    seeds read, of colmin with the embedded model over seeds 0..seeds-1, without participants,
    from the episodes `eps` of the run in `out`."""
    ds = {"ideal": [], "modelled": []}
    pending = 0
    neg = {"negotiations": 0, "tokens": 0, "critical_calls": 0, "converged": 0}
    read = set()
    for r, latency, model, _ in eps:
        if r["method"] != "colmin" or model != "builtin:embedded" or r["traffic"] != "none" or r["seed"] >= seeds:
            continue
        if latency not in ds:
            continue
        ds[latency].append(r["ds"])
        read.add(r["seed"])
        if latency == "modelled":
            pending += r.get("pending_collisions") or 0
            p = r.get("process") or {}
            neg["negotiations"] += p.get("negotiations", 0)
            neg["tokens"] += p.get("prompt_tokens", 0) + p.get("completion_tokens", 0)
            neg["critical_calls"] += p.get("critical_calls", 0)
            neg["converged"] += p.get("converged", 0)
    if not ds["ideal"] or not ds["modelled"]:
        sys.exit(f"{PROG}: {out} has no colmin episode of the embedded model under both latency modes")
    return ds, pending, neg, sorted(read)


def applied_row(now, every, every_dir):
    """The row of the convergence as colmin reads it: the share of negotiations that end in a
    converged plan which takes effect, against the same setting with every round run, with the
    difference's 95 % interval (normal, negotiations taken as independent draws). "yes" where
    the share is no lower, "not separated" where it is lower within the interval, "no" where it
    is lower beyond it."""
    what = "| converged plans that take effect (the convergence target as colmin reads it) |"
    if now is None:
        return f"{what} | not measured: no transcripts.jsonl in the run | **no** |"
    if every is None:
        return f"{what} | not measured: no run with every round in {every_dir} | |"
    if now[0] == 0 or every[0] == 0:
        return f"{what} | not measured: no negotiation under modelled latency | **no** |"
    p, q = share(now, 2), share(every, 2)
    half = 1.96 * math.sqrt(p * (100 - p) / now[0] + q * (100 - q) / every[0])
    target = f"at least as with every round run: {q:.1f} % of {every[0]} (converging {share(every, 1):.1f} %)"
    holds = "yes" if p >= q else "not separated" if p + half >= q else "**no**"
    return f"{what} {target} | {p:.1f} % of {now[0]} ({p - q:+.1f} ± {half:.1f} points) | {holds} |"


def yes(ok):
    return "yes" if ok else "**no**"


def seed_range(seeds):
    """`0-4`, or the seeds themselves where they are not a range."""
    if seeds == list(range(seeds[0], seeds[0] + len(seeds))):
        return f"{seeds[0]}-{seeds[-1]}" if len(seeds) > 1 else f"{seeds[0]}"
    return ", ".join(map(str, seeds))


def widened(gaps):
    """The random gap's row: its change with its interval over routes, and whether the interval
    is above 0 ("yes"), below it ("no") or spans it ("not separated"); one route has none."""
    (gi, hi), (gm, hm), (gd, hd) = (interval(gaps[("time loss per CAV, s", c)]) for c in GAP_COLUMNS)
    measured = f"{gd:+.2f} ± {hd:.2f} s (ideal {gi:+.2f} ± {hi:.2f}, modelled {gm:+.2f} ± {hm:.2f})"
    if len(gaps[("time loss per CAV, s", "ideal")]) < 2:
        return f"{gd:+.2f} s over one route: no interval", "not separated"
    if gd - hd > 0:
        return measured, "yes"
    if gd + hd < 0:
        return measured, "**no**"
    return measured, "not separated"


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=5, help="seeds of the DS and token criteria (default 5)")
    ap.add_argument("--gap-seeds", type=int, default=20, help="seeds of the random gap (default 20)")
    ap.add_argument("--set", action="append", default=[], help="a setting, as colmin bench --set takes it")
    ap.add_argument("--config", help="a configuration file, as colmin bench --config takes it")
    ap.add_argument("--filter", help="only the scenarios whose name contains this, as colmin bench --filter")
    ap.add_argument("--perf-iterations", type=int, help="negotiations perf times (default: its own, 2,000)")
    ap.add_argument("--out", help="where the benchmark run goes (default: a temporary directory, removed after)")
    ap.add_argument("--from", dest="from_dir", help="an earlier run of the same benchmark: do not run it")
    ap.add_argument("--colmin", default="target/release/colmin", help="the binary (default target/release/colmin)")
    a = ap.parse_args()
    if a.seeds < 1 or a.gap_seeds < 1:
        sys.exit(f"{PROG}: --seeds and --gap-seeds must be at least 1")
    if a.from_dir and (a.set or a.config or a.out or a.filter):
        sys.exit(f"{PROG}: --from reads a finished run; --set, --config, --filter and --out belong to a new one")
    if not a.from_dir and not os.access(a.colmin, os.X_OK):
        sys.exit(f"{PROG}: no binary at {a.colmin} (cargo build --release -p colmin, or --colmin BIN)")
    tmp = None
    out = a.from_dir or a.out
    if out is None:
        tmp = tempfile.TemporaryDirectory(prefix="realtime-criteria-")
        out = os.path.join(tmp.name, "bench")
    every = os.path.join(out, "every-round")
    if not a.from_dir:
        bench(a, out)
        bench_every_round(a, every)
    eps = list(episodes(out, PROG))
    ds, pending, neg, read = embedded_figures(eps, out, a.seeds)
    gaps = latency_gaps(eps, "colmin", "builtin:random", seeds=a.gap_seeds).get("none")
    if not gaps:
        sys.exit(f"{PROG}: {out} has no route with both models under both latency modes")
    if a.from_dir:
        settings = f"the run in {a.from_dir} (its settings in its run.json)"
    else:
        given = " ".join(f"--set {s}" for s in a.set) + (f" --config {a.config}" if a.config else "")
        settings = given.strip() or "the default setting"
    where = "a temporary directory, removed" if tmp else out
    routes = len(gaps[("time loss per CAV, s", "ideal")])
    print(f"## Issue 16's benchmark criteria: {settings}")
    print(
        f"(colmin, embedded model, traffic none; DS and tokens over seeds {seed_range(read)}; the random gap "
        f"over the seeds below {a.gap_seeds}, {routes} routes; {where})"
    )
    print()
    print("| criterion | target | measured | holds |")
    print("|---|---|---|---|")
    ds_ideal, ds_modelled = (sum(ds[k]) / len(ds[k]) for k in ("ideal", "modelled"))
    print(f"| DS, modelled against ideal | within 3 points | {ds_modelled:.2f} against {ds_ideal:.2f} | {yes(ds_modelled >= ds_ideal - 3.0)} |")
    print(f"| collisions while a negotiation was pending | 0 | {pending} | {yes(pending == 0)} |")
    n = neg["negotiations"]
    if n == 0:
        for what in ("tokens per negotiation", "sequential calls per negotiation", "convergence"):
            print(f"| {what} | | not measured: no negotiation under modelled latency | **no** |")
    else:
        tokens, calls, conv = neg["tokens"] / n, neg["critical_calls"] / n, 100.0 * neg["converged"] / n
        print(f"| tokens per negotiation | at most 2,500 | {tokens:,.0f} | {yes(tokens <= 2500)} |")
        print(f"| sequential calls per negotiation | at most 6 | {calls:.2f} | {yes(calls <= 6)} |")
        print(f"| convergence | at least {CONVERGENCE_AT_FILING} % | {conv:.1f} % of {n} | {yes(conv >= CONVERGENCE_AT_FILING)} |")
    print(applied_row(converged_applied(out, a.seeds), converged_applied(every, a.seeds), every))
    for protocol in ("shorter", "paper"):
        what = f"| overhead outside the model per round, {protocol} protocol (this build) | at most 200 us |"
        if os.access(a.colmin, os.X_OK):
            us = overhead_us(a.colmin, protocol, a.perf_iterations)
            print(f"{what} {us:.0f} us | {yes(us <= 200)} |")
        else:
            print(f"{what} not measured: no binary at {a.colmin} | |")
    measured, holds = widened(gaps)
    print(f"| random minus embedded, time loss per CAV: modelled - ideal | above 0 | {measured} | {holds} |")
    if tmp:
        tmp.cleanup()


if __name__ == "__main__":
    main()
