"""pickT and chooseProps: the instantaneously most robust transition toward acceptance.

pickT (per automaton): among the edges enabled by the observed propositions (events and trigger
predicates) from the current states, keep those on a shortest path to an accepting cycle, and pick the
one whose required (positive controlled) propositions have the highest minimal robustness; ties go to
fewer required propositions. A component-wise (implicit) product picks per component: components share
no controlled proposition, so the product's best move is the tuple of the components' best moves.

chooseProps (over the list B of automata from disjunctions): follow the automaton whose move is most robust;
``re-evaluate`` (default, the paper's second method, Sec. IV-C: "at each timestep we re-evaluate each B and
always choose to execute the B with maximum instantaneous robustness") does so every step, ``commit`` keeps
the first choice and drops the others. Re-evaluating has hysteresis, and the switch still follows robustness:
another automaton takes over only when its score (seconds of slack, or robustness) exceeds the followed one's
by SWITCH_MARGIN, and never, while the followed one is progressing on time, because the other has nothing at
stake (score BIG: no proposition required now, so no robustness to compare). Why both: without the margin a
cheaper alternative (same score, fewer edges) offered while the robot was aligned took over for a few steps,
the base turned away and the followed branch, back again, closed the gripper on nothing; that alternative
required nothing yet (BIG). Without the robustness switch (a progressing branch kept whatever the other's
score) the robot carried object 1 to a depot 4.4 m away while an added alternative offered one 2 m away (13 s
more slack): the paper's demo chooses the depot "based on the time remaining and the location of the depots"
(Sec. V-C 4).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

BIG = 1e9
SWITCH_MARGIN = 1.0
"""How much better (in score units: seconds of slack, or robustness) another automaton must be to take over."""
PROGRESS_S = 2.0
"""An automaton that met an obligation this recently is progressing (its next one has just been armed)."""


@dataclass(frozen=True)
class Move:
    """The chosen edge of one component: its required propositions and score."""

    component: int
    edge: object
    required: tuple[str, ...]
    score: float
    cost: int


@dataclass(frozen=True)
class RunChoice:
    run: int
    moves: tuple[Move, ...]
    score: float
    cost: int
    viable: bool


def pick_t(comp, states, true_unc: int, score: Callable[[str], float], index: int) -> Move | None:
    """Best enabled edge of one component from its current states (None if none is enabled)."""
    aut = comp.aut
    unc = comp.unc_mask
    best = None
    best_key = None
    for s in states:
        for e in aut.edges_from(s):
            if (e.pos & unc) & ~true_unc or (e.neg & true_unc):
                continue
            cost = aut.distance_via(e)  # 1 for an accepting edge on a cycle, else 1 + distance(dst)
            required = comp.required(e)
            sc = min((score(p) for p in required), default=BIG)
            key = (-cost, sc, -len(required))
            if best_key is None or key > best_key:
                best_key, best = key, Move(index, e, required, sc, cost)
    return best


def pick_run(run_index: int, run, true_unc_of: Callable[[int], int], score: Callable[[str], float]) -> RunChoice:
    moves = []
    viable = True
    for i, comp in enumerate(run.components):
        mv = pick_t(comp, run.states[i], true_unc_of(id(comp)), score, i)
        if mv is None or mv.cost >= BIG:
            viable = False
            if mv is None:
                continue
        moves.append(mv)
    sc = min((m.score for m in moves), default=BIG)
    cost = sum(m.cost for m in moves)
    return RunChoice(run_index, tuple(moves), sc, cost, viable)


def _rank(c: RunChoice) -> tuple:
    return (c.viable, c.score, -c.cost, -c.run)


def choose_props(choices: list[RunChoice], current: int | None = None, progressing: bool = False) -> RunChoice:
    """Follow the most robust automaton: viable first, then highest score, then shortest, then oldest.

    ``current`` (the automaton followed last step) is kept while no other is better by SWITCH_MARGIN, and,
    while ``progressing`` with a score >= 0 (not behind its deadlines), against one that has nothing at
    stake now (score BIG); it is left at once when it is no longer viable or its deadline is lost."""
    best = max(choices, key=_rank)
    if current is None or not 0 <= current < len(choices) or best.run == current:
        return best
    cur = choices[current]
    if best.viable and not cur.viable or cur.score <= -BIG:
        return best
    if best.score < cur.score + SWITCH_MARGIN:
        return cur  # the other is not more robust by the margin (a tie on score, cheaper: no reason to turn)
    if progressing and cur.score >= 0.0 and best.score >= BIG:
        return cur  # on track, and the other requires nothing yet: no robustness says leave
    return best
