#!/usr/bin/env python3
"""Environment steps per second from Python: colmin's PettingZoo environment (one world), its
native vector form (many worlds stepped on Rust threads in one call), and highway-env's
`intersection-v0` in the same run, all under a uniformly random policy.

    # colmin (release build) in one virtual environment, highway-env in another:
    python3 -m venv /tmp/hw && /tmp/hw/bin/pip install highway-env
    COLMIN_PY_RELEASE=1 COLMIN_PY_VENV=/tmp/cv scripts/test-python.sh   # or maturin develop --release
    /tmp/cv/bin/python scripts/env-bench.py --highway-python /tmp/hw/bin/python

An env step is one call of `step`: for colmin every CAV acts and 0.2 s of simulated time pass
(four 20 Hz world frames, the whole driving stack of every CAV, the coordinator); for
intersection-v0 (its defaults) 1 s passes at 15 Hz. Both figures are printed, with simulated
seconds per wall second beside. Not run in CI.
"""

import argparse
import json
import subprocess
import sys
import time


def bench_highway(seconds):
    import gymnasium
    import highway_env  # noqa: F401  (registers the environments)

    env = gymnasium.make("intersection-v0")
    env.reset(seed=0)
    steps, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        _, _, term, trunc, _ = env.step(env.action_space.sample())
        steps += 1
        if term or trunc:
            env.reset()
    wall = time.perf_counter() - t0
    cfg = env.unwrapped.config
    return {"env": "highway-env intersection-v0", "steps_per_s": steps / wall, "sim_s_per_step": 1.0 / cfg["policy_frequency"]}


def bench_colmin(scenario, traffic, seconds):
    import colmin

    env = colmin.parallel_env(scenario, traffic=traffic, coordinator="rule")
    env.reset(seed=0)
    spaces = {a: env.action_space(a) for a in env.possible_agents}
    steps, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        if not env.agents:
            env.reset()
        env.step({a: spaces[a].sample() for a in env.agents})
        steps += 1
    wall = time.perf_counter() - t0
    return {"env": f"colmin parallel_env {scenario} ({traffic})", "steps_per_s": steps / wall, "sim_s_per_step": 0.2}


def bench_colmin_vector(scenario, traffic, seconds, num_envs, threads):
    import numpy as np

    import colmin

    vec = colmin.vector_env(scenario, num_envs, traffic=traffic, coordinator="rule", threads=threads)
    vec.reset(seed=0)
    rng = np.random.default_rng(0)
    n_agents = len(vec.agents)
    calls, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        vec.step(rng.integers(0, 4, size=(num_envs, n_agents)))
        calls += 1
    wall = time.perf_counter() - t0
    return {
        "env": f"colmin vector_env {scenario} ({traffic}), {num_envs} worlds, {vec.threads} threads",
        "steps_per_s": calls * num_envs / wall,
        "sim_s_per_step": 0.2,
    }


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=10.0, help="wall seconds per measurement")
    ap.add_argument("--scenario", default="ic_straight_left_01")
    ap.add_argument("--traffic", default="participants")
    ap.add_argument("--num-envs", type=int, default=64)
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--highway-python", help="the Python with highway-env installed (default: this one)")
    ap.add_argument("--only-highway", action="store_true", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.only_highway:
        print(json.dumps(bench_highway(a.seconds)))
        return
    hw_cmd = [a.highway_python or sys.executable, __file__, "--only-highway", "--seconds", str(a.seconds)]
    hw = json.loads(subprocess.run(hw_cmd, check=True, capture_output=True, text=True).stdout.strip().splitlines()[-1])
    rows = [
        hw,
        bench_colmin(a.scenario, a.traffic, a.seconds),
        bench_colmin_vector(a.scenario, a.traffic, a.seconds, a.num_envs, a.threads),
    ]
    base = hw["steps_per_s"]
    print(f"{'environment':<70} {'steps/s':>10} {'x highway':>10} {'sim s/s':>9}")
    for r in rows:
        print(f"{r['env']:<70} {r['steps_per_s']:>10.1f} {r['steps_per_s'] / base:>10.1f} {r['steps_per_s'] * r['sim_s_per_step']:>9.1f}")


if __name__ == "__main__":
    main()
