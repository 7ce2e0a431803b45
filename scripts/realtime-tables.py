#!/usr/bin/env python3
"""The tables of docs/benchmark.md's "Real time" section that measure the realistic
configuration and the shorter protocol: each setting's run of `colmin bench` (5 seeds by
default), printed as the section's table rows.

    scripts/realtime-tables.py [--seeds N] [--out DIR] [--colmin PATH]

Every run goes to DIR/<name>-<traffic> (default results/realtime; an existing run directory is
replaced), with its summary.md; the rows are printed in the section's order: the shorter
protocol, the decode rates, which plans take effect, the interim plan. Needs a release build
(`cargo build --release -p colmin`).
"""
import argparse
import os
import re
import shutil
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
REALISTIC = ["--config", os.path.join(ROOT, "configs", "realistic.toml")]
# The paper's protocol (in turn, candidates by the model); `--latency` picks ideal or modelled.
PAPER = ["--config", os.path.join(ROOT, "configs", "paper.toml")]


def tables(path):
    """Every `| Method | ...` table of a summary.md, by traffic section: {traffic: {method: {column: cell}}}."""
    out = {}
    text = open(path, encoding="utf-8").read()
    for section in re.split(r"^## ", text, flags=re.M)[1:]:
        traffic = "none" if section.startswith("Without") else "participants"
        rows = out.setdefault(traffic, {})
        header = None
        for line in section.split("\n"):
            if not line.startswith("|"):
                header = None
                continue
            cells = [c.strip() for c in line.strip("|").split("|")]
            if cells[0] == "Method":
                header = cells
            elif header and not set(cells[0]) <= set("-:"):
                key = cells[0] if header[1] != "model" else f"{cells[0]} vs {cells[1]}"
                row = rows.setdefault(key, {})
                for h, c in zip(header[1:], cells[1:]):
                    row.setdefault(h, c)
    return out


class Runner:
    """Runs `colmin bench`, once per traffic setting and argument list: the tables share runs
    (the realistic configuration at the profile's rate is a row of all four)."""

    def __init__(self, colmin, seeds, out):
        self.colmin, self.seeds, self.out = colmin, seeds, out
        self.done = {}

    def bench(self, name, traffic, args):
        key = (traffic, tuple(args))
        if key not in self.done:
            self.done[key] = self.run(name, traffic, args)
        return self.done[key]

    def run(self, name, traffic, args):
        d = os.path.join(self.out, f"{name}-{traffic}")
        shutil.rmtree(d, ignore_errors=True)
        cmd = [self.colmin, "bench", "--seeds", str(self.seeds), "--traffic", traffic, "--quiet", "--replays", "none",
               "--out", d, *args]
        r = subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        if r.returncode != 0:
            sys.exit(f"realtime-tables: {' '.join(cmd)} failed:\n{r.stderr}")
        return tables(os.path.join(d, "summary.md"))[traffic]


def mean(cell):
    return cell.split(" ± ")[0]


def no_participants(runner, name, args, latency):
    """The embedded and random colmin rows without participants under `latency`."""
    t = runner.bench(name, "none", ["--method", "colmin", "--llm", "builtin:embedded,builtin:random",
                                    "--latency", latency, *args])
    suffix = "" if latency == "ideal" else f"@{latency}"
    e, r = t[f"colmin{suffix}"], t[f"colmin[random]{suffix}"]
    gap = t[f"colmin{suffix} vs random"]
    late = e["plans too late / refused"]
    return {
        "embedded": f"{mean(e['Total DS'])} / {e['collisions']} / {e['Total time loss, s']} s",
        "time": e["Total time loss, s"],
        "random time": r["Total time loss, s"],
        "gap": f"{gap['Δ DS']} / {'+' if not gap['Δ time loss per CAV, s'].startswith('-') else ''}{gap['Δ time loss per CAV, s']}",
        "late": f"{late} of {e['negotiations']}",
        "row": e,
    }


