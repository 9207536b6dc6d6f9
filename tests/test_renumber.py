"""An edit of numbers only is renumbered from the running parse (core.renumber), and the result is exactly
what parsing the edited text gives: the same tree, every node at the same line and column; an edit it cannot
be sure of is parsed, so errors stay the parser's."""

from __future__ import annotations

import random
import re

import pytest

from core import ast as A
from core import parse as P
from core import renumber as R
from core.errors import SpecError
from core.parse import parse
from core.vocabulary import POINT_ROBOT
from sim2d.robot.scenario import load_scenario

LAB = load_scenario("static/scenarios/lab.toml").vocabulary
POINT = (
    "let r = 0.5 * 2\n"
    "let c = -3 + x\n"
    "G(alarm -> F[0,7](dist(3,4) < 1 & -x > -2.5))\n"
    "& G[-0,inf](r + c > -10) & ((x < 1) U[2,9.5](y > 1e1))\n"
    "& F[1.25,30](--x < 4 | y ^ 2 > 0.5)"
)
CASES = [(open("static/specs/collect.stl").read(), LAB), (open("static/specs/collect_dep2.stl").read(), LAB),
         (POINT, POINT_ROBOT)]
_NUM = re.compile(r"(?<![A-Za-z0-9_.])(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)(?:[eE][+-]?[0-9]+)?")


def _fresh(text, vocab):
    P._CHUNKS.clear()
    P._parse_cached.cache_clear()
    return parse(text, vocab, source="<modification>")


def _layout(node) -> list:
    """Every node of the tree with its position (equality leaves positions out)."""
    return [(type(n).__name__, getattr(n, "pos", None), getattr(getattr(n, "bound", None), "pos", None))
            for n in A.walk(node)]


def _same_length(tok: str, rng: random.Random) -> str:
    return "".join(rng.choice("0123456789") if c.isdigit() else c for c in tok)


def _outcome(text, vocab, base=None):
    try:
        s = parse(text, vocab, source="<modification>", base=base) if base else _fresh(text, vocab)
    except SpecError as e:
        return ("error", str(e), e.line, e.column)
    return ("ok", s, _layout(s))


@pytest.mark.parametrize("case", range(len(CASES)))
def test_a_numbers_only_edit_equals_the_parse_of_its_text(case, monkeypatch):
    text, vocab = CASES[case]
    rng = random.Random(case)
    toks = [m for m in _NUM.finditer(text) if "#" not in text[text.rfind("\n", 0, m.start()) + 1:m.start()]]
    built: list[bool] = []

    def spy(*a):
        out = R.renumber(*a)
        built.append(out is not None)
        return out

    monkeypatch.setattr(P, "renumber", spy)
    renumbered = 0
    for trial in range(60):
        new = text
        for m in rng.sample(toks, k=min(len(toks), 1 + trial % 3)):
            new = new[:m.start()] + _same_length(m.group(), rng) + new[m.end():]
        if trial % 2:
            new += f"\n# edit {trial}"  # a comment added at the end, as an editor's note
        if new == text:
            continue
        want = _outcome(new, vocab)
        _fresh(text, vocab)  # the running spec, parsed (its operands are the ones an edit is built from)
        built.clear()
        got = _outcome(new, vocab, base=text)
        renumbered += any(built)
        if want[0] == "ok":
            assert got[0] == "ok" and got[1] == want[1] and got[2] == want[2], new
        else:
            assert got == want, new
    assert renumbered > 10  # most of these edits were built without parsing


def test_an_edit_beyond_numbers_is_parsed(monkeypatch):
    """Another length, not only numbers, a bound the parser refuses, an edit of two operands: parsed, the
    same outcome as without the running spec."""
    text, vocab = CASES[0]
    built: list[bool] = []

    def spy(*a):
        out = R.renumber(*a)
        built.append(out is not None)
        return out

    monkeypatch.setattr(P, "renumber", spy)
    edits = [(text.replace("F[0,30]", "F[0,300]"), False), (text.replace("d_obj < 1 ->", "d_obj < 2 -> "), False),
             (text.replace("F[0,30]", "F[40,30]"), False),
             (text.replace("F[0,30]", "F[0,31]").replace("F[0,15]", "F[0,16]"), True),  # each operand alone
             (text.replace("F[0,30](d_obj < 1))", "F[0,30](d_obj < 1)) & G[0,5](x > 0)"), False)]
    for new, renumbered in edits:
        want = _outcome(new, vocab)
        _fresh(text, vocab)
        built.clear()
        got = _outcome(new, vocab, base=text)
        assert got[0] == want[0] and (got[1:] == want[1:] if want[0] == "error" else got[1] == want[1]), new
        assert any(built) == renumbered, new
