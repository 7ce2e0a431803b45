"""Shared parts of the benchmark scripts: the 95 % t-interval the summaries use, and the
episodes of a results directory."""
import json
import math
import os
import statistics
import sys

Z975 = 1.959963984540054


def t975(df):
    """The 0.975 quantile of Student's t with df degrees of freedom (Cornish-Fisher expansion;
    within 0.003 of the exact value at df = 5, 0.0001 from df = 10 on)."""
    z = Z975
    return (
        z
        + (z**3 + z) / (4 * df)
        + (5 * z**5 + 16 * z**3 + 3 * z) / (96 * df**2)
        + (3 * z**7 + 19 * z**5 + 17 * z**3 - 15 * z) / (384 * df**3)
    )


def interval(xs):
    if len(xs) < 2:
        return (xs[0] if xs else float("nan")), float("nan")
    return statistics.mean(xs), t975(len(xs) - 1) * statistics.stdev(xs) / math.sqrt(len(xs))


def episodes(out, prog):
    """Each episode of `out`/results.jsonl that has CAVs, as (line, latency mode, model, time
    loss per CAV): the mode `ideal` and the model `builtin:embedded` where the line leaves them
    out. Exits with `prog`'s name on a file that cannot be read."""
    try:
        lines = open(os.path.join(out, "results.jsonl"), encoding="utf-8")
    except OSError as e:
        sys.exit(f"{prog}: {e}")
    with lines:
        for line in lines:
            r = json.loads(line)
            if not r["cavs"]:
                continue
            loss = statistics.mean(c["time_loss_s"] for c in r["cavs"])
            yield r, r.get("latency") or "ideal", r.get("model") or "builtin:embedded", loss
