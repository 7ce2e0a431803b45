"""The PettingZoo and Gymnasium environments: the libraries' own API checks, the spaces, the
rewards and ends, determinism, CAVs driven from outside, pictures and errors."""

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from pettingzoo.test import parallel_api_test

import colmin

SCENARIO = "ic_straight_left_01"


@pytest.mark.parametrize("action_type", ["intent", "control"])
def test_pettingzoo_parallel_api_test_passes(action_type):
    env = colmin.parallel_env(SCENARIO, traffic="participants", action_type=action_type)
    parallel_api_test(env, num_cycles=200)


@pytest.mark.parametrize("action_type", ["intent", "control"])
def test_gymnasium_check_env_passes(action_type):
    env = colmin.gym_env(SCENARIO, agent="cav1", action_type=action_type)
    check_env(env, skip_render_check=True)


def test_gymnasium_check_env_passes_with_rendering():
    env = colmin.gym_env(SCENARIO, agent="cav1", render_mode="rgb_array")
    check_env(env)


def test_spaces_and_observations_are_the_documented_fixed_size_arrays():
    env = colmin.parallel_env(SCENARIO, traffic="participants", max_objects=8)
    obs, infos = env.reset(seed=3)
    assert env.possible_agents == ["cav1", "cav2"]
    assert set(obs) == {"cav1", "cav2"} and set(infos) == {"cav1", "cav2"}
    for a, o in obs.items():
        assert o["ego"].shape == (colmin.EGO_SIZE,) and o["ego"].dtype == np.float32
        assert o["objects"].shape == (8, colmin.OBJECT_SIZE) and o["objects"].dtype == np.float32
        assert o in env.observation_space(a)
        ego = dict(zip(colmin.EGO_FIELDS, o["ego"]))
        assert abs(ego["cos_heading"] ** 2 + ego["sin_heading"] ** 2 - 1) < 1e-5
        assert ego["route_progress"] == pytest.approx(0.0, abs=0.02)
        assert ego["time_left_s"] > 0
        present = o["objects"][:, 0]
        # Rows are filled nearest first, then zeros.
        n = int(present.sum())
        assert np.all(present[:n] == 1) and np.all(o["objects"][n:] == 0)
        dist = np.hypot(o["objects"][:n, 1], o["objects"][:n, 2])
        assert np.all(np.diff(dist) >= -1e-4)
        # Each present row has exactly one kind.
        assert np.all(o["objects"][:n, 8:].sum(axis=1) == 1)
    # The other CAV is driven from outside too: each sees it as a vehicle, not a CAV partner.
    o1 = obs["cav1"]["objects"]
    assert o1[:, 8].sum() == 0


def _run_random(env, seed, steps=10_000):
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    totals = {a: 0.0 for a in env.agents}
    ends = {}
    trace = []
    for _ in range(steps):
        if not env.agents:
            break
        actions = {}
        for a in env.agents:
            space = env.action_space(a)
            actions[a] = int(rng.integers(0, 4)) if space.shape == () else rng.uniform(-1, 1, 2).astype(np.float32)
        obs, rew, term, trunc, infos = env.step(actions)
        trace.append((sorted(rew.items()), {a: o["ego"].copy() for a, o in obs.items()}))
        for a in rew:
            totals[a] += rew[a]
            if term[a] or trunc[a]:
                ends[a] = (term[a], trunc[a], infos[a])
    return totals, ends, trace


def test_rewards_add_up_to_progress_minus_collisions_plus_completion():
    env = colmin.parallel_env(SCENARIO, traffic="participants")
    totals, ends, _ = _run_random(env, seed=1)
    result = env.result
    assert result is not None and set(ends) == {"cav1", "cav2"}
    for cav in result["cavs"]:
        name = cav["name"]
        collisions = sum(1 for i in cav["infractions"] if i["kind"] == "collision")
        expected = cav["route_completion"] / 100 - collisions + (1.0 if cav["status"] == "completed" else 0.0)
        assert totals[name] == pytest.approx(expected, abs=1e-9)


def test_ends_follow_the_leaderboard_statuses_and_carry_the_figures():
    for seed, action in [(0, 3), (2, 0)]:
        env = colmin.parallel_env(SCENARIO)
        env.reset(seed=seed)
        ends = {}
        while env.agents:
            _, _, term, trunc, infos = env.step({a: action for a in env.agents})
            for a in term:
                if term[a] or trunc[a]:
                    ends[a] = (term[a], trunc[a], infos[a])
        result = env.result
        for cav in result["cavs"]:
            term, trunc, info = ends[cav["name"]]
            assert term == (cav["status"] in ("completed", "blocked", "off_route"))
            assert trunc == (cav["status"] == "timeout")
            assert info["status"] == cav["status"]
            for k in ("ds", "rc", "is", "success", "collisions", "negotiations"):
                assert info[k] == result[k]
        if action == 0:
            # Everyone held at STOP does not complete its route (it still creeps: the
            # controller's anti-deadlock push; RC 35 on this route, seed 2).
            assert all(c["status"] != "completed" for c in result["cavs"])
        else:
            assert result["rc"] > 50


