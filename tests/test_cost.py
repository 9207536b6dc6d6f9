"""Issue 10 section 3: bounded cost per modification and per step.

One Spot budget per modification (not per conjunct), failed translations remembered, a cap on propositions
per task, a step budget checked on a dry-run step of the modified task, and Spot's helper warmed at start-up.
Let chains (a DAG, not an inline expansion) are in tests/test_predicates.py.
"""

from __future__ import annotations

import copy
import os
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

from core import automata
from core import runtime as R
from core.errors import RetaskError
from core.model import PointRobot
from core.parse import parse
from core.runtime import Executor, ExecutorOptions
from core.vocabulary import POINT_ROBOT

ALARM = "G(alarm -> F[0,7](dist(3,4) < 1))"
ALARM_NEW = ("(G(alarm -> F[0,15](dist(3,5) < 0.5)) & G[0,50](dist(1,1) > 0.5)) "
             "| G(alarm -> F[0,15](dist(0,4) < 1))")
ENV = np.zeros(0)
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _executor(**opts) -> Executor:
    ex = Executor(parse(ALARM), POINT_ROBOT, PointRobot(), ExecutorOptions(**opts))
    ex.step(0.0, np.zeros(2), ENV, {"alarm"})
    return ex


def _fingerprint(ex):
    return (
        ex.spec, ex.version, len(ex.history),
        [(c.conj.ltl, s) for run in ex.runs for c, s in zip(run.components, run.states, strict=True)],
        {n: (p.text, p.bound, p.path) for n, p in ex.props.items()},
        {n: (s.armed_at, s.met_at, s.violated_at, s.truth, s.active, len(s.schedules))
         for n, s in ex.pstate.items()},
        {n: (s.prev, s.last_rise) for n, s in ex.tstate.items()},
        dict(ex.obs_truth), ex.followed, ex.task.committed, [w.to_dict() for w in ex.board.current()],
    )


def _bomb(n: int = 13) -> str:
    """n obligations under one trigger: Spot's deterministic automaton has ~2^n states (seconds at n = 13)."""
    body = " & ".join(f"F[0,{5 + i}](x > {i})" for i in range(n))
    return f"& G(go -> ({body}))"


# ---------------------------------------------------------------- Spot budget per modification


# six conjuncts of distinct shapes (so none is a cache hit); each alone is far under the budget
SIX = ["F[0,5](x > 1)", "G[0,5](x > -100)", "(x > -100) U[0,5] (y > 1)", "G(go -> G[0,5](x > -100))",
       "G(go -> ((x > -100) U[0,5] (y > 1)))", "G(go -> (F[0,5](x > 1) & F[0,6](y > 1)))"]


def test_the_spot_budget_is_one_deadline_for_the_whole_modification(monkeypatch):
    automata.start_budget_worker()
    automata.clear_cache()
    real = automata.translate_all_with_budget
    deadlines = []

    def slow(ltls, timeout_s, max_states=None, **kw):
        time.sleep(0.3)  # each conjunct costs 0.3 s of "Spot": alone, well under the 1 s budget
        deadlines.append(kw.get("deadline"))
        return real(ltls, timeout_s, max_states, **kw)

    monkeypatch.setattr(R, "translate_all_with_budget", slow)
    ex = _executor(translate_timeout_s=1.0)
    before = copy.deepcopy(_fingerprint(ex))
    with pytest.raises(RetaskError) as ei:
        ex.modify("& " + " & ".join(SIX), 0.05)
    msg = ei.value.message
    assert ei.value.kind == "budget" and "within 1 s" in msg and "time budget shared" in msg, msg
    assert len(deadlines) <= 4  # 4 x 0.3 s > 1 s: the fourth conjunct at the latest finds the budget spent
    assert None not in deadlines and len(set(deadlines)) == 1  # one deadline, shared by every conjunct
    assert _fingerprint(ex) == before
    # the same six fit a budget that covers all of them
    ok = _executor(translate_timeout_s=30.0)
    res = ok.modify("& " + " & ".join(SIX), 0.05)
    assert res.kinds == ("conjunction",) and len(ok.runs[0].components) == 7


