"""The PettingZoo loop of docs/python.md runs as written."""

import contextlib
import io
import re

from conftest import ROOT


def test_the_random_policy_loop_in_the_docs_runs():
    text = (ROOT / "docs" / "python.md").read_text()
    m = re.search(r"<!-- tested: the random-policy loop -->\s*```python\n(.*?)```", text, re.S)
    assert m, "docs/python.md has no tested snippet"
    code = m.group(1)
    assert len(code.strip().splitlines()) <= 10
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        exec(compile(code, "docs/python.md", "exec"), {})
    printed = out.getvalue()
    assert "DS" in printed and re.search(r"cav1", printed)


def test_the_negotiation_in_the_docs_runs(monkeypatch):
    text = (ROOT / "docs" / "python.md").read_text()
    m = re.search(r"<!-- tested: the negotiation in-process -->\s*```python\n(.*?)```", text, re.S)
    assert m, "docs/python.md has no tested negotiation snippet"
    monkeypatch.chdir(ROOT)  # the snippet opens examples/python/crossing.json from the root
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        exec(compile(m.group(1), "docs/python.md", "exec"), {})
    printed = out.getvalue()
    assert "cav1" in printed and "negotiation(s)" in printed
