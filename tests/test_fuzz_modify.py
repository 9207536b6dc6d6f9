"""Bad modifications, fuzzed through the Session and the Executor: a rejected edit raises RetaskError
and leaves no trace (byte-for-byte the same task), also while the control loop runs; accepted odd edits
never stop the loop.
"""

from __future__ import annotations

import json
import random
import threading
import time
from functools import partial
from pathlib import Path

import _corpus as C
import numpy as np
import pytest

from core.errors import RetaskError, SpecError
from core.model import PointRobot
from core.parse import parse
from core.runtime import Executor
from core.vocabulary import POINT_ROBOT
from sim2d.robot.scenario import load_scenario
from sim2d.task.mcap_log import McapLog, read_log
from sim2d.task.session import Session

ROOT = Path(__file__).resolve().parents[1]
LAB_TOML = ROOT / "static" / "scenarios" / "lab.toml"
LAB_SC = load_scenario(LAB_TOML)
SPECS = C.spec_texts()
COLLECT = SPECS["collect.stl"]
ALARM = SPECS["alarm.stl"]


def executor_fingerprint(ex) -> str:
    """Everything a modification could touch, as canonical JSON: equal strings = byte-for-byte unchanged."""
    runs = [
        {"label": r.label,
         "components": [{"ltl": c.conj.ltl, "canonical": c.conj.canonical, "names": list(c.names),
                         "aut": [c.aut.num_states, c.aut.num_edges, id(c.aut)], "states": sorted(s)}
                        for c, s in zip(r.components, r.states)]}
        for r in ex.runs
    ]
    props = {n: {"kind": p.kind, "text": p.text, "bound": [p.bound.lo, p.bound.hi], "path": list(p.path),
                 "trigger": p.trigger, "partner": p.partner, "fn": id(p.function)}
             for n, p in ex.props.items()}
    pstate = {n: {"armed": s.armed_at, "met": s.met_at, "violated": s.violated_at, "truth": s.truth,
                  "active": s.active, "schedules": len(s.schedules)}
              for n, s in ex.pstate.items()}
    obs = {n: {"text": o.text, "trigger": o.trigger, "path": list(o.path), "fn": id(o.function)}
           for n, o in ex.observations.items()}
    trig = {n: {"text": t.text, "path": list(t.path), "events": list(t.events), "obs": list(t.observations)}
            for n, t in ex.triggers.items()}
    tstate = {n: [s.prev, s.last_rise] for n, s in ex.tstate.items()}
    fp = {
        # the Spec is immutable: its identity and source text stand for it (printing it each time is slow)
        "spec_id": id(ex.spec), "source": ex.spec.source, "scope": id(ex.scope),
        "version": ex.version, "history": [id(h) for h in ex.history], "runs": runs, "props": props,
        "pstate": pstate, "obs": obs, "obs_truth": ex.obs_truth, "triggers": trig, "tstate": tstate,
        "followed": ex.followed, "committed": ex.task.committed, "t": ex.t,
        "warnings": [w.to_dict() for w in ex.board.current()], "events": list(ex.events),
    }
    return json.dumps(fp, sort_keys=True, default=repr)


def session_fingerprint(s: Session) -> str:
    return json.dumps({
        "executor": executor_fingerprint(s.executor), "executor_id": id(s.executor),
        "modifications": [id(m) for m in s.modifications], "feedback": [id(f) for f in s.feedback],
        "events": [id(e) for e in s.event_log],
        "state": s.world.state().tolist(), "t": s.t, "steps": s.steps, "stopped": s.stopped,
    }, sort_keys=True, default=repr)


def modification_corpus(rng: random.Random, current: str) -> str:
    """One odd modification of the running spec ``current``."""
    r = rng.randrange(16)
    if r < 4:
        return C.mutate(current, rng)  # often a located syntax/name error, sometimes a real change
    if r == 4:
        return current[: rng.randrange(len(current))]
    if r == 5:
        return "& " + C.mutate(SPECS["avoid.stl"], rng)
    if r == 6:
        return "& " + C.random_spec(rng, 3)
    if r == 7:
        return "| " + C.random_spec(rng, 3)
    if r == 8:
        return rng.choice(("& ", "| ", "&", "|", " & ", "&&", "& |", "| &")) + rng.choice(
            ("", "garbage", "& G[0,1](x < 1)", C.random_unicode(rng, 20), "G(", "->", "(" * 200, "x < 1"))
    if r == 9:
        return C.random_spec(rng)  # valid or not, it does not contain the running spec
    if r == 10:
        return rng.choice(list(SPECS.values()))  # valid specs that are not modifications of this one
    if r == 11:
        name = rng.choice(("d_obj", "theta_obj", "d_dep", "z_obj"))
        return f"let {name} = {rng.choice(('dist(obj2)', 'x', '1', 'bearing(dep2)'))}\n{current}"
    if r == 12:
        return f"let {rng.choice(('k', 'w'))} = {rng.choice(('x', '2', 'dist(obj2)'))}\n{current}"
    if r == 13:
        return C.random_bytes_text(rng, rng.randrange(60)) if rng.randrange(2) else C.random_unicode(rng, 40)
    if r == 14:
        return rng.choice([t for _, t in C.special_inputs()])
    # a good edit: a timing or predicate change, or a small conjunction / disjunction
    return rng.choice((
        current.replace("F[0,30]", f"F[0,{rng.randrange(20, 60)}]", 1),
        current.replace("d_obj < 1", f"d_obj < {rng.choice(('0.8', '1.2', '1.5'))}", 1),
        f"& G[0,{rng.randrange(5, 200)}](dist(cone1) > 0.2)",
        f"| G(pick -> F[0,{rng.randrange(20, 60)}](d_obj2 < 1))",
    ))