def test_a_resent_bomb_is_refused_from_the_failure_cache_without_spot():
    automata.start_budget_worker()
    ex = _executor(translate_timeout_s=0.5)
    before = copy.deepcopy(_fingerprint(ex))
    with pytest.raises(RetaskError) as first:
        ex.modify(_bomb(), 0.05)
    assert first.value.kind == "budget" and "did not finish within 0.5 s" in first.value.message
    info = automata.cache_info()
    with pytest.raises(RetaskError) as again:
        ex.modify(_bomb(), 0.05)
    assert again.value.kind == "budget" and "failed before" in again.value.message
    assert "did not finish within 0.5 s" in again.value.message  # the original measured failure, restated
    after = automata.cache_info()
    assert after["failure_hits"] == info["failure_hits"] + 1 and after["misses"] == info["misses"]
    assert _fingerprint(ex) == before


def test_a_failure_is_retried_when_the_cap_or_the_time_is_larger():
    ltl = " & ".join(f"G(fcap_e{i} -> F fcap_p{i})" for i in range(3))  # 13 states
    with pytest.raises(RetaskError, match="over the cap of 4"):
        automata.translate_with_budget(ltl, 10, 4)
    hits = automata.cache_info()["failure_hits"]
    with pytest.raises(RetaskError, match="failed before"):
        automata.translate_with_budget(ltl, 10, 4)
    assert automata.cache_info()["failure_hits"] == hits + 1
    assert automata.translate_with_budget(ltl, 10, 100).num_states == 13  # a larger cap: Spot runs again


# ---------------------------------------------------------------- size: propositions per task


def test_a_2427_conjunct_modification_is_refused_by_the_proposition_cap_before_any_spot_work():
    ex = _executor()
    text = "& " + " & ".join(f"F[0,{50 + i % 7}](x > {i % 10})" for i in range(2427))
    assert len(text) < 64 * 1024
    before = copy.deepcopy(_fingerprint(ex))
    misses = automata.cache_info()["misses"]
    with pytest.raises(RetaskError) as ei:
        ex.modify(text, 0.05)
    msg = ei.value.message
    assert ei.value.kind == "budget" and "2428 propositions (2427 new)" in msg and "cap of 256" in msg, msg
    assert automata.cache_info()["misses"] == misses
    assert _fingerprint(ex) == before
    assert ex.step(0.05, np.zeros(2), ENV, set()).props[0].armed_at == 0.0  # the task carries on


def test_propositions_are_capped_per_task_across_modifications():
    ex = _executor(max_propositions=10)
    four = "& F[0,50](x > 1) & F[0,50](y > 1) & G[0,50](x > -100) & G[0,50](y > -100)"
    ex.modify(four, 0.05)
    ex.modify(four, 0.1)  # 1 + 4 + 4 = 9
    assert len(ex.props) == 9
    with pytest.raises(RetaskError) as ei:
        ex.modify(four, 0.15)
    assert ei.value.kind == "budget" and "13 propositions (4 new), over the cap of 10" in ei.value.message
    assert len(ex.props) == 9
    # observed trigger predicates count too; a replacement counts only its own
    with pytest.raises(RetaskError, match=r"12 propositions \(3 new\)"):
        ex.modify("& G((x > 1) -> F[0,5](y > 1)) & F[0,5](x > 2)", 0.2)
    ex.modify("G(alarm -> F[0,7](x > 1))", 0.25, replace_spec=True)
    assert len(ex.props) == 1


def test_a_task_over_the_proposition_cap_is_refused_at_construction():
    spec = parse(" & ".join(f"F[0,50](x > {i})" for i in range(300)), POINT_ROBOT)
    with pytest.raises(RetaskError) as ei:
        Executor(spec, POINT_ROBOT, PointRobot())
    assert ei.value.kind == "budget" and "300 propositions" in ei.value.message
    assert len(Executor(spec, POINT_ROBOT, PointRobot(), ExecutorOptions(max_propositions=300)).props) == 300


