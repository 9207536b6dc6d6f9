"""The Spot helper process: ``python -m core._spot_worker`` (started and spoken to by core.automata).

Why a process: Spot's Python binding holds the GIL for a whole C++ call, so a translation under a time
budget cannot run in a thread of the console (core.automata's module docstring has the measurements).
Protocol: one JSON object per line on stdin, one answer per line on stdout, in order. The first line
written is ``{"ready": true}`` once Spot is imported. A request is either a translation
``{"ltl", "opts", "max_states"}`` -> ``{"ok", "hoa", "states", "edges", "ms"}`` (or ``{"ok": false, "kind":
"budget", "states", "edges", "ms"}`` over the cap), or a language comparison ``{"op": "xword", "a", "b",
"mode"}`` -> ``{"ok", "word", "ms"}``. Spot's own failures come back as ``{"ok": false, "kind":
"automaton", "error"}``; the process never dies on a request.

This module imports Spot and the standard library only, so the helper starts in ~0.1-0.3 s.
"""

from __future__ import annotations

import json
import sys
import time

import spot
from spot import buddy

TRANSLATE_OPTIONS: tuple[str, ...] = ("Buchi", "deterministic", "high")
"""Transition-based Büchi, deterministic when Spot can. 'high' costs ~0.1 ms more than 'low' per small
response formula and gives the smallest automata, so it is kept."""


def _build(runs: list[list[str]]):
    """A disjunction (outer list) of conjunctions (inner lists) of small formulas: each piece translated and
    combined with products, far faster than one monolithic translation."""
    total = None
    for run in runs:
        acc = None
        for f in run:
            a = spot.translate(f, *TRANSLATE_OPTIONS)
            acc = a if acc is None else spot.product(acc, a)
        total = acc if total is None else spot.product_or(total, acc)
    return total


def _word_text(w) -> dict | None:
    """The word as Spot prints it (``text``) and as letters: ``prefix`` and ``cycle`` lists, each letter a
    list of ``[ap, value]`` literals (after ``simplify`` a letter is one cube; ``bdd_satone`` makes sure).
    Why the letters: the console reads them, not regexes over the printed text."""
    if w is None:
        return None
    w.simplify()
    d = w.get_dict()

    def letter(b) -> list:
        f = spot.bdd_to_formula(buddy.bdd_satone(b), d)
        lits = list(f) if f._is(spot.op_And) else [f]
        return [[str(x[0]), False] if x._is(spot.op_Not) else [str(x), True] for x in lits if not x._is(spot.op_tt)]

    return {"text": str(w), "prefix": [letter(b) for b in w.prefix], "cycle": [letter(b) for b in w.cycle]}


def _xword(req: dict) -> dict | None:
    """A word accepted by exactly one side (``mode`` "exclusive"), or by a and not b ("minus",
    "minus_conj"), in Spot's word syntax; None when there is none."""
    mode = req.get("mode")
    a = _build(req["a"])
    if mode == "minus_conj":
        # b is one conjunction: not-b is "some conjunct fails", and each conjunct is small, so complement
        # them one at a time. Why the list: the word's letters use these automata's BDD variables, which
        # must stay alive until the word is printed.
        keep = []
        for f in req["b"][0]:
            keep.append(spot.complement(spot.translate(f, *TRANSLATE_OPTIONS)))
            w = a.intersecting_word(keep[-1])
            if w is not None:
                return _word_text(w)
        return None
    b = _build(req["b"])
    if mode == "minus":  # a word of a that b rejects: complement only b (small, usually deterministic)
        return _word_text(a.intersecting_word(spot.complement(b)))
    return _word_text(a.exclusive_word(b))


def _translate(req: dict, t0: float) -> dict:
    aut = spot.translate(req["ltl"], *req["opts"])
    ms = (time.perf_counter() - t0) * 1e3
    n, m = aut.num_states(), aut.num_edges()
    cap = req.get("max_states")
    if cap is not None and n > cap:
        return {"ok": False, "kind": "budget", "states": n, "edges": m, "ms": ms}
    return {"ok": True, "hoa": aut.to_str("hoa"), "states": n, "edges": m, "ms": ms}


def answer(req: dict) -> dict:
    """The answer to one request (never raises for Spot's errors)."""
    t0 = time.perf_counter()
    try:
        if req.get("op") == "xword":
            word = _xword(req)
            return {"ok": True, "word": word, "ms": (time.perf_counter() - t0) * 1e3}
        return _translate(req, t0)
    except Exception as exc:  # noqa: BLE001 - Spot's errors are answers; the helper serves the next request
        return {"ok": False, "kind": "automaton", "error": str(exc)}


def main() -> None:
    out = sys.stdout
    out.write('{"ready": true}\n')
    out.flush()
    for line in sys.stdin:
        out.write(json.dumps(answer(json.loads(line))) + "\n")
        out.flush()


if __name__ == "__main__":
    main()
