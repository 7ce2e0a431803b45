#!/usr/bin/env python3
"""How much further a reference negotiator falls below the embedded model under modelled
latency than under ideal latency, paired by route.

    scripts/latency-gap.py OUT [--method colmin] [--model builtin:random] [--ideal-from DIR]

OUT is a `colmin bench` directory run with `--llm builtin:embedded,MODEL --latency
ideal,modelled`. With `--ideal-from DIR` the ideal lines come from DIR instead (another run
with `--llm builtin:embedded,MODEL` under ideal latency, e.g. `--config configs/paper.toml`:
the realistic default against the paper's setting) and the modelled ones from OUT. For each route: the mean over its seeds of MODEL's time loss per CAV (and DS)
minus the embedded model's, under each latency mode, and the difference of the two gaps
(modelled - ideal). Prints the means over routes with 95 % t-intervals over the routes (the
summary's paired tables give each gap alone; this gives their difference, whose interval says
whether the gap really widened).
"""
import argparse
import os
import statistics
import sys
from collections import defaultdict

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from stats import episodes, interval  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("out")
    ap.add_argument("--method", default="colmin")
    ap.add_argument("--model", default="builtin:random")
    ap.add_argument("--ideal-from", help="take the ideal lines from this directory instead")
    a = ap.parse_args()
    # (route, traffic) -> (model, latency, seed) -> (time loss per CAV, DS)
    runs = defaultdict(dict)
    sources = [(a.out, ("modelled",) if a.ideal_from else ("ideal", "modelled"))]
    if a.ideal_from:
        sources.append((a.ideal_from, ("ideal",)))
    for out, wanted in sources:
        for r, latency, model, loss in episodes(out, "latency-gap"):
            if r["method"] == a.method and latency in wanted and model in ("builtin:embedded", a.model):
                runs[(r["scenario"], r["traffic"])][(model, latency, r["seed"])] = (loss, r["ds"])
    by_traffic = defaultdict(lambda: defaultdict(list))
    for (route, traffic), d in runs.items():
        seeds = sorted({k[2] for k in d})

        def gap(latency, i):
            pairs = [(d.get((a.model, latency, s)), d.get(("builtin:embedded", latency, s))) for s in seeds]
            pairs = [(m[i], e[i]) for m, e in pairs if m and e]
            return statistics.mean(m - e for m, e in pairs) if pairs else None

        for i, what in ((0, "time loss per CAV, s"), (1, "DS")):
            ideal, modelled = gap("ideal", i), gap("modelled", i)
            if ideal is None or modelled is None:
                continue
            by_traffic[traffic][(what, "ideal")].append(ideal)
            by_traffic[traffic][(what, "modelled")].append(modelled)
            by_traffic[traffic][(what, "modelled - ideal")].append(modelled - ideal)
    if not by_traffic:
        sys.exit(f"latency-gap: no route of {a.method} with both models under both latency modes in {a.out}")
    for traffic, figs in sorted(by_traffic.items()):
        n = len(figs[("time loss per CAV, s", "ideal")])
        print(f"## {a.method}, {a.model} minus the embedded model, traffic {traffic}: {n} routes")
        print("| figure | ideal | modelled | modelled - ideal |")
        print("|---|---:|---:|---:|")
        for what in ("time loss per CAV, s", "DS"):
            cells = []
            for lat in ("ideal", "modelled", "modelled - ideal"):
                m, h = interval(figs[(what, lat)])
                cells.append(f"{m:+.2f} ± {h:.2f}")
            print(f"| {what} | " + " | ".join(cells) + " |")
        print()


if __name__ == "__main__":
    main()
