#!/usr/bin/env python3
"""Two methods of one `colmin bench` run compared route by route: the mean over the routes of
each route's difference of its means over the seeds, with a 95 % t-interval over the routes
(an interval that excludes 0 separates them).

    scripts/paired-methods.py OUT A B [--traffic none|participants]

A and B are method names as `results.jsonl` writes them (`colmin`, `rule`, ...); runs with
`--latency` or `--llm` lists are compared within the same latency mode and model.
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
    ap.add_argument("a")
    ap.add_argument("b")
    ap.add_argument("--traffic", default="participants", choices=["none", "participants"])
    args = ap.parse_args()
    # (latency, model) -> route -> method -> seed -> (DS, time loss per CAV)
    runs = defaultdict(lambda: defaultdict(lambda: defaultdict(dict)))
    for r, latency, model, loss in episodes(args.out, "paired-methods"):
        if r["traffic"] == args.traffic and r["method"] in (args.a, args.b):
            runs[(latency, model)][r["scenario"]][r["method"]][r["seed"]] = (r["ds"], loss)
    printed = False
    for (latency, model), routes in sorted(runs.items()):
        diffs = ([], [])
        for by_method in routes.values():
            a, b = by_method.get(args.a, {}), by_method.get(args.b, {})
            seeds = sorted(set(a) & set(b))
            if not seeds:
                continue
            for i in (0, 1):
                diffs[i].append(statistics.mean(a[s][i] - b[s][i] for s in seeds))
        if not diffs[0]:
            continue
        printed = True
        (dm, dh), (tm, th) = interval(diffs[0]), interval(diffs[1])
        print(f"{args.a} - {args.b}, traffic {args.traffic}, {latency}, {model}, {len(diffs[0])} routes: "
              f"DS {dm:+.2f} ± {dh:.2f}, time loss per CAV {tm:+.2f} ± {th:.2f} s")
    if not printed:
        sys.exit(f"paired-methods: no route with both {args.a} and {args.b} in {args.out}")


if __name__ == "__main__":
    main()