# ---------------------------------------------------------------- size: the step budget (dry-run step)


def test_a_modification_over_the_step_budget_is_refused_with_its_measured_cost():
    ex = _executor(step_budget_ms=1e-3)  # below any real step: the check refuses deterministically
    before = copy.deepcopy(_fingerprint(ex))
    with pytest.raises(RetaskError) as ei:
        ex.modify("& G[0,50](dist(1,1) > 0.5)", 0.05)
    msg = ei.value.message
    assert ei.value.kind == "budget" and "over the step budget of 0.001 ms" in msg, msg
    measured = float(msg.split("step takes ")[1].split(" ms")[0])
    assert measured > 1e-3
    assert _fingerprint(ex) == before  # the dry run was on a copy
    r = ex.step(0.05, np.zeros(2), ENV, set())
    assert r.props[0].armed_at == 0.0 and np.abs(r.u).max() > 0
    # the same modification within the default budget is accepted
    ok = _executor()
    assert ok.modify("& G[0,50](dist(1,1) > 0.5)", 0.05).kinds == ("conjunction",)
    assert "step_check" in ok.history[-1].ms


_WIDE = " | ".join(f"dist(3,{4 + 0.01 * i}) < 1" for i in range(60))  # 60 clauses: 60 rows' worth of work


def test_a_predicate_change_is_checked_on_its_changed_rows_and_refused_over_the_budget(monkeypatch):
    """A predicate change adds no automaton: its check is the last step's CPU time plus what the changed
    rows cost more (no trial step on a copy), and it is refused over the budget with nothing changed."""

    def no_copy(self):
        raise AssertionError("a predicate change must not step a copy of the executor")

    monkeypatch.setattr(Executor, "dry_copy", no_copy)
    ex = _executor(step_budget_ms=1e-3)
    before = copy.deepcopy(_fingerprint(ex))
    base = ex._last_cpu_ms
    with pytest.raises(RetaskError) as ei:
        ex.modify(f"G(alarm -> F[0,7]({_WIDE}))", 0.05)
    msg = ei.value.message
    assert ei.value.kind == "budget" and "over the step budget of 0.001 ms" in msg, msg
    assert float(msg.split("step takes ")[1].split(" ms")[0]) > base  # 60 literals cost more than one
    assert _fingerprint(ex) == before
    ok = _executor()
    res = ok.modify(f"G(alarm -> F[0,7]({_WIDE}))", 0.05)
    assert res.kinds == ("predicate",) and "step_check" in res.ms
    assert len(ok.props[next(iter(ok.props))].function.clauses) == 60


def test_a_bounds_only_change_keeps_the_compiled_predicate():
    ex = _executor()
    fn = next(iter(ex.props.values())).function
    res = ex.modify("G(alarm -> F[0,9](dist(3,4) < 1))", 0.05)
    p = next(iter(ex.props.values()))
    assert res.kinds == ("timing",) and p.bound.hi == 9 and p.function is fn


def test_the_dry_run_step_leaves_the_running_task_exactly_as_without_it():
    checked = _executor(step_budget_ms=1e9)
    unchecked = _executor(step_budget_ms=None)
    x = np.array([0.3, 0.2])
    for ex in (checked, unchecked):
        for k in range(1, 6):
            ex.step(0.05 * k, x, ENV, set())
    for ex in (checked, unchecked):
        ex.modify(ALARM_NEW, 0.3)
    assert "step_check" in checked.history[-1].ms and "step_check" not in unchecked.history[-1].ms
    for k in range(6, 40):
        a = checked.step(0.05 * k, x, ENV, {"alarm"} if k == 20 else set())
        b = unchecked.step(0.05 * k, x, ENV, {"alarm"} if k == 20 else set())
        assert np.array_equal(a.u, b.u) and a.followed == b.followed and a.states == b.states
        assert [p.to_dict() for p in a.props] == [p.to_dict() for p in b.props]
        assert [w.to_dict() for w in a.warnings] == [w.to_dict() for w in b.warnings]
        x = x + 0.05 * a.u
    assert _fingerprint(checked)[3:] == _fingerprint(unchecked)[3:]


