"""core.automata against Spot itself: cube compilation vs BDD evaluation, hand-checked distances and
reachability, product languages vs direct translation, components stepped in lock step (the runtime's implicit
product) vs Spot's explicit product, cache and budget behaviour."""

from __future__ import annotations

import itertools
import random
import threading
import time

import pytest
import spot
from conftest import wait_until
from spot import buddy

from core import automata as A
from core.automata import UNREACHABLE, Automaton, RetaskError

FORMULAS = [
    "G(a -> F p)",
    "G((a & b) -> (F p & F q))",
    "G(a -> (q U r))",
    "F p & G !q",
    "GF a & GF b",
    "FG p",  # no deterministic Büchi automaton: exercises state sets
    "F(p & F q)",
    "(a U b) | G(c -> X d)",
]


def valuation_bdd(aut: Automaton, true: set[str]):
    """The full valuation as a BDD, built independently of the cube compiler."""
    d = aut.twa.get_dict()
    v = buddy.bddtrue
    for ap in aut.twa.ap():
        var = d.varnum(ap)
        v &= buddy.bdd_ithvar(var) if str(ap) in true else buddy.bdd_nithvar(var)
    return v


def spot_successors(aut: Automaton, states, true: set[str]) -> frozenset[int]:
    v = valuation_bdd(aut, true)
    return frozenset(e.dst for s in states for e in aut.twa.out(s) if buddy.bdd_implies(v, e.cond))


def all_valuations(aps):
    for bits in itertools.product((False, True), repeat=len(aps)):
        yield {a for a, b in zip(aps, bits, strict=True) if b}


# -- cube compilation ---------------------------------------------------------------------------------
@pytest.mark.parametrize("ltl", FORMULAS)
def test_step_agrees_with_bdd_labels(ltl):
    aut = A.translate(ltl)
    assert aut.num_states == aut.twa.num_states()
    assert aut.num_edges == aut.twa.num_edges()
    for s in range(aut.num_states):
        for true in all_valuations(aut.aps):
            m = aut.mask(true | {"unrelated"})
            assert aut.step({s}, m) == spot_successors(aut, {s}, true), (ltl, s, true)
            assert frozenset(e.dst for e in aut.enabled(s, m)) == spot_successors(aut, {s}, true)
    rng = random.Random(1)
    states = frozenset({aut.initial})
    for _ in range(200):
        true = {a for a in aut.aps if rng.random() < 0.5}
        nxt = aut.step(states, aut.mask(true))
        assert nxt == spot_successors(aut, states, true)
        states = nxt or frozenset({aut.initial})


@pytest.mark.parametrize("ltl", FORMULAS)
def test_cubes_cover_exactly_each_label(ltl):
    """Each Spot edge's cubes, ORed back into a BDD, are its label; acc follows the Büchi mark."""
    aut = A.translate(ltl)
    d = aut.twa.get_dict()
    var = [d.varnum(ap) for ap in aut.twa.ap()]
    by_key: dict[tuple[int, int, bool], object] = {}
    for e in aut.edges():
        cube = buddy.bddtrue
        for i, v in enumerate(var):
            if e.pos >> i & 1:
                cube &= buddy.bdd_ithvar(v)
            if e.neg >> i & 1:
                cube &= buddy.bdd_nithvar(v)
        assert e.pos & e.neg == 0
        by_key[e.src, e.dst, e.acc] = by_key.get((e.src, e.dst, e.acc), buddy.bddfalse) | cube
    spot_keys: dict[tuple[int, int, bool], object] = {}
    for s in range(aut.num_states):
        for e in aut.twa.out(s):
            k = (s, e.dst, bool(e.acc))
            spot_keys[k] = spot_keys.get(k, buddy.bddfalse) | e.cond
    assert by_key.keys() == spot_keys.keys()
    for k, cond in spot_keys.items():
        assert by_key[k] == cond, (ltl, k)


def test_true_label_is_empty_cube():
    aut = A.translate("F p")
    (done,) = [s for s in range(aut.num_states) if aut.distance(s) == 1]
    (e,) = aut.edges_from(done)
    assert (e.pos, e.neg, e.acc, e.dst) == (0, 0, True, done)


