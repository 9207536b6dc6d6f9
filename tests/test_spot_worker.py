"""core._spot_worker: the helper's answers, in-process (the process round trip is tests/test_budget.py's)."""

from __future__ import annotations

import json
import subprocess
import sys

import spot

from core import _spot_worker as W
from core.automata import are_equivalent, from_hoa, translate


def test_translation_answers_hoa_of_the_same_language():
    r = W.answer({"ltl": "G(a -> F b)", "opts": list(W.TRANSLATE_OPTIONS), "max_states": None})
    assert r["ok"] and r["states"] >= 2
    assert are_equivalent(from_hoa(r["hoa"]), translate("G(a -> F b)"))


def test_over_the_cap_answers_budget_with_the_size():
    ltl = " & ".join(f"G(e{i} -> F p{i})" for i in range(4))  # 16 states
    r = W.answer({"ltl": ltl, "opts": list(W.TRANSLATE_OPTIONS), "max_states": 3})
    assert not r["ok"] and r["kind"] == "budget" and r["states"] > 3 and "hoa" not in r


def test_spot_errors_are_answers_not_crashes():
    r = W.answer({"ltl": "G(a ->", "opts": list(W.TRANSLATE_OPTIONS)})
    assert not r["ok"] and r["kind"] == "automaton" and r["error"]


def test_words_exclusive_and_minus():
    one = {"op": "xword", "a": [["G(a -> F b)"]], "b": [["G(a -> F b)", "G !c"]]}
    r = W.answer({**one, "mode": "exclusive"})
    assert r["ok"] and "c" in r["word"]["text"]
    w = spot.parse_word(r["word"]["text"]).as_automaton()
    assert not translate("G(a -> F b) & G !c").twa.intersects(w)  # the word is a's, not b's
    # the letters are the same word: printed back, Spot reads a word that a accepts and b does not
    def part(letters):
        return "; ".join(" & ".join(ap if v else f"!{ap}" for ap, v in lt) or "1" for lt in letters)

    mine = spot.parse_word(f"{part(r['word']['prefix'])}{'; ' if r['word']['prefix'] else ''}"
                           f"cycle{{{part(r['word']['cycle'])}}}").as_automaton()
    assert translate("G(a -> F b)").twa.intersects(mine) and not translate("G(a -> F b) & G !c").twa.intersects(mine)
    assert any(("c", True) in map(tuple, lt) for lt in r["word"]["prefix"] + r["word"]["cycle"])
    assert W.answer({**one, "mode": "minus_conj"})["word"] is not None
    assert W.answer({"op": "xword", "a": one["b"], "b": one["a"], "mode": "minus"})["word"] is None  # b <= a


def test_the_module_runs_as_a_process_and_says_ready_first():
    proc = subprocess.run([sys.executable, "-m", "core._spot_worker"], input='{"ltl": "F a", "opts": ["Buchi"]}\n',
                          capture_output=True, text=True, timeout=120, check=True)
    lines = proc.stdout.splitlines()
    assert json.loads(lines[0]) == {"ready": True}
    assert json.loads(lines[1])["ok"]