def _expect_rejected_unchanged(before: str, after, call, *args, **kw):
    """``call(*args, **kw)``: returns (result, None), or (None, error) after checking that ``after()`` (the
    fingerprint) still equals ``before``; any exception but RetaskError fails the test."""
    try:
        res = call(*args, **kw)
    except (SpecError, RetaskError) as e:
        if isinstance(e, SpecError) and e.kind == "spec":
            assert e.line is not None, e.format()
        assert after() == before, f"rejected edit changed state: {e}"
        return None, e
    except Exception as e:
        pytest.fail(f"{type(e).__name__}: {e}")
    return res, None


N_SESSION_EDITS = 1500


def test_modify_fuzz_through_the_session_leaves_rejected_edits_without_trace(tmp_path):
    rng = random.Random(3)
    log_path = tmp_path / "fuzz.mcap"
    log = McapLog(log_path)
    s = Session(LAB_SC, log=log)
    s.event("pick")
    s.step(20)
    accepted: list[str] = []
    rejected = dry = dry_ok = resets = 0
    fp = partial(session_fingerprint, s)
    kinds: dict[str, int] = {}
    for i in range(N_SESSION_EDITS):
        text = modification_corpus(rng, s.executor.spec_text)
        before = session_fingerprint(s)
        ex = s.executor
        v0, h0, m0 = ex.version, len(ex.history), len(s.modifications)
        if i % 10 == 0 and dry_ok < 4:  # Validate: a dry run never changes anything, accepted or not
            # (few accepted ones: each asks Spot for a language comparison under a 2 s budget)
            res, _err = _expect_rejected_unchanged(before, fp, s.modify, text, dry_run=True)
            assert session_fingerprint(s) == before
            dry += 1
            dry_ok += res is not None
            continue
        res, err = _expect_rejected_unchanged(before, fp, s.modify, text)
        if err is not None:
            rejected += 1
        else:
            assert res.ok and not res.dry_run
            assert ex.version == v0 + 1 and len(ex.history) == min(h0 + 1, ex.options.history_limit)
            assert len(s.modifications) == m0 + 1 and s.modifications[-1]["text"] == text
            assert ex.spec_text == res.spec_text and ex.history[-1] is res
            accepted.append(text)
            for k in res.kinds or ("none",):
                kinds[k] = kinds.get(k, 0) + 1
        if i % 4 == 0:  # the task keeps running between edits
            t = s.t
            r = s.step(2)
            assert s.t > t and np.all(np.isfinite(r.u)) and s.stopped is None
        if len(s.executor.props) > 50:  # keep the spec (and the step cost) bounded
            s.reset()
            s.event("pick")
            s.step(5)
            resets += 1
    log.close()
    n = N_SESSION_EDITS - dry
    assert rejected + len(accepted) == n
    assert rejected > n // 2 and len(accepted) > 50, (rejected, len(accepted), kinds)
    assert {"conjunction", "disjunction", "timing", "predicate"} <= set(kinds), kinds
    logged = [m["text"] for m in read_log(log_path)["/modification"]]
    assert logged == accepted  # every accepted modification is in the log, in order, and nothing else
    print(f"\nsession modify fuzz: {N_SESSION_EDITS} edits: {len(accepted)} accepted {kinds}, {rejected} rejected, "
          f"{dry} dry runs, {resets} resets")