@pytest.mark.parametrize("ltl", FORMULAS[:4])
def test_consistent_is_some_completion_enables(ltl):
    """consistent(s, known, values) == edges that some valuation of the unknown propositions enables."""
    aut = A.translate(ltl)
    n = len(aut.aps)
    rng = random.Random(5)
    for s in range(aut.num_states):
        for _ in range(20):
            known = rng.getrandbits(n)
            values = rng.getrandbits(n)
            free = [1 << i for i in range(n) if not known >> i & 1]
            some = set()
            for bits in itertools.product((0, 1), repeat=len(free)):
                full = (values & known) | sum(b for b, on in zip(free, bits, strict=True) if on)
                some |= set(aut.enabled(s, full))
            assert set(aut.consistent(s, known, values)) == some


def test_mask_accepts_mapping_and_names():
    aut = A.translate("G((a & b) -> (F p & F q))")
    assert aut.mask({"a", "q", "zzz"}) == aut.mask({"a": True, "q": True, "b": False})
    assert aut.names(aut.mask({"a", "q"})) == {"a", "q"}
    assert aut.mask([]) == 0


# -- distance and reachability, hand-checked ------------------------------------------------------------
def _state_where(aut: Automaton, pred):
    (s,) = [s for s in range(aut.num_states) if pred(aut.edges_from(s))]
    return s


def test_distance_response():
    # G(alarm -> F p): an idle state (every edge accepting unless alarm & !p) and a waiting state whose
    # only accepting edge needs p.
    aut = A.translate("G(alarm -> F p)")
    assert aut.num_states == 2
    p, alarm = aut.mask({"p"}), aut.mask({"alarm"})
    waiting = _state_where(aut, lambda es: all((e.pos & p) for e in es if e.acc))
    idle = 1 - waiting
    assert aut.initial == idle
    assert aut.distance(idle) == 1 and aut.distance(waiting) == 1
    assert aut.step({idle}, alarm) == {waiting}
    assert aut.step({waiting}, alarm) == {waiting}
    assert aut.step({waiting}, p) == {idle}
    (via_p,) = [e for e in aut.edges_from(waiting) if e.acc]
    assert aut.distance_via(via_p) == 1
    (stay,) = [e for e in aut.edges_from(waiting) if not e.acc]
    assert aut.distance_via(stay) == 2
    assert aut.reachable({waiting}) == {idle, waiting}
    assert aut.reachable_aps({waiting}) == {"alarm", "p"}


def test_distance_sequence_and_reachable_aps():
    # F(p & F q): wait-p --p&!q--> wait-q --q--> done (accepting self-loop); p&q jumps straight to done.
    aut = A.translate("F(p & F q)")
    assert aut.num_states == 3
    done = _state_where(aut, lambda es: len(es) == 1 and es[0].pos == es[0].neg == 0)
    start = aut.initial
    wait_q = ({0, 1, 2} - {done, start}).pop()
    assert [aut.distance(s) for s in (start, wait_q, done)] == [2, 2, 1]
    assert aut.step({start}, aut.mask({"p"})) == {wait_q}
    assert aut.step({start}, aut.mask({"p", "q"})) == {done}
    assert aut.reachable({start}) == {start, wait_q, done}
    assert aut.reachable({wait_q}) == {wait_q, done}
    assert aut.reachable({done}) == {done}
    assert aut.reachable_aps({start}) == {"p", "q"}
    assert aut.reachable_aps({wait_q}) == {"q"}  # p is already satisfied: modifyProp's "no longer relevant"
    assert aut.reachable_aps({done}) == frozenset()
    assert aut.reachable_literals({wait_q}) == {"q", "!q"}
    assert aut.reachable_mask({wait_q}) == aut.mask({"q"}) and aut.reachable_mask({start}) == aut.mask({"p", "q"})
    assert aut.reachable_mask({done}) == 0


def test_accepting_edge_off_cycle_does_not_count():
    # Hand-written: 0 --acc--> 1 is accepting but on no cycle; 1 loops without the mark; 2 -> 3 <-> 3 acc.
    hoa = """HOA: v1
States: 4
Start: 0
AP: 1 "a"
acc-name: Buchi
Acceptance: 1 Inf(0)
--BODY--
State: 0
[0] 1 {0}
[!0] 2
State: 1
[t] 1
State: 2
[t] 3
State: 3
[0] 3 {0}
[!0] 3
--END--
"""
    aut = A.from_hoa(hoa)
    assert [aut.distance(s) for s in range(4)] == [3, UNREACHABLE, 2, 1]
    assert aut.min_distance({0, 1}) == 3
    assert aut.min_distance(()) == UNREACHABLE
    assert aut.reachable({2}) == {2, 3}
    assert aut.reachable_aps({2}) == {"a"} and aut.reachable_aps({1}) == frozenset()
    (e01,) = [e for e in aut.edges_from(0) if e.dst == 1]
    assert e01.acc and not aut.is_accepting_cycle_edge(e01) and aut.distance_via(e01) == UNREACHABLE


