"""pickT and chooseProps (core/pick.py) on real Spot automata and hand-made run choices."""

from __future__ import annotations

from dataclasses import dataclass

from core.automata import Automaton, translate
from core.pick import BIG, SWITCH_MARGIN, Move, RunChoice, choose_props, pick_run, pick_t


@dataclass
class _Comp:
    """The component protocol pick_t reads (core.runtime's component): aut, unc_mask, required(edge)."""

    aut: Automaton
    uncontrolled: tuple[str, ...] = ()

    @property
    def unc_mask(self) -> int:
        return sum(1 << i for i, n in enumerate(self.aut.aps) if n in self.uncontrolled)

    def bit(self, name: str) -> int:
        return 1 << self.aut.aps.index(name)

    def required(self, e) -> tuple[str, ...]:
        ctrl = e.pos & ~self.unc_mask
        return tuple(n for i, n in enumerate(self.aut.aps) if ctrl >> i & 1)


@dataclass
class _Run:
    components: list
    states: list


def _start(comp: _Comp) -> frozenset[int]:
    return frozenset({comp.aut.initial})


def test_the_edge_toward_acceptance_wins_over_a_more_robust_wait():
    comp = _Comp(translate("F a"))
    mv = pick_t(comp, _start(comp), 0, {"a": -5.0}.__getitem__, 3)
    assert mv.required == ("a",) and mv.score == -5.0 and mv.component == 3
    assert mv.cost == comp.aut.distance_via(mv.edge) < 3  # the self-loop waiting on !a costs more


def test_among_equally_short_edges_the_most_robust_requirement_wins():
    comp = _Comp(translate("F (a | b)"))
    assert pick_t(comp, _start(comp), 0, {"a": -1.0, "b": 2.0}.__getitem__, 0).required == ("b",)
    assert pick_t(comp, _start(comp), 0, {"a": 3.0, "b": 2.0}.__getitem__, 0).required == ("a",)


def test_an_edge_needing_an_event_that_is_false_is_not_enabled():
    comp = _Comp(translate("F (e & a)"), uncontrolled=("e",))
    waiting = pick_t(comp, _start(comp), 0, {"a": 1.0}.__getitem__, 0)
    assert waiting.required == () and waiting.score == BIG  # only the wait is enabled
    fired = pick_t(comp, _start(comp), comp.bit("e"), {"a": 1.0}.__getitem__, 0)
    assert fired.required == ("a",) and fired.cost < waiting.cost


def test_no_enabled_edge_gives_none_and_makes_the_run_not_viable():
    comp = _Comp(translate("G !e"), uncontrolled=("e",))
    assert pick_t(comp, _start(comp), comp.bit("e"), lambda p: 0.0, 0) is None
    ok = _Comp(translate("F a"))
    run = _Run([ok, comp], [_start(ok), _start(comp)])
    choice = pick_run(4, run, lambda cid: comp.bit("e") if cid == id(comp) else 0, {"a": 0.5}.__getitem__)
    assert choice.run == 4 and not choice.viable
    assert [m.component for m in choice.moves] == [0] and choice.score == 0.5


def test_a_run_scores_its_least_robust_component_and_sums_costs():
    a, b = _Comp(translate("F a")), _Comp(translate("F b"))
    run = _Run([a, b], [_start(a), _start(b)])
    choice = pick_run(0, run, lambda cid: 0, {"a": 0.7, "b": -0.2}.__getitem__)
    assert choice.viable and choice.score == -0.2
    assert choice.cost == sum(m.cost for m in choice.moves) and len(choice.moves) == 2


def _choice(run: int, score: float, viable: bool = True, cost: int = 2) -> RunChoice:
    return RunChoice(run, (Move(0, None, (), score, cost),), score, cost, viable)


def test_choose_props_ranks_viable_then_score_then_cost_then_age():
    assert choose_props([_choice(0, 9.0, viable=False), _choice(1, -3.0)]).run == 1
    assert choose_props([_choice(0, 1.0), _choice(1, 2.0)]).run == 1
    assert choose_props([_choice(0, 1.0, cost=5), _choice(1, 1.0, cost=3)]).run == 1
    assert choose_props([_choice(0, 1.0), _choice(1, 1.0)]).run == 0  # a tie keeps the older


def test_the_followed_run_is_kept_unless_another_is_better_by_the_margin():
    near = [_choice(0, 1.0), _choice(1, 1.0 + 0.9 * SWITCH_MARGIN)]
    far = [_choice(0, 1.0), _choice(1, 1.0 + 1.1 * SWITCH_MARGIN)]
    assert choose_props(near, current=0).run == 0
    assert choose_props(far, current=0).run == 1
    # progressing does not outweigh robustness (issue 18.4: depot 2 with 13 s more slack was never taken) ...
    assert choose_props(far, current=0, progressing=True).run == 1
    idle = [_choice(0, 1.0), _choice(1, BIG)]  # ... but an alternative with nothing at stake is no reason
    assert choose_props(idle, current=0, progressing=True).run == 0  # to leave one on track
    assert choose_props(idle, current=0).run == 1  # (not progressing: it is)
    late = [_choice(0, -0.5), _choice(1, -0.5 + 1.1 * SWITCH_MARGIN)]
    assert choose_props(late, current=0, progressing=True).run == 1  # behind its deadline: not on time


def test_the_followed_run_is_left_at_once_when_it_cannot_go_on():
    dead = [_choice(0, 5.0, viable=False), _choice(1, 0.0)]
    assert choose_props(dead, current=0, progressing=True).run == 1
    lost = [_choice(0, -BIG), _choice(1, -BIG + 0.5)]
    assert choose_props(lost, current=0).run == 1
    assert choose_props([_choice(0, 1.0)], current=7).run == 0  # a stale index is ignored
