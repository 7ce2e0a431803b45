"""The same episode with the same coordinator gives the same results through Python as through
`colmin run`: DS, RC, IS, success, collisions, negotiations, and every other figure of the
results line (the CLI adds only the time lost against free flow), and the same transcripts."""

import json
import subprocess

import pytest

import colmin

EPISODES = [
    ("ic_straight_left_01", "none", "rule", 0),
    ("ic_chaos_01", "participants", "colmin", 1),
    ("lm_highway_merge_02", "participants", "rule", 2),
]


def _cli(colmin_cli, tmp_path, scenario, traffic, method, seed):
    out = tmp_path / f"{scenario}-{seed}"
    subprocess.run(
        [colmin_cli, "run", scenario, "--traffic", traffic, "--method", method, "--seed", str(seed), "--no-map", "--out", str(out)],
        check=True,
        capture_output=True,
        timeout=600,
    )
    line = json.loads((out / "results.jsonl").read_text().splitlines()[0])
    transcripts = json.loads((out / "transcripts.jsonl").read_text().splitlines()[0])
    return line, transcripts


@pytest.mark.parametrize("scenario,traffic,method,seed", EPISODES)
def test_python_gives_the_cli_figures(colmin_cli, tmp_path, scenario, traffic, method, seed):
    line, transcripts = _cli(colmin_cli, tmp_path, scenario, traffic, method, seed)
    ep = colmin.Episode(scenario, traffic=traffic, coordinator=method, seed=seed)
    result = ep.run()
    for k in ("ds", "rc", "is", "success", "collisions", "negotiations"):
        assert result[k] == line[k], k
    line.pop("config")
    for cav in line["cavs"]:
        cav.pop("time_loss_s", None)
    assert result == line
    assert ep.negotiations == transcripts["negotiations"]
