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
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from stats import GAP_COLUMNS, GAP_FIGURES, episodes, interval, latency_gaps  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("out")
    ap.add_argument("--method", default="colmin")
    ap.add_argument("--model", default="builtin:random")
    ap.add_argument("--ideal-from", help="take the ideal lines from this directory instead")
    a = ap.parse_args()
    ideal = list(episodes(a.ideal_from, "latency-gap")) if a.ideal_from else None
    by_traffic = latency_gaps(list(episodes(a.out, "latency-gap")), a.method, a.model, ideal)
    if not by_traffic:
        sys.exit(f"latency-gap: no route of {a.method} with both models under both latency modes in {a.out}")
    for traffic, figs in sorted(by_traffic.items()):
        n = len(figs[(GAP_FIGURES[0], "ideal")])
        print(f"## {a.method}, {a.model} minus the embedded model, traffic {traffic}: {n} routes")
        print("| figure | ideal | modelled | modelled - ideal |")
        print("|---|---:|---:|---:|")
        for what in GAP_FIGURES:
            cells = []
            for lat in GAP_COLUMNS:
                m, h = interval(figs[(what, lat)])
                cells.append(f"{m:+.2f} ± {h:.2f}")
            print(f"| {what} | " + " | ".join(cells) + " |")
        print()


if __name__ == "__main__":
    main()
