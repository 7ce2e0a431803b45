"""Shared parts of the benchmark scripts: the 95 % t-interval the summaries use, the
episodes of a results directory, and a reference negotiator's gap to the embedded model under
each latency mode."""
import json
import math
import os
import statistics
import sys
from collections import defaultdict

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


# The fields of a results line that the scripts read.
REQUIRED = ("scenario", "traffic", "method", "seed", "ds", "cavs")


def episodes(out, prog):
    """Each episode of `out`/results.jsonl that has CAVs, as (line, latency mode, model, time
    loss per CAV): the mode `ideal` and the model `builtin:embedded` where the line leaves them
    out. Exits with `prog`'s name on a file that cannot be read, and with the file and line
    number on a line that is not a results line (torn, or lacking a field of REQUIRED)."""
    path = os.path.join(out, "results.jsonl")
    try:
        lines = open(path, encoding="utf-8")
    except OSError as e:
        sys.exit(f"{prog}: {e}")
    with lines:
        for n, line in enumerate(lines, 1):
            try:
                r = json.loads(line)
                missing = [k for k in REQUIRED if k not in r] if isinstance(r, dict) else ["an object"]
                losses = [c["time_loss_s"] for c in r["cavs"]] if not missing else []
            except (ValueError, TypeError, KeyError) as e:
                sys.exit(f"{prog}: {path}:{n}: not a results line ({e!r})")
            if missing:
                sys.exit(f"{prog}: {path}:{n}: not a results line (no {', '.join(missing)})")
            if not losses:
                continue
            yield r, r.get("latency") or "ideal", r.get("model") or "builtin:embedded", statistics.mean(losses)


GAP_FIGURES = ("time loss per CAV, s", "DS")
GAP_COLUMNS = ("ideal", "modelled", "modelled - ideal")


def latency_gaps(eps, method, model, ideal_eps=None, seeds=None):
    """`model` minus the embedded model under `method`, per route, from the episodes `eps` (as
    `episodes` gives them) of a `colmin bench` run with `--llm builtin:embedded,MODEL --latency
    ideal,modelled` (the ideal lines from `ideal_eps` instead, when given; only seeds below
    `seeds`, when given): traffic -> (figure, column) -> one value per route, where each
    route's value is the mean over its seeds of the per-seed difference in that figure
    (GAP_FIGURES), under ideal and modelled latency and their difference (GAP_COLUMNS). Routes
    that lack either model under either mode are left out."""
    # (route, traffic) -> (model, latency, seed) -> (time loss per CAV, DS)
    runs = defaultdict(dict)
    sources = [(eps, ("modelled",) if ideal_eps is not None else ("ideal", "modelled"))]
    if ideal_eps is not None:
        sources.append((ideal_eps, ("ideal",)))
    for lines, wanted in sources:
        for r, latency, m, loss in lines:
            if seeds is not None and r["seed"] >= seeds:
                continue
            if r["method"] == method and latency in wanted and m in ("builtin:embedded", model):
                runs[(r["scenario"], r["traffic"])][(m, latency, r["seed"])] = (loss, r["ds"])
    by_traffic = defaultdict(lambda: defaultdict(list))
    for (route, traffic), d in runs.items():
        route_seeds = sorted({k[2] for k in d})

        def gap(latency, i):
            pairs = [(d.get((model, latency, s)), d.get(("builtin:embedded", latency, s))) for s in route_seeds]
            pairs = [(m[i], e[i]) for m, e in pairs if m and e]
            return statistics.mean(m - e for m, e in pairs) if pairs else None

        for i, what in enumerate(GAP_FIGURES):
            ideal, modelled = gap("ideal", i), gap("modelled", i)
            if ideal is None or modelled is None:
                continue
            by_traffic[traffic][(what, "ideal")].append(ideal)
            by_traffic[traffic][(what, "modelled")].append(modelled)
            by_traffic[traffic][(what, "modelled - ideal")].append(modelled - ideal)
    return by_traffic
