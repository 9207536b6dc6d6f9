"""Gradient backends of core.predicates: dense Python lists vs small numpy arrays, per state size.

Why it exists: ``core.predicates.LIST_MAX_N`` picks lists up to n = 4 state variables and numpy above;
this measures ``value`` and ``value_grad`` of one predicate (abs(other - d_obj) < 0.05, d_obj a let over
dist(obj1)) with each backend at n = 2 and n = 6, so that choice can be checked on a new machine.

    python bench/gradients.py [--json]
"""

from __future__ import annotations

import sys
import timeit

import numpy as np
from _common import emit

from core.parse import parse
from core.predicates import LIST_MAX_N, Scope, _Grad, _NumpyGrad, compile_predicate
from core.printer import format_formula
from core.vocabulary import Vocabulary


def _best_us(fn, number: int = 5000, repeat: int = 5) -> float:
    return min(timeit.repeat(fn, number=number, repeat=repeat)) / number * 1e6


def main(argv: list[str]) -> None:
    rows = []
    figures: dict[str, object] = {"list_max_n": LIST_MAX_N}
    for n, state, heading in ((2, ("x", "y"), None), (6, ("x", "y", "theta", "d", "z", "beta"), "theta")):
        vocab = Vocabulary(state=state, heading=heading, entities=(("obj1", ("x", "y", "z")),),
                           lets=(("d_obj", "dist(obj1)"),))
        other = "d" if "d" in state else "y"
        spec = parse(f"G[0,1](abs({other} - d_obj) < 0.05)", vocab)
        x = np.linspace(0.1, 0.9, n)
        env = vocab.env_vector({"obj1": {"x": 1.5, "y": 0.8, "z": 0.6}})
        for name, grad in (("list", _Grad), ("numpy", _NumpyGrad)):
            p = compile_predicate(spec.formula.body, Scope.for_spec(spec, vocab), _grad=grad)
            value_us = _best_us(lambda p=p, x=x, env=env: p.value(x, env))
            grad_us = _best_us(lambda p=p, x=x, env=env: p.value_grad(x, env))
            rows.append({"n": n, "backend": name, "value_us": value_us, "value_grad_us": grad_us,
                         "predicate": format_formula(spec.formula.body)})
            figures[f"n{n}_{name}_value_grad_us"] = grad_us
    emit({"rows": rows, **figures}, argv, title="gradient backends (best of 5)")


if __name__ == "__main__":
    main(sys.argv[1:])
