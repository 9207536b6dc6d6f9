"""Issue 7, hardening: bad spec text, bad modifications, bad scenario/script files, and faults.

Contract under test (docs/design.md): every bad input raises ``RetaskError`` (``SpecError`` for spec text,
with line and column), in bounded time, and changes nothing; a fault in the simulator or the QP stops or
holds the robot with an explicit reason; a Spot translation over its budget is refused with the measured
cost while the control loop keeps stepping.

Fuzz counts (asserted in each test, summed in ``test_spec_fuzz_corpus_is_at_least_10000``): the grammar walk
under hypothesis, seeded mutations, every truncation of every shipped spec, random bytes and unicode, and
the named pathological inputs of ``tests/_corpus.py``.
"""

from __future__ import annotations

import dataclasses
import json
import math
import random
import threading
import time
from functools import partial
from pathlib import Path

import _corpus as C
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from core.ast import Spec
from core.automata import clear_cache, start_budget_worker
from core.errors import RetaskError, SpecError
from core.model import PointRobot
from core.parse import parse
from core.printer import format_spec
from core.runtime import Executor, ExecutorOptions
from core.vocabulary import POINT_ROBOT
from sim2d.mcap_log import McapLog, read_log
from sim2d.runner import load_script, run
from sim2d.scenario import load_scenario
from sim2d.session import Session

ROOT = Path(__file__).resolve().parents[1]
LAB_TOML = ROOT / "static" / "scenarios" / "lab.toml"
LAB_SC = load_scenario(LAB_TOML)
LAB = LAB_SC.vocabulary
# the corpus's triggers use the events pick, alarm and go: the fuzzed lab declares them (a scenario's events are
# a closed list; an undeclared one is a located error, tests/test_parse.py)
VOCABS = {"lab": dataclasses.replace(LAB, events=C.EVENTS), "point": POINT_ROBOT}
SPECS = C.spec_texts()
COLLECT = SPECS["collect.stl"]
ALARM = SPECS["alarm.stl"]

TIME_BOUND_S = 5.0
"""Per-input bound on parse's CPU time (thread time, so other load on the machine does not count): a hang
guard, not a speed target (bench/language.py measures speed). The slowest pathological inputs here, 60 KB
operator chains, take ~0.25-0.5 s; 0.5 s was hit once on a busy machine."""
WALL_BOUND_S = 30.0
"""Per-input wall-time bound: a parse that blocked (rather than computed) would show here."""

N_WALK = 2500
N_MUTANTS = 5000
N_RANDOM = 1200
N_TRUNCATIONS = sum(len(t) + 1 for t in SPECS.values())
N_SPECIAL = 2 * len(C.special_inputs())


def _vocab_for(name: str):
    return LAB if name in C.LAB_SPECS else POINT_ROBOT


class Tally:
    def __init__(self):
        self.ok = 0
        self.err = 0
        self.slowest = (0.0, "")

    @property
    def n(self) -> int:
        return self.ok + self.err


def _assert_located(e: SpecError, text: str) -> None:
    assert isinstance(e.message, str) and e.message.strip(), repr(text[:200])
    assert e.line is not None and e.column is not None, (e.message, text[:200])
    assert 1 <= e.line <= text.count("\n") + 1, (e.line, e.message, text[:200])
    assert e.column >= 1, (e.column, e.message)
    assert isinstance(e.format(), str)
    json.dumps(e.to_dict())


