"""The check behind ``retask check``: parse, validate, abstract and translate a spec against a vocabulary.

Why a module of its own: the command line (``sim2d.task.checkcli``, which reads scenario files) and
``bench/prep.py`` report the same figures, so both call ``check_text``; it needs no files or worlds.
"""

from __future__ import annotations

import time

from core.automata import translate
from core.parse import parse
from core.predicates import Scope
from core.prep import NameAllocator, prep_spec
from core.printer import format_spec
from core.vocabulary import Vocabulary


def check_text(text: str, vocab: Vocabulary, source: str = "<spec>") -> dict:
    """Parse, abstract and translate; the figures ``retask check --json`` prints."""
    t0 = time.perf_counter()
    spec = parse(text, vocab, source=source)
    scope = Scope.for_spec(spec, vocab)
    prepared = prep_spec(spec.formula, scope, NameAllocator())
    automata = []
    for disj in prepared.disjuncts:
        for conj in disj:
            aut = translate(conj.canonical)
            automata.append({"states": aut.num_states, "edges": aut.num_edges, "ltl": conj.ltl})
    prep_ms = (time.perf_counter() - t0) * 1e3
    trig = {tr.name: tr.text for tr in prepared.triggers}
    props = [{"name": p.name, "kind": p.kind, "bound": [p.bound.lo, p.bound.hi if p.bound.hi != float("inf")
              else None], "text": p.text, "trigger": trig.get(p.trigger)} for p in prepared.props]
    props += [{"name": o.name, "kind": "observed", "text": o.text, "trigger": trig.get(o.trigger)}
              for o in prepared.observations]
    return {"ok": True, "spec": format_spec(spec), "ltl": prepared.ltl, "propositions": props,
            "events": list(prepared.events), "automata": automata, "prep_ms": round(prep_ms, 3)}

