#!/usr/bin/env python3
"""Two methods of one `colmin bench` run compared route by route: the mean over the routes of
each route's difference of its means over the seeds, with a 95 % t-interval over the routes
(an interval that excludes 0 separates them).

    scripts/paired-methods.py OUT A B [--traffic none|participants] [--against DIR]

A and B are method names as `results.jsonl` writes them (`colmin`, `rule`, ...); runs with
`--latency` or `--llm` lists are compared within the same latency mode and model. With
`--against DIR`, B's episodes come from DIR instead: another run of the same routes and seeds
(two builds, or two settings, e.g. `scripts/paired-methods.py NEW colmin colmin --against OLD`
for a change's effect on colmin).
"""
import argparse
import os
import statistics
import sys
from collections import defaultdict

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from stats import episodes, interval  # noqa: E402


def runs(out, method, traffic):
    """(latency, model) -> route -> seed -> (DS, time loss per CAV) of `method` in `out`."""
    found = defaultdict(lambda: defaultdict(dict))
    for r, latency, model, loss in episodes(out, "paired-methods"):
        if r["traffic"] == traffic and r["method"] == method:
            found[(latency, model)][r["scenario"]][r["seed"]] = (r["ds"], loss)
    return found


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("out")
    ap.add_argument("a")
    ap.add_argument("b")
    ap.add_argument("--traffic", default="participants", choices=["none", "participants"])
    ap.add_argument("--against", metavar="DIR", help="B's episodes from this run instead of OUT")
    args = ap.parse_args()
    runs_a = runs(args.out, args.a, args.traffic)
    runs_b = runs(args.against or args.out, args.b, args.traffic)
    b_name = f"{args.b} of {args.against}" if args.against else args.b
    printed = False
    for key, routes in sorted(runs_a.items()):
        diffs = ([], [])
        for route, a in routes.items():
            b = runs_b.get(key, {}).get(route, {})
            seeds = sorted(set(a) & set(b))
            if not seeds:
                continue
            for i in (0, 1):
                diffs[i].append(statistics.mean(a[s][i] - b[s][i] for s in seeds))
        if not diffs[0]:
            continue
        printed = True
        latency, model = key
        (dm, dh), (tm, th) = interval(diffs[0]), interval(diffs[1])
        print(f"{args.a} - {b_name}, traffic {args.traffic}, {latency}, {model}, {len(diffs[0])} routes: "
              f"DS {dm:+.2f} ± {dh:.2f}, time loss per CAV {tm:+.2f} ± {th:.2f} s")
    if not printed:
        sys.exit(f"paired-methods: no route with both {args.a} and {b_name} in {args.out}")


if __name__ == "__main__":
    main()