def test_distance_is_min_over_edges_and_bfs_consistent():
    for ltl in FORMULAS:
        aut = A.translate(ltl)
        for s in range(aut.num_states):
            vias = [aut.distance_via(e) for e in aut.edges_from(s)]
            assert aut.distance(s) == min(vias, default=UNREACHABLE), (ltl, s)


def test_unsatisfiable_has_no_accepting_cycle():
    aut = A.translate("F p & G !p")
    assert all(aut.distance(s) == UNREACHABLE for s in range(aut.num_states))


# -- products -------------------------------------------------------------------------------------------
PAIRS = [
    ("G(alarm -> F p)", "G(q -> F r)"),
    ("G(a -> F p)", "G(a -> F q)"),  # shared trigger
    ("GF a", "GF b"),
    ("F(p & F q)", "G !r"),
    ("G(a -> (q U r))", "FG p"),
    ("F p", "G !p"),  # empty product
]


@pytest.mark.parametrize(("f", "g"), PAIRS)
def test_product_language_is_conjunction(f, g):
    a, b = A.translate(f), A.translate(g)
    p = A.product(a, b)
    assert A.are_equivalent(p, A.translate(f"({f}) & ({g})"))
    assert set(p.aps) == set(a.aps) | set(b.aps)
    assert p.pairs is not None and len(p.pairs) == p.num_states
    assert p.pairs[p.initial] == (a.initial, b.initial)
    # Spot's union product has Inf(0) | Inf(1) acceptance, which the Automaton brings to one Büchi set
    o = Automaton(spot.product_or(a.twa, b.twa))
    assert o.num_sets == 1 and A.are_equivalent(o, A.translate(f"({f}) | ({g})"))


@pytest.mark.parametrize(("f", "g"), PAIRS[:5])
def test_product_pairs_follow_components(f, g):
    """Stepping the product and projecting through .pairs gives the components' own steps."""
    a, b = A.translate(f), A.translate(g)
    p = A.product(a, b)
    rng = random.Random(7)
    names = sorted(set(p.aps))
    for _ in range(20):
        ps, sa, sb = frozenset({p.initial}), frozenset({a.initial}), frozenset({b.initial})
        for _ in range(15):
            true = {n for n in names if rng.random() < 0.5}
            ps, sa, sb = p.step(ps, p.mask(true)), a.step(sa, a.mask(true)), b.step(sb, b.mask(true))
            if not sa or not sb:  # one component blocks: so does the product
                assert not ps
                break
            assert {p.pairs[s] for s in ps} == {(x, y) for x in sa for y in sb}


def test_product_from_non_initial_state():
    a = A.translate("F(p & F q)")
    b = A.translate("G(alarm -> F r)")
    wait_q = next(iter(a.step({a.initial}, a.mask({"p"}))))
    assert wait_q != a.initial
    p = A.product(a, b, a_state=wait_q)
    assert p.pairs[p.initial] == (wait_q, b.initial)
    # from "waiting for q", a's remaining language is F q
    assert A.are_equivalent(p, A.translate("F q & G(alarm -> F r)"))
    assert not A.are_equivalent(p, A.product(a, b))
    # and b started in its waiting state: r is owed
    b_wait = next(iter(b.step({b.initial}, b.mask({"alarm"}))))
    p2 = A.product(a, b, wait_q, b_wait)
    assert A.are_equivalent(p2, A.translate("F q & F r & G(alarm -> F r)"))


def test_product_differing_alphabets_and_bad_state():
    a, b = A.translate("G(x -> F y)"), A.translate("GF z")
    p = A.product(a, b)
    assert set(p.aps) == {"x", "y", "z"}
    word = A.exclusive_word(p, a)
    assert word is not None and "z" in word
    assert A.exclusive_word(p, A.translate("G(x -> F y) & GF z")) is None
    with pytest.raises(RetaskError) as ei:
        A.product(a, b, a_state=99)
    assert ei.value.kind == "automaton"


def test_exclusive_word_names_the_difference():
    old, new = A.translate("G(a -> F p)"), A.translate("G(a -> F p) | G(b -> F q)")
    w = A.exclusive_word(old, new)
    assert w is not None
    lasso = spot.parse_word(w, old.twa.get_dict()).as_automaton()
    assert new.twa.intersects(lasso) and not old.twa.intersects(lasso)


