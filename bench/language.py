"""Language speed: parsing Psi_collect (uncached) and evaluating compiled predicates with gradients.
Targets: parse well under 1 ms; value <= 3 us and value_grad <= 15 us for abs(d - d_obj) < 0.05."""

from __future__ import annotations

import sys
import timeit

import numpy as np
from _common import emit

from core.parse import _parse, parse
from core.predicates import Scope, compile_predicate
from sim2d.robot.scenario import load_scenario


def best_us(fn, number: int, repeat: int = 7) -> float:
    return min(timeit.repeat(fn, number=number, repeat=repeat)) / number * 1e6


def main(argv: list[str]) -> None:
    lab = load_scenario("static/scenarios/lab.toml").vocabulary
    text = open("static/specs/collect.stl").read()
    parse_us = best_us(lambda: _parse(text, lab, "<spec>"), 50)
    spec = parse("F[0,5](abs(d - d_obj) < 0.05)", lab)
    pred = spec.formula.body
    cp = compile_predicate(pred, Scope.for_spec(spec, lab))
    x = np.array([1.0, 2.0, 0.3, 0.5, 0.6, 4.0])
    env = np.linspace(0.5, 3.0, lab.env_size)
    value_us = best_us(lambda: cp.value(x, env), 5000)
    grad_us = best_us(lambda: cp.value_grad(x, env), 5000)
    rows = [{"what": "parse Psi_collect (uncached)", "us": parse_us},
            {"what": "value abs(d - d_obj) < 0.05", "us": value_us},
            {"what": "value_grad abs(d - d_obj) < 0.05", "us": grad_us}]
    emit({"rows": rows, "parse_collect_ms": parse_us / 1e3, "predicate_value_us": value_us,
          "predicate_value_grad_us": grad_us}, argv, title="language speed (best of 7)")


if __name__ == "__main__":
    main(sys.argv[1:])