def test_modify_fuzz_concurrent_with_the_control_loop(tmp_path):
    """The console's shape: one thread steps the Session at speed while another feeds it edits (the
    Spot work off the lock, the switch at a step boundary). Neither sees anything but RetaskError, the
    loop never stalls on a rejected edit, and the log holds exactly the accepted ones."""
    rng = random.Random(23)
    log_path = tmp_path / "concurrent.mcap"
    log = McapLog(log_path)
    s = Session(LAB_SC, log=log)
    s.event("pick")
    stop = threading.Event()
    errors: list[BaseException] = []
    gaps: list[float] = []

    def loop():
        last = time.perf_counter()
        try:
            while not stop.is_set():
                s.step()
                # ~40x real time, as the console's loop: a loop that re-takes the lock back-to-back starves
                # the other callers (Python's locks are not fair: 0.3-0.9 s per acquisition, measured)
                time.sleep(0.001)
                now = time.perf_counter()
                gaps.append(now - last)
                last = now
        except BaseException as e:  # reported below
            errors.append(e)

    th = threading.Thread(target=loop)
    th.start()
    accepted, rejected = [], 0
    try:
        for _ in range(400):
            text = modification_corpus(rng, s.executor.spec_text)
            try:
                s.modify(text)
                accepted.append(text)
            except (SpecError, RetaskError):
                rejected += 1
            if len(s.executor.props) > 40:
                s.modify(COLLECT, replace_spec=True)
                accepted.append(COLLECT)
            if errors:
                break
    finally:
        stop.set()
        th.join(10)
    log.close()
    assert errors == [], errors
    assert len(gaps) > 50 and s.stopped is None
    # the stall itself (measured up to ~150 ms while a 64 KiB spec parses) is a speed figure: bench/, not here
    print(f"\nconcurrent: {len(gaps)} steps, max gap {max(gaps) * 1e3:.0f} ms, {len(accepted)} accepted")
    assert accepted and rejected > 100, (len(accepted), rejected)
    assert [m["text"] for m in read_log(log_path)["/modification"]] == accepted


N_EXECUTOR_EDITS = 800


def test_modify_fuzz_executor_point_robot():
    rng = random.Random(5)
    ex = Executor(parse(ALARM), POINT_ROBOT, PointRobot())
    x, env, t = np.zeros(2), np.zeros(0), 0.0
    ex.step(t, x, env, {"alarm"})
    accepted = rejected = 0
    for i in range(N_EXECUTOR_EDITS):
        r = rng.randrange(4)
        if r == 0:
            text = C.mutate(ex.spec_text, rng)
        elif r == 1:
            text = rng.choice(("& ", "| ")) + C.mutate(rng.choice((ALARM, "G[0,50](x > -5)", "F[0,9](y > 1)")), rng)
        elif r == 2:
            text = C.random_spec(rng, 3)
        else:
            text = ex.spec_text.replace("F[0,7]", f"F[0,{rng.randrange(5, 30)}]", 1) if i % 2 else \
                f"& G[0,{rng.randrange(10, 90)}](x > -{rng.randrange(2, 9)})"
        before = executor_fingerprint(ex)
        res, err = _expect_rejected_unchanged(before, partial(executor_fingerprint, ex), ex.modify, text, t)
        if err is None:
            accepted += 1
            assert ex.history[-1] is res and ex.spec_text == res.spec_text
        else:
            rejected += 1
        if len(ex.props) > 40:
            ex = Executor(parse(ALARM), POINT_ROBOT, PointRobot(), t0=t)
        t += 0.05
        st_ = ex.step(t, x, env, {"alarm"} if i % 50 == 0 else set())
        assert np.all(np.isfinite(st_.u))
        x = x + 0.05 * st_.u
    assert accepted > 50 and rejected > 300, (accepted, rejected)
    print(f"\nexecutor modify fuzz: {N_EXECUTOR_EDITS} edits: {accepted} accepted, {rejected} rejected")


@pytest.mark.parametrize("addition", [
    "& F[0,5](sqrt(x - 100) > 1)",  # sqrt of a negative number: h is nan
    "& G[0,5](1 / (x - x) > 0)",  # 0/0
    "& G[0,5](x ^ 1000 < 1e300)",  # overflow to inf
    "& F[0,5](10 ^ 300 * 10 ^ 300 < x)",
    "& G[0,5](atan2(0, 0) < 1)",
    "& G[0,inf](dist(cone1) > -1e308)",
    "| F[0,1e-9](x > 1e308)",
])
def test_odd_but_valid_additions_never_kill_the_loop(addition):
    """Accepted edits whose predicates go nan/inf: the loop goes on, u stays finite, a QP that cannot take
    the rows says so with a 'solver' warning rather than an exception."""
    s = Session(LAB_SC)
    s.event("pick")
    s.step(5)
    res = s.modify(addition)
    assert res.ok
    for _ in range(30):
        r = s.step()
        assert np.all(np.isfinite(r.u))
        if r.qp_status not in ("solved", "solved inaccurate", "unconstrained"):
            assert any(w.kind == "solver" for w in r.warnings), r.qp_status
    json.dumps(s.telemetry(), allow_nan=False)