def test_generalised_product_distance_and_degeneralisation():
    a, b = A.translate("G(e1 -> F p1)"), A.translate("G(e2 -> F p2)")
    p = A.product(a, b)
    assert p.num_sets == 2 and a.num_sets == 1
    for s in range(p.num_states):
        sa, sb = p.pairs[s]
        assert p.distance(s) == a.distance(sa) + b.distance(sb)
        assert [p.set_distance(j, s) for j in range(2)] == [a.distance(sa), b.distance(sb)]
        vias = [p.distance_via(e) for e in p.edges_from(s)]
        assert min(vias) == p.distance(s) and all(v >= p.distance(s) for v in vias)
        assert p.is_accepting_scc(s)
    # an edge carrying both sets is the only kind with acc=True
    assert all(e.acc == (e.marks == 0b11) for e in p.edges())


def test_generalised_scc_must_meet_every_set():
    # SCC {0} loops with set 0 only (not accepting); SCC {2} has both sets.
    hoa = """HOA: v1
States: 3
Start: 0
AP: 1 "a"
Acceptance: 2 Inf(0)&Inf(1)
--BODY--
State: 0
[t] 0 {0}
[t] 1
State: 1
[t] 2
State: 2
[0] 2 {0}
[!0] 2 {1}
--END--
"""
    aut = A.from_hoa(hoa)
    assert aut.num_sets == 2
    assert [aut.is_accepting_scc(s) for s in range(3)] == [False, False, True]
    assert [aut.set_distance(0, s) for s in range(3)] == [3, 2, 1]
    assert [aut.distance(s) for s in range(3)] == [6, 4, 2]
    (loop0,) = [e for e in aut.edges_from(0) if e.dst == 0]
    assert not loop0.acc and aut.distance_via(loop0) == 8  # (1 + 3) + (1 + 3): not progress for set 0
    assert not any(aut.is_accepting_cycle_edge(e) for e in aut.edges())  # no single edge carries both


def test_t_acceptance_and_fin_acceptance():
    t_hoa = """HOA: v1
States: 2
Start: 0
AP: 1 "a"
Acceptance: 0 t
--BODY--
State: 0
[0] 1
State: 1
[t] 1
--END--
"""
    aut = A.from_hoa(t_hoa)
    assert [aut.distance(s) for s in range(2)] == [2, 1]
    assert all(e.acc for e in aut.edges())
    cobuchi = """HOA: v1
States: 1
Start: 0
AP: 1 "a"
Acceptance: 1 Fin(0)
--BODY--
State: 0
[0] 0
[!0] 0 {0}
--END--
"""
    fg = A.from_hoa(cobuchi)  # Fin is brought to generalised Büchi by Spot on construction
    assert A.are_equivalent(fg, A.translate("FG a"))
    assert fg.min_distance(range(fg.num_states)) < UNREACHABLE


def test_hoa_round_trip():
    for ltl in FORMULAS:
        a = A.translate(ltl)
        b = A.from_hoa(a.hoa())
        assert A.are_equivalent(a, b) and b.num_states == a.num_states
    with pytest.raises(RetaskError):
        A.from_hoa("HOA: v1\nnonsense")


# -- components in lock step (the runtime's implicit product) -------------------------------------------
def _lock_step(comps, state, true) -> tuple[frozenset[int], ...]:
    return tuple(c.step(s, c.mask(true)) for c, s in zip(comps, state, strict=True))


def _lock_distance(comps, state) -> int:
    ds = [c.min_distance(s) for c, s in zip(comps, state, strict=True)]
    return UNREACHABLE if max(ds) >= UNREACHABLE else sum(ds)


def _explicit(comps) -> tuple[Automaton, list[tuple[int, ...]]]:
    """Spot's explicit product of the components, with each state's k-tuple of component states."""
    p, flat = comps[0], [(s,) for s in range(comps[0].num_states)]
    for c in comps[1:]:
        p = A.product(p, c)
        flat = [(*flat[left], right) for left, right in p.pairs]
    return p, flat


