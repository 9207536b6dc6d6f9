"""Strict JSON values from what core and sim2d return: one conversion for telemetry, logs, replies.

Why one: the Session's telemetry, the MCAP log, the console's API replies and the fleet's Zenoh messages
all carry the same results (dataclasses, tuples, numpy values, AST nodes); three converters had drifted
(one kept ``inf``, one left sets unsorted). JSON has no inf/NaN: non-finite floats become None.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from core import ast as A
from core import printer

MAX_DEPTH = 40
"""Deeper values are cut to their repr (a cyclic or pathological value must not recurse without end)."""


def jsonable(obj: Any, _depth: int = 0) -> Any:
    """Turn results (dataclasses, ``to_dict()`` objects, tuples, sets, numpy, AST nodes) into JSON values.

    Non-finite floats become None; sets become sorted lists; AST nodes their printed text; anything else
    unknown its ``str``.
    """
    t = type(obj)  # exact types first (telemetry at 30 Hz is mostly these), subclasses below
    if t is float:
        return obj if math.isfinite(obj) else None
    if t is str or t is int or t is bool or obj is None:
        return obj
    if _depth > MAX_DEPTH:
        return repr(obj)
    if t is dict:
        return {k if type(k) is str else str(k): jsonable(v, _depth + 1) for k, v in obj.items()}
    if t is list or t is tuple:
        return [jsonable(v, _depth + 1) for v in obj]
    if isinstance(obj, float):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, (bool, str)):
        return obj
    if isinstance(obj, int):
        return int(obj)
    if isinstance(obj, dict):
        return {str(k): jsonable(v, _depth + 1) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v, _depth + 1) for v in obj]
    if isinstance(obj, np.generic):
        return jsonable(obj.item(), _depth + 1)
    if isinstance(obj, np.ndarray):
        return [jsonable(v, _depth + 1) for v in obj.tolist()]
    if isinstance(obj, (set, frozenset)):
        return [jsonable(v, _depth + 1) for v in sorted(obj, key=repr)]
    if type(obj).__module__ == A.__name__:
        return format_node(obj)
    if callable(getattr(obj, "to_dict", None)) and not isinstance(obj, type):
        return jsonable(obj.to_dict(), _depth + 1)
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: jsonable(getattr(obj, f.name), _depth + 1) for f in dataclasses.fields(obj)}
    return str(obj)


def format_node(node: Any) -> str:
    """An AST node as spec text: a whole spec, a formula or an expression."""
    try:
        if isinstance(node, A.Spec):
            return printer.format_spec(node)
        try:
            return printer.format_formula(node)
        except Exception:  # noqa: BLE001 - not a formula node: an expression
            return printer.format_expr(node)
    except Exception:  # noqa: BLE001 - a node the printer does not know must not break a reply
        return repr(node)


def json_default(o: Any) -> Any:
    """``json.dumps(default=...)`` for values ``jsonable`` was not applied to (numpy, sets, tuples)."""
    if hasattr(o, "tolist"):
        return o.tolist()
    if isinstance(o, (set, frozenset, tuple)):
        return list(o)
    return str(o)
