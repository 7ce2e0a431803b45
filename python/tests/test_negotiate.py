"""`colmin.negotiate`: the request and the answer of `colmin serve`, in this process. The same
group gives the same answer in-process as from `colmin serve` over HTTP (through the stdlib
client of the docs); a bad request raises `colmin.RequestError` naming the field, as the
service's 400 does; the keyword arguments replace the request's keys."""

import copy
import importlib.util
import json
import subprocess

import pytest

import colmin
from conftest import ROOT

CROSSING = json.loads((ROOT / "examples" / "python" / "crossing.json").read_text())


def _client_module():
    spec = importlib.util.spec_from_file_location("colmin_client", ROOT / "examples" / "python" / "colmin_client.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def served(colmin_cli):
    """`colmin serve` on a free loopback port, with the embedded model, and a client for it."""
    proc = subprocess.Popen(
        [colmin_cli, "serve", "--addr", "127.0.0.1:0", "--workers", "2", "--llm", "builtin:embedded"],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        url = proc.stdout.readline().strip()
        assert url.startswith("http://"), "colmin serve printed %r" % url
        yield _client_module().Client(url, timeout=60)
    finally:
        proc.kill()
        proc.wait(timeout=30)


def test_in_process_and_served_answers_are_the_same(served):
    for method in ("colmin", "rule", "lmin"):
        request = dict(CROSSING, method=method)
        local = colmin.negotiate(request)
        remote = served.negotiate(request)
        assert local == remote, method
        assert local["method"] == method
        assert set(local["plan"]) == {m["name"] for m in CROSSING["members"]}
    # colmin negotiates the crossing: a group, a transcript, every member's intent.
    answer = colmin.negotiate(CROSSING)
    assert answer["conflicts"] and answer["negotiations"]
    assert all(v in colmin.INTENTS for v in answer["plan"].values())


def test_json_text_and_dict_are_the_same_request():
    assert colmin.negotiate(json.dumps(CROSSING)) == colmin.negotiate(CROSSING)


def test_keyword_arguments_replace_the_request_keys():
    request = copy.deepcopy(CROSSING)
    by_keyword = colmin.negotiate(request, method="rule", seed=3)
    assert request == CROSSING, "the caller's dict is left as it was"
    assert by_keyword == colmin.negotiate(dict(CROSSING, method="rule", seed=3))
    assert by_keyword["method"] == "rule" and by_keyword["seed"] == 3
    random = colmin.negotiate(CROSSING, models="builtin:random")
    embedded = colmin.negotiate(CROSSING)

    def analyses(answer):
        rounds = answer["negotiations"][0]["transcript"]["rounds"]
        return {c["analysis"] for r in rounds for c in r["candidates"]}

    # The random reference model scores every plan "a random score"; the embedded model never does.
    assert analyses(random) == {"a random score"}, "the random reference model answered"
    assert "a random score" not in analyses(embedded)


def test_a_bad_request_names_its_field():
    with pytest.raises(colmin.RequestError) as e:
        colmin.negotiate({"members": 3})
    assert e.value.field == "members"
    assert isinstance(e.value, ValueError)
    bad = copy.deepcopy(CROSSING)
    bad["members"][1]["speed"] = -4
    with pytest.raises(colmin.RequestError) as e:
        colmin.negotiate(bad)
    assert e.value.field == "members[1].speed"
    with pytest.raises(colmin.RequestError) as e:
        colmin.negotiate(CROSSING, method="telepathy")
    assert e.value.field == "method"
    with pytest.raises(colmin.RequestError) as e:
        colmin.negotiate(CROSSING, models="local:/tmp/model.gguf")
    assert e.value.field == "models", "a client cannot name files, in-process as over HTTP"
    with pytest.raises(colmin.RequestError) as e:
        colmin.negotiate(dict(CROSSING, time=float("nan")))
    assert e.value.field == "body"
    with pytest.raises(colmin.RequestError) as e:
        colmin.negotiate("{not json")
    assert e.value.field == "body"
    with pytest.raises(TypeError):
        colmin.negotiate(42)


def test_a_bad_configuration_is_a_value_error():
    with pytest.raises(ValueError, match="config"):
        colmin.negotiate(CROSSING, config="[negotiation]\nrounds = -1\n")