def _lasso_accepts_lock_step(comps, prefix, cycle) -> bool:
    """Acceptance of prefix.cycle^ω by deterministic components run separately."""
    state = tuple(frozenset((c.initial,)) for c in comps)
    for true in prefix:
        state = _lock_step(comps, state, true)
    for c, s in zip(comps, state, strict=True):
        if not s:
            return False
        (s,) = s
        seen: dict[int, int] = {}
        accs: list[bool] = []
        while s not in seen:
            seen[s] = len(accs)
            hit = False
            for true in cycle:
                es = c.enabled(s, c.mask(true))
                if not es:
                    return False
                hit |= any(e.acc for e in es)
                s = es[0].dst
            accs.append(hit)
        if not any(accs[seen[s]:]):
            return False
    return True


def _word_text(valuations, names) -> str:
    return "; ".join(" & ".join(n if n in v else "!" + n for n in names) for v in valuations)


@pytest.mark.parametrize(
    "ltls",
    [
        ("G(e1 -> F p1)", "G(e2 -> F p2)"),
        ("G(e1 -> F p1)", "G(e2 -> F p2)", "G(e3 -> F p3)"),
        ("G(a -> F p)", "G(a -> (q U r))"),
        ("GF a", "G(b -> F c)", "F(p & F q)"),
    ],
)
def test_lock_step_components_match_explicit_product(ltls):
    comps = tuple(A.translate(f) for f in ltls)
    assert all(c.twa.is_deterministic() for c in comps)
    ex, flat = _explicit(comps)
    assert A.are_equivalent(ex, A.translate(" & ".join(f"({f})" for f in ltls)))
    names = sorted(set().union(*(c.aps for c in comps)))
    assert set(names) == set(ex.aps)
    initial = tuple(frozenset((c.initial,)) for c in comps)
    assert flat[ex.initial] == tuple(c.initial for c in comps)
    rng = random.Random(3)
    # 1. lock-step state evolution: the explicit state's tuple is the components' states
    for _ in range(30):
        state, es = initial, frozenset({ex.initial})
        for _ in range(20):
            true = {n for n in names if rng.random() < 0.4}
            state, es = _lock_step(comps, state, true), ex.step(es, ex.mask(true))
            if not all(state):  # a component blocked (q U r violated): the explicit product blocks too
                assert not es
                break
            assert len(es) == 1
            assert flat[next(iter(es))] == tuple(next(iter(s)) for s in state)
            assert (_lock_distance(comps, state) == UNREACHABLE) == (ex.min_distance(es) == UNREACHABLE)
    # distance: with one acceptance set per component, the explicit product's sum of per-set distances is
    # the sum of component distances, state by state
    if ex.num_sets == len(comps):
        for s in range(ex.num_states):
            assert ex.distance(s) == _lock_distance(comps, tuple(frozenset({x}) for x in flat[s])), s
    # 2. acceptance of random lasso words agrees with Spot on the explicit product
    for _ in range(60):
        prefix = [{n for n in names if rng.random() < 0.4} for _ in range(rng.randint(0, 4))]
        cycle = [{n for n in names if rng.random() < 0.4} for _ in range(rng.randint(1, 4))]
        text = "".join(_word_text([v], names) + "; " for v in prefix) + f"cycle{{{_word_text(cycle, names)}}}"
        word = spot.parse_word(text, ex.twa.get_dict()).as_automaton()
        assert _lasso_accepts_lock_step(comps, prefix, cycle) == ex.twa.intersects(word), text


# -- cache and budget ----------------------------------------------------------------------------------
def test_cache_identity_and_normalisation():
    ltl = "G(cache_e -> F cache_p)"
    before = A.cache_info()["misses"]
    a = A.translate(ltl)
    assert A.translate(ltl) is a
    assert A.translate("G (cache_e->F cache_p)") is a  # same formula after Spot's normalisation
    assert A.cache_info()["misses"] == before + 1  # translated once (speed: bench/scale.py)