def test_the_same_seed_gives_the_same_episode_and_another_seed_another():
    a = _run_random(colmin.parallel_env(SCENARIO, traffic="participants", action_type="control"), seed=5)
    b = _run_random(colmin.parallel_env(SCENARIO, traffic="participants", action_type="control"), seed=5)
    c = _run_random(colmin.parallel_env(SCENARIO, traffic="participants", action_type="control"), seed=6)
    assert a[0] == b[0]
    assert len(a[2]) == len(b[2])
    for (ra, oa), (rb, ob) in zip(a[2], b[2]):
        assert ra == rb
        assert all(np.array_equal(oa[k], ob[k]) for k in oa)
    assert a[0] != c[0]


def test_a_cav_driven_from_outside_is_in_no_negotiation():
    # With the rule coordinator alone the crossing CAVs negotiate; with cav2 driven from
    # outside, nobody has a partner: no negotiation at all.
    alone = colmin.Episode(SCENARIO, coordinator="rule", seed=0).run()
    assert alone["negotiations"] > 0
    ep = colmin.Episode(SCENARIO, coordinator="rule", seed=0, agents=["cav2"])
    ep.reset()
    while not ep.done:
        ep.step([2])
    assert ep.result["negotiations"] == 0


def test_control_actions_drive_the_cav():
    ep = colmin.Episode(SCENARIO, agents=["cav1"], action_type="control")
    ego, _ = ep.reset()
    v0 = ego[0][4]
    for _ in range(10):
        ego, *_ = ep.step([[1.0, 0.0]])
    assert ego[0][4] > v0 + 5  # full throttle for 2 s
    for _ in range(15):
        ego, *_ = ep.step([[-1.0, 0.0]])
    assert ego[0][4] < 0.5  # full brake


def test_render_returns_the_replay_picture_as_rgb():
    env = colmin.parallel_env(SCENARIO, render_mode="rgb_array", render_width=320)
    env.reset(seed=0)
    first = env.render()
    assert first.dtype == np.uint8 and first.ndim == 3 and first.shape[2] == 3 and first.shape[1] == 320
    for _ in range(20):
        env.step({a: 3 for a in env.agents})
    later = env.render()
    assert later.shape == first.shape
    assert not np.array_equal(first, later)  # the vehicles moved
    assert len(np.unique(later.reshape(-1, 3), axis=0)) > 8  # a picture, not a blank
    assert colmin.parallel_env(SCENARIO).render() is None  # no render_mode: a warning, nothing drawn


def test_bad_arguments_raise_clear_python_errors():
    with pytest.raises(ValueError, match="no_such_route"):
        colmin.parallel_env("no_such_route")
    with pytest.raises(ValueError, match="traffic"):
        colmin.parallel_env(SCENARIO, traffic="rush_hour")
    with pytest.raises(ValueError, match="unknown method"):
        colmin.parallel_env(SCENARIO, coordinator="telepathy")
    with pytest.raises(ValueError, match="action_type"):
        colmin.parallel_env(SCENARIO, action_type="teleport")
    with pytest.raises(ValueError, match="cav9"):
        colmin.parallel_env(SCENARIO, agents=["cav9"])
    with pytest.raises(ValueError, match="models"):
        colmin.parallel_env(SCENARIO, models="builtin:oracle")
    with pytest.raises(ValueError, match="config"):
        colmin.parallel_env(SCENARIO, config="[sim]\ndt = -1\n")


def test_bad_actions_raise_clear_python_errors():
    env = colmin.parallel_env(SCENARIO)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="not an intent"):
        env.step({"cav1": 7, "cav2": 0})
    with pytest.raises(ValueError, match="not an intent"):
        env.step({"cav1": "FASTER", "cav2": 0})
    with pytest.raises(ValueError, match="no action"):
        env.step({"cav1": 1})
    with pytest.raises(ValueError, match="unknown agents"):
        env.step({"cav1": 1, "cav2": 1, "cav7": 1})
    ctl = colmin.parallel_env(SCENARIO, action_type="control")
    ctl.reset(seed=0)
    with pytest.raises(ValueError, match="accel, steer"):
        ctl.step({"cav1": [1.0], "cav2": [0.0, 0.0]})
    with pytest.raises(ValueError, match="not finite"):
        ctl.step({"cav1": [float("nan"), 0.0], "cav2": [0.0, 0.0]})
    # The environment is still usable after refused actions.
    obs, rew, *_ = env.step({"cav1": 2, "cav2": 2})
    assert set(rew) == {"cav1", "cav2"}
    ep = colmin.Episode(SCENARIO, agents="all")
    ep.run()
    with pytest.raises(ValueError, match="ended"):
        ep.step([1, 1])


def test_scenarios_lists_the_suite():
    names = colmin.scenarios()
    assert len(names) == 46 and SCENARIO in names