def check_parse(text: str, vocab, tally: Tally) -> Spec | None:
    """parse() returns a Spec or raises a located SpecError, within TIME_BOUND_S; nothing else."""
    t0, c0 = time.perf_counter(), time.thread_time()
    spec = None
    try:
        spec = parse(text, vocab)
    except SpecError as e:
        _assert_located(e, text)
        tally.err += 1
    except Exception as e:  # the contract: nothing but SpecError escapes
        pytest.fail(f"{type(e).__name__}: {e} on {text[:300]!r}")
    else:
        assert isinstance(spec, Spec)
        tally.ok += 1
    dt, cpu = time.perf_counter() - t0, time.thread_time() - c0
    if cpu > tally.slowest[0]:
        tally.slowest = (cpu, text[:60])
    assert cpu < TIME_BOUND_S and dt < WALL_BOUND_S, f"parse took {cpu:.3f} s CPU, {dt:.3f} s on {text[:120]!r}"
    if spec is not None and len(text) < 4000:
        assert parse(format_spec(spec), vocab) == spec  # what was accepted prints back to itself
    return spec


# ---------------------------------------------------------------- 1. spec fuzz

def test_spec_fuzz_grammar_walk():
    """The grammar walk under hypothesis (derandomized: the same N_WALK inputs every run)."""
    tally = Tally()

    @settings(max_examples=N_WALK, deadline=None, derandomize=True, database=None,
              suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                     HealthCheck.filter_too_much])
    @given(C.spec_strategy(), st.sampled_from(sorted(VOCABS)))
    def walk(text, vocab):
        check_parse(text, VOCABS[vocab], tally)

    walk()
    assert tally.n >= N_WALK
    assert tally.ok > N_WALK // 20 and tally.err > N_WALK // 20, vars(tally)
    print(f"\ngrammar walk: {tally.n} inputs, {tally.ok} valid, slowest {tally.slowest[0] * 1e3:.1f} ms CPU")


def test_spec_fuzz_mutations():
    rng = random.Random(7)
    tally = Tally()
    names = sorted(SPECS)
    for i in range(N_MUTANTS):
        if i % 5 == 4:
            base, vocab = C.random_spec(rng), rng.choice((LAB, POINT_ROBOT))
        else:
            name = rng.choice(names)
            base, vocab = SPECS[name], _vocab_for(name)
        check_parse(C.mutate(base, rng), vocab, tally)
    assert tally.n == N_MUTANTS
    assert tally.ok > 100 and tally.err > 1000, vars(tally)
    print(f"\nmutations: {tally.n} inputs, {tally.ok} valid, slowest {tally.slowest[0] * 1e3:.1f} ms CPU")


def test_spec_fuzz_truncations_at_every_offset():
    tally = Tally()
    for name, text in SPECS.items():
        vocab = _vocab_for(name)
        for k in range(len(text) + 1):
            check_parse(text[:k], vocab, tally)
        assert parse(text, vocab)  # the whole file is fine
    assert tally.n == N_TRUNCATIONS
    assert tally.ok > 5  # e.g. collect.stl cut after a whole conjunct line
    print(f"\ntruncations: {tally.n} inputs, {tally.ok} valid, slowest {tally.slowest[0] * 1e3:.1f} ms CPU")


def test_spec_fuzz_random_bytes_and_unicode():
    rng = random.Random(11)
    tally = Tally()
    for i in range(N_RANDOM):
        n = rng.randrange(1, 120)
        text = C.random_bytes_text(rng, n) if i % 2 else C.random_unicode(rng, n)
        if i % 3 == 0:  # garbage spliced into a valid spec
            k = rng.randrange(len(ALARM))
            text = ALARM[:k] + text + ALARM[k:]
        check_parse(text, rng.choice((LAB, POINT_ROBOT)), tally)
    assert tally.n == N_RANDOM
    print(f"\nrandom bytes/unicode: {tally.n} inputs, {tally.ok} valid")


ACCEPTED = {"long and chain", "long or chain", "max float", "denormal", "huge finite bound", "negative zero bound",
            "0/0", "1/0", "sqrt(-1)", "(-1)^0.5", "10^400", "crlf"}
"""The named inputs that are valid specs (odd arithmetic is the predicates' business: nan/inf, never raise)."""


