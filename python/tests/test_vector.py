"""The native vector environment: many worlds in one call give, world by world, what the same
episodes give one at a time; finished worlds start their next episode at once."""

import numpy as np
import pytest

import colmin

SCENARIO = "ic_straight_left_01"


def test_vector_worlds_equal_the_same_episodes_one_at_a_time():
    n = 3
    vec = colmin.vector_env(SCENARIO, n, traffic="participants", seed=10, threads=2)
    obs, _ = vec.reset()
    singles = [colmin.Episode(SCENARIO, traffic="participants", seed=10 + e, agents="all") for e in range(n)]
    first = [s.reset() for s in singles]
    for e in range(n):
        assert np.array_equal(obs["ego"][e], first[e][0])
        assert np.array_equal(obs["objects"][e], first[e][1])
    rng = np.random.default_rng(0)
    for _ in range(60):
        actions = rng.integers(0, 4, size=(n, 2))
        obs, rew, term, trunc, infos = vec.step(actions)
        assert obs["ego"].shape == (n, 2, colmin.EGO_SIZE)
        assert obs["objects"].shape == (n, 2, 16, colmin.OBJECT_SIZE)
        assert rew.shape == (n, 2) and rew.dtype == np.float32
        for e in range(n):
            ego, objects, r, te, tr = singles[e].step(list(actions[e]))
            assert np.array_equal(obs["ego"][e], ego)
            assert np.array_equal(obs["objects"][e], objects)
            assert np.allclose(rew[e], r.astype(np.float32))
            assert np.array_equal(term[e], te) and np.array_equal(trunc[e], tr)
        assert infos["finished"] == []


def test_finished_worlds_report_their_result_and_start_again():
    vec = colmin.vector_env(SCENARIO, 2, seed=0, threads=2)
    vec.reset()
    finished = []
    for _ in range(400):
        _, _, term, trunc, infos = vec.step(np.full((2, 2), 3))
        finished += infos["finished"]
        if len(finished) >= 2:
            break
    assert {e for e, _ in finished} == {0, 1}
    for e, result in finished:
        assert result["seed"] == e  # the first episodes' seeds
        assert 0 <= result["ds"] <= 100
    # A restarted world drives again.
    assert vec.alive.any()


def test_vector_actions_are_checked():
    vec = colmin.vector_env(SCENARIO, 2, threads=1)
    vec.reset()
    with pytest.raises(ValueError, match="shape"):
        vec.step(np.zeros((3, 2), dtype=np.int64))
    with pytest.raises(ValueError, match="not an intent"):
        vec.step(np.full((2, 2), 9))
    with pytest.raises(ValueError, match="integer"):
        vec.step(np.zeros((2, 2), dtype=np.float32))
    ctl = colmin.vector_env(SCENARIO, 2, threads=1, action_type="control")
    ctl.reset()
    with pytest.raises(ValueError, match="not finite"):
        ctl.step(np.full((2, 2, 2), np.inf))
    obs, *_ = ctl.step(np.zeros((2, 2, 2)))
    assert obs["ego"].shape == (2, 2, colmin.EGO_SIZE)