# ---------------------------------------------------------------- the helper is warm at start-up


def test_spot_helper_is_started_and_warmed_when_an_executor_is_created():
    # a fresh process: nothing else has started the helper
    code = textwrap.dedent("""
        import numpy as np
        from core import automata
        from core.model import PointRobot
        from core.parse import parse
        from core.runtime import Executor
        from core.vocabulary import POINT_ROBOT
        assert not automata.wait_warm(0)
        ex = Executor(parse("G(alarm -> F[0,7](x > 1))"), POINT_ROBOT, PointRobot())
        assert automata.wait_warm(60), "the helper did not warm up"
        pid = automata._worker.proc.pid
        before = automata.cache_info()
        ex.step(0.0, np.zeros(2), np.zeros(0), set())
        res = ex.modify("& G(go -> F[0,5](y > 1) & G[0,9](x > -9))", 0.05)
        assert res.kinds == ("conjunction",)
        assert automata._worker.proc.pid == pid  # the warmed helper did the work
        assert automata.cache_info()["misses"] == before["misses"] + 1  # the warm-up formula is not cached
        print("ok")
    """)
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr


def test_retask_sim_runs_its_first_modification_on_a_warm_helper(tmp_path):
    script = tmp_path / "edit.toml"
    script.write_text('until = 0.5\n\n[[action]]\nt = 0.05\nmodify = "& G[0,50](dist(cone1) > 0.3)"\n')
    code = textwrap.dedent(f"""
        from core import automata
        from sim2d.task import runner, session
        seen = []
        real = session.Session.modify
        def modify(self, text, *a, **k):
            seen.append(automata._warm.is_set())
            return real(self, text, *a, **k)
        session.Session.modify = modify
        out = runner.run("static/scenarios/lab.toml", script={str(script)!r})
        assert not out["action_errors"] and len(out["modifications"]) == 1, out
        assert seen == [True], seen
        print("ok")
    """)
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and out.stdout.strip().endswith("ok"), out.stderr


def test_a_batch_goes_to_the_helper_at_once_and_each_formula_is_translated_once():
    automata.start_budget_worker()
    # distinct shapes, one given twice (as text and as an equal formula), one already cached, and enough
    # long requests to need several pipelined writes (over half a pipe buffer in flight)
    long = [f"G(bat{i}_{'q' * 1500} -> F bat{i}_r)" for i in range(50)]
    ltls = ["G(bat_a -> F bat_b)", "G(bat_a->F bat_b)", "bat_c U bat_d", *long]
    assert sum(map(len, ltls)) > 64 * 1024
    cached = automata.translate("G(bat_x -> X bat_y)")
    info = automata.cache_info()
    auts = automata.translate_all_with_budget([*ltls, "G(bat_x -> X bat_y)"], 60)
    assert auts[0] is auts[1] and auts[-1] is cached
    assert [a.num_states for a in auts[:-1]] == [2] * (len(ltls))
    assert [sorted(a.aps) for a in auts[3:-1]] == [sorted((f"bat{i}_{'q' * 1500}", f"bat{i}_r")) for i in range(50)]
    assert sorted(auts[2].aps) == ["bat_c", "bat_d"]
    assert automata.cache_info()["misses"] == info["misses"] + 2 + len(long)


def test_a_batch_with_one_formula_over_the_cap_keeps_the_others():
    ltls = ["G(bcap_a -> F bcap_b)", " & ".join(f"G(bcap_e{i} -> F bcap_p{i})" for i in range(3))]
    info = automata.cache_info()
    with pytest.raises(RetaskError, match="over the cap of 4"):
        automata.translate_all_with_budget(ltls, 30, 4)
    assert automata.cache_info()["misses"] == info["misses"] + 1  # the small one was kept
    assert automata.translate_with_budget(ltls[0], 30, 4).num_states == 2