@pytest.mark.parametrize("vocab", sorted(VOCABS))
@pytest.mark.parametrize("label,text", C.special_inputs(), ids=[n for n, _ in C.special_inputs()])
def test_spec_fuzz_pathological_inputs(label, text, vocab):
    tally = Tally()
    spec = check_parse(text, VOCABS[vocab], tally)
    if label in ACCEPTED:
        assert spec is not None
    else:
        assert spec is None, f"{label!r} was accepted: {format_spec(spec)[:200]}"


def test_numbers_at_the_edge_are_finite_or_refused():
    """Huge literals either parse to a finite value or are refused; nan/inf never reach a predicate."""
    ok = parse("G[0,1](x < 1.7976931348623157e308)")
    assert math.isfinite(ok.formula.body.right.value)
    for bad in ("G[0,1](x < 1e309)", "G[0,1](x < " + "9" * 400 + ")", "G[0,1](x < nan)", "G[0,1](x < inf)",
                "F[0,1e309](x > 1)"):
        with pytest.raises(SpecError) as e:
            parse(bad)
        assert e.value.line == 1 and e.value.column > 1
    # an unbounded upper end is the one place 'inf' is allowed
    assert parse("F[0,inf](x > 1)").formula.bound.hi == math.inf


def test_spec_fuzz_corpus_is_at_least_10000():
    total = N_WALK + N_MUTANTS + N_TRUNCATIONS + N_RANDOM + N_SPECIAL
    assert total >= 10_000, total


# ---------------------------------------------------------------- 2. the modify path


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
        "followed": ex.followed, "committed": ex._committed, "t": ex.t,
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


# ---------------------------------------------------------------- 3. scenario and script files

MINI = """
name = "mini"
spec = "G(pick -> F[0,30](d_obj < 1))"
[arena]
width = 6.0
height = 4.0
[[walls]]
a = [3.0, 0.0]
b = [3.0, 2.0]
[robot]
x = 5.0
y = 3.0
[entities.obj1]
kind = "object"
x = 1.0
y = 1.0
z = 0.4
[entities.cone1]
kind = "cone"
x = 4.0
y = 1.0
[vocabulary]
events = ["pick"]
[vocabulary.lets]
d_obj = "dist(obj1)"
"""


_NO_WALLS = ("[[walls]]\na = [3.0, 0.0]\nb = [3.0, 2.0]\n", "")


