#!/usr/bin/env python3
"""Env steps per second from Python: colmin's PettingZoo environment (one world), its
Gymnasium wrapper, its native vector form (many worlds per call on Rust threads), and
highway-env's ``intersection-v0`` (if installed), measured in the same run on the same machine
with random actions. Prints a Markdown table and, with --json, writes the figures.

    scripts/env-bench.sh                 # a fresh venv, a release build, highway-env, this script
    python scripts/env-bench.py --seconds 10 --num-envs 16

An env step is one call of ``step``: colmin's is 0.2 s of simulated time (4 world frames at
20 Hz); highway-env's intersection-v0 is 1 s (its policy frequency 1 Hz, 15 simulation frames),
so the table gives simulated seconds per wall second as well.
"""

import argparse
import json
import os
import platform
import time

import numpy as np


def timed(label, make, step_once, seconds, steps_per_call, sim_s_per_step):
    """Steps ``step_once`` for about ``seconds`` of wall time after one warm-up call."""
    env = make()
    step_once(env)
    calls = 0
    t0 = time.perf_counter()
    while True:
        step_once(env)
        calls += 1
        elapsed = time.perf_counter() - t0
        if elapsed >= seconds:
            break
    steps = calls * steps_per_call
    row = {
        "env": label,
        "steps": steps,
        "wall_s": elapsed,
        "steps_per_s": steps / elapsed,
        "sim_s_per_wall_s": steps * sim_s_per_step / elapsed,
    }
    if hasattr(env, "threads"):
        row["threads"] = env.threads
    return row


def colmin_rows(args, rng):
    import colmin

    rows = []

    def make_parallel():
        env = colmin.parallel_env(args.scenario, traffic=args.traffic, seed=0)
        env.reset(seed=0)
        return env

    def step_parallel(env):
        if not env.agents:
            env.reset()
        env.step({a: int(rng.integers(0, 4)) for a in env.agents})

    rows.append(timed("colmin parallel_env (PettingZoo, all CAVs)", make_parallel, step_parallel, args.seconds, 1, 0.2))

    def make_gym():
        env = colmin.gym_env(args.scenario, traffic=args.traffic, seed=0)
        env.reset(seed=0)
        return env

    def step_gym(env):
        _, _, term, trunc, _ = env.step(int(rng.integers(0, 4)))
        if term or trunc:
            env.reset()

    rows.append(timed("colmin gym_env (one CAV, the rest `rule`)", make_gym, step_gym, args.seconds, 1, 0.2))

    for n in args.num_envs:
        def make_vec(n=n):
            env = colmin.vector_env(args.scenario, n, traffic=args.traffic, seed=0)
            env.reset()
            return env

        def step_vec(env):
            shape = (env.num_envs, len(env.agents))
            env.step(rng.integers(0, 4, size=shape))

        row = timed("colmin vector_env", make_vec, step_vec, args.seconds, n, 0.2)
        row["env"] = "colmin vector_env, %d worlds (%d threads)" % (n, row.pop("threads"))
        rows.append(row)
    return rows


def highway_row(args, rng):
    try:
        import gymnasium
        import highway_env  # noqa: F401  (registers the environments)
    except ImportError:
        return None
    gymnasium.register_envs(highway_env)

    def make():
        env = gymnasium.make("intersection-v0")
        env.reset(seed=0)
        return env

    def step(env):
        _, _, term, trunc, _ = env.step(env.action_space.sample())
        if term or trunc:
            env.reset()

    return timed("highway-env intersection-v0", make, step, args.seconds, 1, 1.0)


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenario", default="ic_straight_left_01")
    p.add_argument("--traffic", default="participants", choices=["none", "participants"])
    p.add_argument("--seconds", type=float, default=10.0, help="wall seconds per environment")
    p.add_argument("--num-envs", type=int, nargs="+", default=[16])
    p.add_argument("--json", help="write the figures to this file")
    args = p.parse_args()
    rng = np.random.default_rng(0)
    rows = []
    hw = highway_row(args, rng)
    rows += colmin_rows(args, rng)
    if hw is not None:
        rows.append(hw)
    print("machine: %s, %d cores, Python %s" % (platform.machine(), os.cpu_count() or 0, platform.python_version()))
    print("colmin: %s, traffic %s; random actions; %.0f s per environment" % (args.scenario, args.traffic, args.seconds))
    print()
    print("| environment | env steps/s | simulated s per wall s | x highway-env (steps/s) |")
    print("|---|---:|---:|---:|")
    for r in rows:
        ratio = "%.0f" % (r["steps_per_s"] / hw["steps_per_s"]) if hw else "-"
        print("| %s | %.0f | %.0f | %s |" % (r["env"], r["steps_per_s"], r["sim_s_per_wall_s"], ratio))
    if hw is None:
        print("\n(highway-env is not installed: pip install highway-env)")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"rows": rows, "args": vars(args)}, f, indent=2)


if __name__ == "__main__":
    main()
