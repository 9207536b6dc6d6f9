"""Spot over its budget: a translation that costs too much is refused with the measured cost while the
control loop keeps stepping, and the running task is untouched.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path

import pytest

from core.automata import clear_cache, start_budget_worker
from core.errors import RetaskError
from core.runtime import ExecutorOptions
from sim2d.robot.scenario import load_scenario
from sim2d.task.session import Session

ROOT = Path(__file__).resolve().parents[1]
LAB_TOML = ROOT / "static" / "scenarios" / "lab.toml"
LAB_SC = load_scenario(LAB_TOML)


def _twelve_obligations():
    body = " & ".join(f"F[0,{5 + i}](dist(obj1) > {0.1 * (i + 1):.1f})" for i in range(12))
    return f"& G(pick -> ({body}))"


def _eight_props_in_a_disjunction():
    # only 8 APs, but Spot needs ~14 s on it: an AP count does not bound the cost of a translation
    f = [f"F[0,{20 + i}](d_obj < {1 + 0.1 * i:.1f})" for i in range(1, 8)]
    return f"& G(pick -> (({f[0]} & {f[1]}) | ({f[2]} & {f[3]}) | ({f[4]} & {f[5]} & {f[6]})))"


@pytest.mark.parametrize("text", [_twelve_obligations(), _eight_props_in_a_disjunction()],
                         ids=["12 obligations", "8 props in a disjunction"])
def test_spot_over_budget_is_refused_while_the_session_keeps_stepping(text):
    start_budget_worker()  # its start-up is not part of any budget
    clear_cache()  # failed translations are remembered: an earlier test's equal formula must not answer this one
    timeout = 1.0
    s = Session(LAB_SC, options=ExecutorOptions(translate_timeout_s=timeout, max_states=20000))
    s.event("pick")
    s.step(10)
    spec0, v0 = s.executor.spec_text, s.executor.version
    comps0 = [[c.conj.ltl for c in r.components] for r in s.executor.runs]
    out: dict = {}

    def modify():
        t0 = time.perf_counter()
        try:
            s.modify(text)
        except BaseException as e:
            out["error"] = e
        out["wall"] = time.perf_counter() - t0

    th = threading.Thread(target=modify)
    n_steps = 0
    th.start()
    while th.is_alive():
        s.step()  # the control loop, at full speed, while Spot works
        n_steps += 1
    th.join()
    e = out.get("error")
    assert isinstance(e, RetaskError) and e.kind == "budget", repr(e)
    assert f"within {timeout:g} s" in e.message and "stopped after" in e.message, e.message
    ms = float(e.message.rsplit("stopped after ", 1)[1].split(" ms")[0])
    assert timeout * 1e3 * 0.9 <= ms < timeout * 1e3 * 30, ms  # the measured cost is reported
    assert out["wall"] < timeout + 30.0  # a hang guard: the budget ends the translation (bench/ has speed)
    assert n_steps > 20, n_steps  # the loop ran during the translation ...
    ex = s.executor  # ... and the task is untouched
    assert ex.spec_text == spec0 and ex.version == v0 and ex.history == [] and s.modifications == []
    assert [[c.conj.ltl for c in r.components] for r in ex.runs] == comps0
    t = s.t
    s.step(5)
    assert s.t == pytest.approx(t + 0.25) and s.stopped is None