@pytest.mark.parametrize("old,new,key,problem", [
    # (tests/test_scenario.py has entity x missing/str/nan, entity in a wall, unknown kind, ...; these are the rest)
    ("[robot]\nx = 5.0", "[robot]\nx = nan", "robot.x", "finite"),
    ("[robot]\nx = 5.0", "[robot]\nx = inf", "robot.x", "finite"),
    ("[robot]\nx = 5.0", "[robot]\nx = 5.0\ntheta = -inf", "robot.theta", "finite"),
    ("[robot]\nx = 5.0\ny = 3.0", "[robot]\ny = 3.0", "robot.x", "missing key"),
    ("[robot]\nx = 5.0", "[robot]\nx = true", "robot.x", "expected a number"),
    ("[robot]\nx = 5.0", "[robot]\nx = [5.0]", "robot.x", "expected a number"),
    ("a = [3.0, 0.0]", "a = [nan, 0.0]", "walls[0].a", "finite"),
    ("a = [3.0, 0.0]", "a = [3.0, inf]", "walls[0].a", "finite"),
    ("a = [3.0, 0.0]", 'a = ["3", 0.0]', "walls[0].a", "expected [x, y]"),
    ("b = [3.0, 2.0]", "b = [3.0, 2.0]\nthickness = nan", "walls[0].thickness", "finite"),
    ("b = [3.0, 2.0]", "b = [3.0, 2.0]\nthickness = 0", "walls[0].thickness", "positive"),
    ("b = [3.0, 2.0]", "b = [30.0, 2.0]", "walls[0].b", "outside the arena"),
    ((_NO_WALLS, ('name = "mini"', 'name = "mini"\nwalls = 3')), None, "walls", "array of tables"),
    ((_NO_WALLS, ('name = "mini"', 'name = "mini"\nwalls = [1, 2]')), None, "walls[0]", "expected a table"),
    ((("[arena]\nwidth = 6.0\nheight = 4.0\n", ""), ('name = "mini"', 'name = "mini"\narena = 6')), None,
     "arena", "expected a table"),
    ("height = 4.0", "height = nan", "arena.height", "finite"),
    ("height = 4.0", 'height = "4"', "arena.height", "expected a number"),
    ("z = 0.4", "z = nan", "entities.obj1.z", "finite"),
    ("y = 1.0\nz = 0.4", "y = inf\nz = 0.4", "entities.obj1.y", "finite"),
    ("z = 0.4", "z = 0.4\nradius = nan", "entities.obj1.radius", "finite"),
    ("z = 0.4", "z = 0.4\nradius = 0", "entities.obj1.radius", "positive"),
    ("z = 0.4", "z = 0.4\nheight = nan", "entities.obj1.height", "finite"),
    ("z = 0.4", "z = 0.4\ncolour = 'red'", "entities.obj1.colour", "unknown key"),
    ('kind = "object"', "kind = 3", "entities.obj1.kind", "expected a string"),
    ('kind = "object"\nx = 1.0', 'x = 1.0', "entities.obj1.kind", "missing key"),
    ('kind = "object"', 'kind = "Object"', "entities.obj1.kind", "unknown kind"),
    ('kind = "object"', 'kind = "rоbot"', "entities.obj1.kind", "unknown kind"),  # Cyrillic o
    ("x = 1.0\ny = 1.0\nz = 0.4", "x = 2.95\ny = 1.0\nz = 0.4", "entities.obj1", "inside walls[0]"),
    ("x = 4.0\ny = 1.0", "x = 4.9\ny = 2.9", "entities.cone1", "overlaps the robot"),
    ("[entities.obj1]", "[entities.x]", "entities.x", "not a state name"),
    ("[entities.obj1]", '[entities."obj 1"]', "entities.obj 1", "identifiers"),
    ("[entities.obj1]", "[entities.robot]", "entities.robot", "identifiers"),
    ('[entities.obj1]\nkind = "object"\nx = 1.0\ny = 1.0\nz = 0.4', "[entities]\nobj1 = 3",
     "entities.obj1", "expected a table"),
    ('events = ["pick"]', 'events = ["pick", "not an id"]', "vocabulary.events", "list of event names"),
    ('events = ["pick"]', 'events = ["pick", 3]', "vocabulary.events", "list of event names"),
    ('events = ["pick"]', 'events = ["pick"]\nbuttons = 1', "vocabulary.buttons", "unknown key"),
    ('d_obj = "dist(obj1)"', 'd_obj = "a"\na = "d_obj"', "vocabulary.lets", "refers to itself"),
    ('d_obj = "dist(obj1)"', 'd_obj = "dist(оbj1)"', "vocabulary.lets.d_obj", "bad expression"),
    ('d_obj = "dist(obj1)"', 'x = "dist(obj1)"', "vocabulary.lets.x", "let name"),
    ('d_obj = "dist(obj1)"', 'd_obj = "nan"', "vocabulary.lets.d_obj", "bad expression"),
    ('d_obj = "dist(obj1)"', 'd_obj = "  "', "vocabulary.lets.d_obj", "expression as text"),
    ('name = "mini"', "name = 3", "name", "expected a string"),
    ('name = "mini"', 'name = "mini"\nextends = 3', "extends", "file name"),
    ('name = "mini"', 'name = "mini"\nextends = "nope.toml"', "nope.toml", "no such scenario file"),
    ('spec = "G(pick -> F[0,30](d_obj < 1))"', "spec = 3", "spec", "expected a string"),
])
def test_scenario_errors_name_file_key_and_problem(tmp_path, old, new, key, problem):
    text = MINI
    for a, b in old if isinstance(old, tuple) else [(old, new)]:
        assert a in text, a
        text = text.replace(a, b, 1)
    p = tmp_path / "s.toml"
    p.write_text(text, encoding="utf-8")
    with pytest.raises(RetaskError) as e:
        load_scenario(p)
    msg = e.value.message
    assert str(tmp_path) in msg and key in msg and problem in msg, msg