def participants(runner, name, args, latency):
    """The colmin and lmin rows with participants under `latency`."""
    t = runner.bench(name, "participants", ["--method", "colmin", "--method", "lmin", "--latency", latency, *args])
    suffix = "" if latency == "ideal" else f"@{latency}"
    return {m: t[f"{m}{suffix}"] for m in ("colmin", "lmin")}


def with_pending(row, time=False):
    s = f"{row['Total DS']} / {row['collisions']} ({row['collisions while pending']})"
    return s + (f" / {mean(row['Total time loss, s'])} s" if time else "")


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--out", default=os.path.join(ROOT, "results", "realtime"))
    ap.add_argument("--colmin", default=os.path.join(ROOT, "target", "release", "colmin"))
    a = ap.parse_args()
    if not os.access(a.colmin, os.X_OK):
        sys.exit(f"realtime-tables: no colmin binary at {a.colmin} (cargo build --release -p colmin)")
    runner = Runner(a.colmin, a.seeds, a.out)

    print("## The shorter protocol under modelled latency")
    for label, name, args, latency in [
        ("paper's protocol, ideal", "paper-ideal", PAPER, "ideal"),
        ("paper's protocol, modelled", "paper-modelled", PAPER, "modelled"),
        ("shorter, ideal", "realistic-ideal", REALISTIC, "ideal"),
        ("shorter, modelled, late reversals applied", "reversals-applied",
         [*REALISTIC, "--set", "negotiation.late_reversal=apply"], "modelled"),
        ("shorter, modelled (late reversals refused, the default)", "realistic", REALISTIC, "modelled"),
    ]:
        n = no_participants(runner, name, args, latency)
        p = participants(runner, name, args, latency)["colmin"]
        print(f"| {label} | {n['embedded']} | {n['gap']} | {with_pending(p)} | {n['late']} |")

    print("\n## How fast the model must be")
    for rate in ["60", "120", "240", "480", "960", "ideal"]:
        if rate == "ideal":
            name, args, latency, label = "realistic-ideal", REALISTIC, "ideal", "ideal"
        elif rate == "120":
            name, args, latency, label = "realistic", REALISTIC, "modelled", "120 (the profile)"
        else:
            name, args, latency = f"rate-{rate}", [*REALISTIC, "--set", f"latency.decode_tokens_per_s={rate}"], "modelled"
            label = rate
        n = no_participants(runner, name, args, latency)
        p = participants(runner, name, args, latency)
        both = ", ".join(f"{mean(p[m]['Total DS'])} / {p[m]['collisions']}" for m in ("colmin", "lmin"))
        print(f"| {label} | {n['embedded']} | {n['random time']} s | {n['gap']} | {n['late']} | {both} |")

    print("\n## Which plans take effect")
    for label, name, args in [
        ("`each_round` (the default)", "realistic", REALISTIC),
        ("`final`", "apply-final", [*REALISTIC, "--set", "negotiation.apply=final"]),
    ]:
        n = no_participants(runner, name, args, "modelled")
        p = participants(runner, name, args, "modelled")["colmin"]
        print(f"| {label} | {n['time']} s | {n['gap']} | {with_pending(p)} |")

    print("\n## The interim plan")
    for label, interim in [("`rule` (the default)", "rule"), ("`yield`", "yield"), ("`own`", "own")]:
        cells = []
        for traffic in ("none", "participants"):
            if interim == "rule":  # the realistic configuration's own runs
                rows = (no_participants if traffic == "none" else participants)(runner, "realistic", REALISTIC, "modelled")
                row = rows["row"] if traffic == "none" else rows["colmin"]
            else:
                args = ["--method", "colmin", "--latency", "modelled", *REALISTIC, "--set", f"negotiation.interim={interim}"]
                row = runner.bench(f"interim-{interim}", traffic, args)["colmin@modelled"]
            cell = with_pending(row, time=True)
            if row["CAVs timed out"] != "0":
                cell += f", {row['CAVs timed out']} CAVs timed out"
            cells.append(cell)
        print(f"| {label} | {cells[0]} | {cells[1]} |")


if __name__ == "__main__":
    main()