def test_cache_translates_once_across_threads():
    ltl = "G(thr_a -> F thr_b) & G(thr_c -> F thr_d) & G(thr_e -> F thr_f)"
    before = A.cache_info()["misses"]
    got: list[Automaton] = []
    threads = [threading.Thread(target=lambda: got.append(A.translate(ltl))) for _ in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(got) == 8 and all(g is got[0] for g in got)
    assert A.cache_info()["misses"] == before + 1


def test_parse_error_kind():
    with pytest.raises(RetaskError) as ei:
        A.translate("G(a -> ")
    assert ei.value.kind == "automaton" and "parse" in ei.value.message


def test_max_states_cap():
    ltl = " & ".join(f"G(cap_e{i} -> F cap_p{i})" for i in range(3))  # 13 states monolithic
    with pytest.raises(RetaskError) as ei:
        A.translate(ltl, max_states=4)
    n = A.translate(ltl).num_states  # the automaton was kept
    assert n > 4
    assert ei.value.kind == "budget" and f"{n} states" in ei.value.message and "ms" in ei.value.message
    with pytest.raises(RetaskError):
        A.translate_with_budget(" & ".join(f"G(cap2_e{i} -> F cap2_p{i})" for i in range(3)), 10, 4)


def test_budget_helper_gives_up_on_a_huge_formula():
    A.start_budget_worker()
    huge = " & ".join(f"G(big_e{i} -> F big_p{i})" for i in range(13))
    t0 = time.perf_counter()
    with pytest.raises(RetaskError) as ei:
        A.translate_with_budget(huge, timeout_s=0.3)
    elapsed = time.perf_counter() - t0
    assert ei.value.kind == "budget" and "0.3 s" in ei.value.message
    assert elapsed < 30.0  # a hang guard (the helper is killed at the budget); speed is bench/'s
    # the helper was replaced and works; results come back cached
    small = A.translate_with_budget("G(bud_e -> F bud_p)", timeout_s=30)
    assert small.num_states == 2 and A.translate("G(bud_e -> F bud_p)") is small
    assert A.translate("G(bud_e2 -> F bud_p2)", timeout_s=30).num_states == 2


def test_budget_helper_busy_and_parse_errors():
    A.start_budget_worker()
    huge = " & ".join(f"G(busy_e{i} -> F busy_p{i})" for i in range(13))
    errors: list[RetaskError] = []

    def long_one():
        try:
            A.translate_with_budget(huge, timeout_s=1.0)
        except RetaskError as exc:
            errors.append(exc)

    t = threading.Thread(target=long_one)
    t.start()
    wait_until(A.budget_worker_busy, "the long translation to take the helper")
    with pytest.raises(RetaskError) as ei:
        A.translate_with_budget("G(busy_x -> F busy_y)", timeout_s=0.2)
    assert ei.value.kind == "budget" and "busy" in ei.value.message
    t.join()
    assert errors and errors[0].kind == "budget"
    with pytest.raises(RetaskError) as ei:
        A.translate_with_budget("G(a ->", timeout_s=1.0)
    assert ei.value.kind == "automaton"


def test_budget_wait_does_not_block_other_threads():
    """While the helper translates, this process keeps running Python (unlike an in-process Spot call)."""
    A.start_budget_worker()
    huge = " & ".join(f"G(gil_e{i} -> F gil_p{i})" for i in range(12))
    ticks = 0
    stop = threading.Event()

    def spin():
        nonlocal ticks
        while not stop.is_set():
            ticks += 1
            time.sleep(0.001)

    t = threading.Thread(target=spin)
    t.start()
    with pytest.raises(RetaskError):
        A.translate_with_budget(huge, timeout_s=1.0)
    stop.set()
    t.join()
    # an in-process Spot call holds the GIL for the whole second (0 ticks); a loaded machine still gives dozens
    assert ticks >= 5, ticks


def _closure(aut, s: int) -> set[int]:
    seen, todo = {s}, [s]
    while todo:
        for e in aut.edges_from(todo.pop()):
            if e.dst not in seen:
                seen.add(e.dst)
                todo.append(e.dst)
    return seen


@pytest.mark.parametrize("ltl", [
    "G(a -> F b) & F c", "GF a & GF b", "(a U b) & G(c -> X !c)", "F G a | G F b", "G(a -> X(b U c))",
    "G(p0 -> F p1) & G(p2 -> F p3) & F G !p4",
])
def test_scc_tables_agree_with_a_brute_force_walk(ltl):
    """The SCC analysis (Spot's scc_info) against plain reachability over the compiled edges: what each
    state reaches, and whether its component is accepting (its inner edges carry every set)."""
    auts = [A.translate(ltl)]
    auts.append(A.product(auts[0], A.translate("G F a | F G !b")))
    for aut in auts:
        reach = {s: _closure(aut, s) for s in range(aut.num_states)}
        full = (1 << aut.num_sets) - 1
        for s in range(aut.num_states):
            assert aut.reachable([s]) == frozenset(reach[s]), (ltl, s)
            comp = {t for t in reach[s] if s in reach[t]}
            marks = 0
            for t in comp:
                for e in aut.edges_from(t):
                    if e.dst in comp:
                        marks |= e.marks
            assert aut.is_accepting_scc(s) == (full != 0 and marks & full == full), (ltl, s)