def test_scenario_files_that_are_not_text(tmp_path):
    for name, data in [("bin.toml", bytes(range(256))), ("empty.toml", b""), ("nul.toml", b"\x00" * 64),
                       ("bom.toml", b"\xef\xbb\xbf" + MINI.encode()), ("latin1.toml", MINI.encode() + b"#\xe9\n")]:
        p = tmp_path / name
        p.write_bytes(data)
        with pytest.raises(RetaskError) as e:
            load_scenario(p)
        assert str(p) in e.value.message, e.value.message
    with pytest.raises(RetaskError, match="cannot read|no such"):
        load_scenario(tmp_path)  # a directory


def test_scenario_with_a_bad_spec_is_a_located_spec_error(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text(MINI.replace("d_obj < 1", "d_obj < nan"), encoding="utf-8")
    sc = load_scenario(p)  # the spec is parsed by the Session, with the scenario named as its source
    with pytest.raises(SpecError) as e:
        Session(sc)
    assert e.value.line == 1 and e.value.column is not None and str(p) in e.value.source


def test_scenario_mutation_fuzz(tmp_path):
    """Random edits of lab.toml: load_scenario and a Session on the result raise only RetaskError."""
    rng = random.Random(13)
    base = LAB_TOML.read_text(encoding="utf-8").replace('spec_file = "../specs/collect.stl"',
                                                         f"spec = {json.dumps(COLLECT)}")
    lines = base.splitlines()
    loaded = refused = 0
    for i in range(250):
        ls = list(lines)
        for _ in range(1 + rng.randrange(3)):
            k = rng.randrange(len(ls))
            op = rng.randrange(5)
            if op == 0:
                del ls[k]
            elif op == 1:
                ls[k] = ls[k].replace("=", "= nan #", 1) if "=" in ls[k] else ls[k] + " = 1"
            elif op == 2:
                ls[k] = C.mutate(ls[k], rng)
            elif op == 3:
                ls.insert(k, ls[rng.randrange(len(ls))])
            else:
                ls[k] = ls[k].replace("0", rng.choice(("-1", "99", "1e9", "inf", '"0"')), 1)
        p = tmp_path / f"m{i}.toml"
        p.write_text("\n".join(ls), encoding="utf-8", errors="surrogatepass")
        try:
            sc = load_scenario(p)
            s = Session(sc)
            s.step(3)
            loaded += 1
        except (RetaskError, SpecError) as e:
            refused += 1
            assert str(p) in e.message or isinstance(e, SpecError) or e.kind in ("runstop",), e.message
        except Exception as e:
            pytest.fail(f"{type(e).__name__}: {e}\n---\n" + "\n".join(ls))
    assert loaded > 20 and refused > 50, (loaded, refused)
    print(f"\nscenario fuzz: {loaded} loaded and ran, {refused} refused")


@pytest.mark.parametrize("text,where", [
    # (tests/test_runner.py has t missing/negative, two kinds, bad value, bad move, until, unknown keys)
    ("action = 3", "action: expected [[action]]"),
    ("[[action]]\nt = nan\nevent = 'pick'", "action[0].t: expected a finite number"),
    ("[[action]]\nt = inf\nevent = 'pick'", "action[0].t: expected a finite number"),
    ("[[action]]\nt = '1'\nevent = 'pick'", "action[0].t: expected a finite number"),
    ("[[action]]\nt = 1\nevent = 3", "action[0].event: expected"),
    ("[[action]]\nt = 1\nevent = {name = 'pick', colour = 1}", "action[0].event: expected"),
    ("[[action]]\nt = 1\nmodify = 3", "action[0].modify: expected spec text"),
    ("[[action]]\nt = 1\nmodify = '   '", "action[0].modify: expected spec text"),
    ("[[action]]\nt = 1\nmove = {entity = 'dep2', x = nan, y = 1}", "action[0].move.x: expected a finite"),
    ("[[action]]\nt = 1\nmove = {entity = 3, x = 1, y = 1}", "action[0].move: expected"),
    ("[[action]]\nt = 1\nmove = 'dep2'", "action[0].move: expected"),
    ("[[action]]\nt = 1", "action[0]: expected exactly one of event, modify, move"),
    ("[[action]]\nt = 1\nevent = 'pick'\n[[action]]\nt = 2\nteleport = 'robot'", "action[1].teleport"),
    ("until = nan", "until: expected a finite number"),
    ("until = 1e9", "until: expected 0 < until"),
    ("robot = 3", "robot: expected a table"),
    ("robot = {x = nan}", "robot.x: expected a finite number"),
    ("robot = {x = 'a'}", "robot.x: expected a finite number"),
    ("action = [1, 2]", "action[0]: expected a table"),
])
def test_script_errors_name_file_and_key(tmp_path, text, where):
    p = tmp_path / "s.toml"
    p.write_text(text, encoding="utf-8")
    with pytest.raises(RetaskError) as e:
        load_script(p)
    assert str(p) in e.value.message and where in e.value.message, e.value.message


def test_script_with_bad_actions_runs_on_and_names_each(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text("\n".join([
        "until = 2.0",
        "[[action]]\nt = 0.2\nevent = 'nope'",
        "[[action]]\nt = 0.3\nmodify = 'G(pick -> F[0,30](d_obj < ))'",
        "[[action]]\nt = 0.4\nmove = {entity = 'obj9', x = 1.0, y = 1.0}",
        "[[action]]\nt = 0.5\nmove = {entity = 'robot', x = 1.0, y = 1.0}",
        "[[action]]\nt = 0.6\nmodify = 'F[0,9](x > 2)'",
        "[[action]]\nt = 0.7\nevent = 'pick'",
        "[[action]]\nt = 0.8\nmodify = '& G[0,100](dist(cone1) > 0.3)'",
    ]), encoding="utf-8")
    sm = run(str(LAB_TOML), script=p)
    errs = {e["action"]: e for e in sm["action_errors"]}
    assert sorted(errs) == [0, 1, 2, 3, 4], errs
    assert "unknown event" in errs[0]["error"]
    assert errs[1]["kind"] == "spec" and ":1:" in errs[1]["error"]
    assert "obj9" in errs[2]["error"] and "robot" in errs[3]["error"]
    assert errs[4]["kind"] == "mismatch"
    assert [m["text"] for m in sm["modifications"]] == ["& G[0,100](dist(cone1) > 0.3)"]
    assert sm["final"]["t"] == pytest.approx(2.05) and sm["runstop"] is None


def test_script_mutation_fuzz(tmp_path):
    rng = random.Random(17)
    base = (ROOT / "static" / "scripts" / "demo3.toml").read_text(encoding="utf-8")
    ok = bad = ran = 0
    for i in range(300):
        p = tmp_path / f"m{i}.toml"
        p.write_text(C.mutate(base, rng, 1 + rng.randrange(3)), encoding="utf-8", errors="surrogatepass")
        try:
            sc = load_script(p)
            ok += 1
        except RetaskError as e:
            bad += 1
            assert str(p) in e.message, e.message
            continue
        except Exception as e:
            pytest.fail(f"{type(e).__name__}: {e}\n---\n{p.read_text(errors='replace')}")
        if ran < 8:  # a few of the loadable ones really run (bad actions become action errors)
            ran += 1
            try:
                run(str(LAB_TOML), script=sc, until=1.0)
            except RetaskError as e:  # e.g. a robot start the scenario refuses
                assert e.message
    assert ok > 50 and bad > 20, (ok, bad)
    print(f"\nscript fuzz: {ok} loaded ({ran} ran), {bad} refused")


# ---------------------------------------------------------------- 4. faults


def _nan_entity(s):
    s.world.entities_["obj1"].x = math.nan


def _nan_arm(s):
    s.world.d = math.nan


def _inf_heading(s):
    s.world.body.angle = math.inf


def _nan_gripper(s):
    s.world.beta = math.nan


def _left_arena(s):
    s.world.body.position = (40.0, 3.0)


@pytest.mark.parametrize("fault,reason", [
    (_nan_entity, "NaN"), (_nan_arm, "NaN"), (_inf_heading, "NaN"), (_nan_gripper, "NaN"),
    (_left_arena, "left the arena"),
])
def test_simulator_fault_is_a_runstop_with_its_reason(tmp_path, fault, reason):
    log_path = tmp_path / "fault.mcap"
    log = McapLog(log_path)
    s = Session(LAB_SC, log=log)
    s.event("pick")
    s.step(10)
    fault(s)
    with pytest.raises(RetaskError) as e:
        s.step()
    assert e.value.kind == "runstop" and reason in e.value.message, e.value.message
    tel = s.telemetry()
    assert tel["stopped"] and reason in tel["stopped"]
    json.dumps(tel, allow_nan=False)  # the non-finite state does not poison the telemetry
    with pytest.raises(RetaskError) as e2:
        s.step()  # it stays stopped, with the reason, until reset
    assert e2.value.kind == "runstop" and reason in e2.value.message
    log.close()
    stops = [w for w in read_log(log_path)["/warning"] if w["kind"] == "runstop"]
    assert len(stops) == 1 and reason in stops[0]["text"]  # logged once, not silently
    s.reset()
    s.step(3)
    assert s.stopped is None


def test_qp_solver_error_holds_the_robot_and_the_session_goes_on(tmp_path, monkeypatch):
    import core.control as control

    log_path = tmp_path / "qp.mcap"
    log = McapLog(log_path)
    s = Session(LAB_SC, log=log)
    s.event("pick")
    r = s.step(20)
    assert np.abs(r.u).max() > 0.05

    def boom(self, *a, **k):
        raise ValueError("OSQP: problem data validation")

    monkeypatch.setattr(control._Solver, "solve", boom)
    x0 = s.world.state()
    for _ in range(10):
        r = s.step()
        assert np.array_equal(r.u, np.zeros(6)) and r.qp_status.startswith("error")
        assert any(w.kind == "solver" and "problem data validation" in w.text for w in r.warnings)
    assert np.allclose(s.world.state()[:3], x0[:3], atol=0.02)  # held (still) rather than driven blind
    monkeypatch.undo()
    r = s.step(5)
    assert np.abs(r.u).max() > 0.05 and not any(w.kind == "solver" for w in r.warnings)
    log.close()
    assert len([w for w in read_log(log_path)["/warning"] if w["kind"] == "solver"]) == 1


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


@pytest.mark.parametrize("spec", ["G(pick -> F[0,5](obj1.x > 100))", "G(pick -> F[0,5](1 < 0))"])
def test_what_if_on_a_predicate_the_robot_cannot_change(spec):
    """Found by the modify fuzz: the what-if warning's suggested bound was ceil(inf) -> OverflowError out of
    Executor.step. Now: a warning without a suggestion, and the loop goes on."""
    s = Session(LAB_SC, spec)
    r = s.step(3)
    w = [w for w in r.warnings if w.kind == "what-if"]
    assert w and "inf s" in w[0].text and w[0].suggestion is None
    s.modify("& G(pick -> F[0,5](dist(cone1) < -1))")  # the same through a modification
    s.step(3)
    json.dumps(s.telemetry(), allow_nan=False)
