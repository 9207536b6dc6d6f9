"""Büchi automata for the runtime: Spot does the translation, this module makes them cheap to run.

Why a wrapper: the runtime evaluates edges every control step (50 ms budget, most of it for the QP).
Iterating Spot's ``aut.out(s)`` costs ~1 µs per edge and evaluating BDD labels needs a valuation BDD per
step, so every label is compiled **once** into cubes -- ``(pos, neg)`` integer bit masks over ``aps`` -- and
adjacency is kept in plain tuples. Everything a query needs (distance to acceptance, forward reachability,
propositions on reachable edges) is precomputed at construction, so queries are integer operations.

Acceptance: transition-based generalised Büchi with n >= 1 sets (n = 1 is plain Büchi, which is what
:func:`translate` gives; an explicit product has one set per component). Products are **not**
degeneralised: measured, degeneralising after every product step grows k response components as ~3^k
states (1215 states / 155 k edges at k = 7, 2 s) instead of 2^k (128 / 16 k, 4 ms in Spot).
``distance(s)`` = sum over acceptance sets j of d_j(s), where d_j(s) is the number of edges to take from
``s`` until an edge carrying set j inside an accepting SCC (one whose internal edges meet every set) has
been traversed. For Büchi that is exactly "edges until an accepting edge that lies on a cycle", and for a
product of independent components it is the sum of the component distances, which is what the runtime
adds up over a run's components (core/runtime keeps the product implicit: one state set per component).
Other conditions (Fin, Inf-disjunctions) are brought to this form with Spot on construction.

Timeouts: Spot's Python binding holds the GIL for the whole of a C++ call (measured: a 1 s ``translate`` in a
worker thread stops every other Python thread for that second), so neither a thread with a deadline nor
``join(timeout)`` can bound it, and a background translation stalls the control loop. A budgeted translation
(:func:`translate_with_budget`) therefore runs in a helper **process**, ``python -m core._spot_worker`` (started
on demand, reused, killed on timeout), and comes back as HOA text; waiting on the pipe releases the GIL, so the
loop keeps running.
"""

from __future__ import annotations

import atexit
import json
import os
import select
import subprocess
import sys
import threading
import time
from collections.abc import Iterable, Mapping, Sequence
from typing import NamedTuple

import spot
from spot import buddy  # spot's bundled buddy (a bare `import buddy` only works after `import spot`)

from core._spot_worker import TRANSLATE_OPTIONS
from core.errors import RetaskError

__all__ = [
    "UNREACHABLE",
    "Automaton",
    "Edge",
    "are_equivalent",
    "cache_info",
    "clear_cache",
    "exclusive_word",
    "exclusive_word_with_budget",
    "LassoWord",
    "from_hoa",
    "product",
    "start_budget_worker",
    "stop_budget_worker",
    "translate",
    "translate_all_with_budget",
    "translate_with_budget",
    "wait_warm",
]

UNREACHABLE = 10**9
"""``distance`` of a state from which no accepting cycle is reachable."""



class Edge(NamedTuple):
    """One cube of a Spot edge label: enabled under valuation ``m`` iff ``m & pos == pos and not m & neg``.

    ``pos``/``neg`` are bit masks over the automaton's ``aps`` (bit i is ``aps[i]``); a ``true`` label has
    ``pos == neg == 0``. A label with several cubes gives several Edges (ISOP cubes may overlap).
    ``acc``: the Spot edge carries every acceptance set (for Büchi: the mark). ``marks``: bit j set iff it
    carries set j. Whether taking it makes progress is :meth:`Automaton.distance_via`.
    """

    src: int
    dst: int
    pos: int
    neg: int
    acc: bool
    marks: int = 0


def _bits_to_indices(bits: int) -> list[int]:
    out = []
    while bits:
        low = bits & -bits
        out.append(low.bit_length() - 1)
        bits ^= low
    return out


class Automaton:
    """An immutable, precompiled view of a Spot ``twa_graph`` with (generalised) Büchi acceptance.

    Build with :func:`translate`, :func:`product`, :func:`from_hoa` or ``Automaton(twa)``. Do not mutate
    ``.twa`` afterwards: the compiled tables would no longer describe it.
    """

    __slots__ = (
        "_twa", "_aps", "_bit", "_initial", "_n", "_num_edges", "_num_sets", "_out", "_fast", "_dist",
        "_dset", "_scc", "_acc_scc", "_reach_bits", "_reach_pos", "_reach_neg", "_ltl", "_pairs", "_hoa",
    )

    def __init__(self, twa, *, ltl: str | None = None, pairs: Sequence[tuple[int, ...]] | None = None):
        twa, pairs = _to_gba(twa, pairs)
        num_sets, full, always = _acceptance(twa)
        aps = tuple(str(ap) for ap in twa.ap())
        name_bit = {name: 1 << i for i, name in enumerate(aps)}
        out, num_edges = _compile_edges(twa, _cube_reader(twa), full, always)
        setattr_ = object.__setattr__
        setattr_(self, "_twa", twa)
        setattr_(self, "_aps", aps)
        setattr_(self, "_bit", name_bit)
        setattr_(self, "_initial", twa.get_init_state_number())
        setattr_(self, "_n", len(out))
        setattr_(self, "_num_edges", num_edges)
        setattr_(self, "_num_sets", num_sets)
        setattr_(self, "_out", out)
        setattr_(self, "_fast", tuple(tuple((e.pos, e.neg, e.dst) for e in row) for row in out))
        setattr_(self, "_ltl", ltl)
        setattr_(self, "_pairs", None if pairs is None else tuple(tuple(p) for p in pairs))
        setattr_(self, "_hoa", None)
        self._analyse(full)

    def __setattr__(self, name, value):
        raise AttributeError("Automaton is immutable")

    def __repr__(self) -> str:
        what = f" {self._ltl!r}" if self._ltl is not None else ""
        sets = f", {self._num_sets} acceptance sets" if self._num_sets != 1 else ""
        return f"<Automaton{what}: {self._n} states, {self._num_edges} edges{sets}, aps={self._aps}>"

    # -- construction-time analysis ------------------------------------------------------------------
    def _analyse(self, full: int) -> None:
        """SCCs (``spot.scc_info``), per-set distances (backward BFS), reachability DP over SCCs."""
        n, out = self._n, self._out
        succ = [sorted({e.dst for e in row}) for row in out]
        scc, sccs = _sccs(self._twa)
        acc_scc = _accepting_sccs(out, scc, len(sccs), full)
        pred: list[list[int]] = [[] for _ in range(n)]
        for s in range(n):
            for d in succ[s]:
                pred[d].append(s)
        progress = _progress_marks(out, scc, acc_scc)
        dsets = tuple(_set_distance(1 << j, progress, pred) for j in range(self._num_sets))
        if len(dsets) == 1:
            total = dsets[0]
        else:
            total = tuple(UNREACHABLE if max(ds) >= UNREACHABLE else sum(ds)
                          for ds in zip(*dsets, strict=True))
        c_bits, c_pos, c_neg = _reach_per_scc(out, scc, sccs)
        setattr_ = object.__setattr__
        setattr_(self, "_scc", tuple(scc))
        setattr_(self, "_acc_scc", acc_scc)
        setattr_(self, "_dset", dsets)
        setattr_(self, "_dist", total)
        setattr_(self, "_reach_bits", tuple(c_bits[scc[s]] for s in range(n)))
        setattr_(self, "_reach_pos", tuple(c_pos[scc[s]] for s in range(n)))
        setattr_(self, "_reach_neg", tuple(c_neg[scc[s]] for s in range(n)))

    # -- public surface ------------------------------------------------------------------------------
    @property
    def aps(self) -> tuple[str, ...]:
        """Atomic propositions; bit i of every mask is ``aps[i]``."""
        return self._aps

    @property
    def initial(self) -> int:
        return self._initial

    @property
    def num_states(self) -> int:
        return self._n

    @property
    def num_edges(self) -> int:
        """Spot edges (a label with several cubes counts once)."""
        return self._num_edges

    @property
    def twa(self):
        """The underlying ``spot.twa_graph`` (for products and language checks; do not mutate)."""
        return self._twa

    @property
    def ltl(self) -> str | None:
        """The LTL text this automaton was translated from, if any."""
        return self._ltl

    @property
    def pairs(self) -> tuple[tuple[int, ...], ...] | None:
        """For a product: ``pairs[s] = (left_state, right_state)``; None otherwise."""
        return self._pairs

    def hoa(self) -> str:
        """The automaton in HOA format (computed once)."""
        if self._hoa is None:
            object.__setattr__(self, "_hoa", self._twa.to_str("hoa"))
        return self._hoa

    def edges_from(self, s: int) -> tuple[Edge, ...]:
        return self._out[s]

    def edges(self) -> Iterable[Edge]:
        for row in self._out:
            yield from row

    def mask(self, true_aps: Iterable[str] | Mapping[str, bool]) -> int:
        """Bit mask of the true propositions; names this automaton does not use are ignored."""
        bit = self._bit
        m = 0
        if isinstance(true_aps, Mapping):
            for name, value in true_aps.items():
                if value:
                    m |= bit.get(name, 0)
        else:
            for name in true_aps:
                m |= bit.get(name, 0)
        return m

    def names(self, bits: int) -> frozenset[str]:
        """The propositions named by a bit mask (e.g. ``Edge.pos``)."""
        aps = self._aps
        return frozenset(aps[i] for i in _bits_to_indices(bits))

    def step(self, states: Iterable[int], mask: int) -> frozenset[int]:
        """Successors of ``states`` under the full valuation ``mask``."""
        fast = self._fast
        nxt = set()
        for s in states:
            for pos, neg, dst in fast[s]:
                if mask & pos == pos and not mask & neg:
                    nxt.add(dst)
        return frozenset(nxt)

    def enabled(self, s: int, mask: int) -> tuple[Edge, ...]:
        """Edges (cubes) out of ``s`` enabled under the full valuation ``mask``."""
        return tuple(e for e in self._out[s] if mask & e.pos == e.pos and not mask & e.neg)

    def consistent(self, s: int, known: int, values: int) -> tuple[Edge, ...]:
        """Edges out of ``s`` whose cube agrees with a partial valuation.

        ``known`` marks the propositions whose truth is fixed (observed events), ``values`` their truth.
        What an edge still needs from the rest is ``e.pos & ~known`` (must become true) and
        ``e.neg & ~known`` (must stay false).
        """
        tv = values & known
        return tuple(e for e in self._out[s] if e.pos & known & ~tv == 0 and not e.neg & tv)

    @property
    def num_sets(self) -> int:
        """Acceptance sets (1 for Büchi; a product of k Büchi automata has k)."""
        return self._num_sets

    def distance(self, s: int) -> int:
        """Progress measure to acceptance (module docstring); for Büchi: edges to take from ``s`` until an
        accepting edge on a cycle has been traversed (>= 1). UNREACHABLE if no accepting SCC is reachable."""
        return self._dist[s]

    def set_distance(self, j: int, s: int) -> int:
        """d_j(s): edges until an edge of acceptance set ``j`` inside an accepting SCC has been traversed."""
        return self._dset[j][s]

    def min_distance(self, states: Iterable[int]) -> int:
        dist = self._dist
        return min((dist[s] for s in states), default=UNREACHABLE)

    def _good_for(self, e: Edge) -> int:
        """Sets for which ``e`` is progress: carried, internal to its SCC, and that SCC accepting."""
        c = self._scc[e.src]
        return e.marks if c == self._scc[e.dst] and self._acc_scc[c] else 0

    def distance_via(self, e: Edge) -> int:
        """The distance achieved from ``e.src`` by taking ``e`` first.

        Büchi: 1 if ``e`` is an accepting edge on a cycle, else ``1 + distance(e.dst)``; so
        ``distance(s) == min(distance_via(e) for e in edges_from(s))``. Generalised: the sum over sets j of
        (1 if ``e`` is progress for j else ``1 + d_j(e.dst)``), which is >= ``distance(e.src)``.
        """
        good = self._good_for(e)
        if self._num_sets == 1:
            if good:
                return 1
            d = self._dist[e.dst]
            return UNREACHABLE if d >= UNREACHABLE else d + 1
        total = 0
        for j, ds in enumerate(self._dset):
            if good >> j & 1:
                total += 1
            else:
                d = ds[e.dst]
                if d >= UNREACHABLE:
                    return UNREACHABLE
                total += d + 1
        return total

    def is_accepting_cycle_edge(self, e: Edge) -> bool:
        """``e`` carries every set and lies on a cycle (so looping through it is accepting)."""
        return e.acc and self._good_for(e) != 0

    def is_accepting_scc(self, s: int) -> bool:
        """The SCC of ``s`` holds an accepting cycle."""
        return self._acc_scc[self._scc[s]]

    def reachable(self, states: Iterable[int]) -> frozenset[int]:
        """Forward closure of ``states`` (the states included)."""
        return frozenset(_bits_to_indices(_union(self._reach_bits, states)))

    def reachable_aps(self, states: Iterable[int]) -> frozenset[str]:
        """Propositions that appear as a positive literal on an edge whose source is reachable."""
        return self.names(_union(self._reach_pos, states))

    def reachable_mask(self, states: Iterable[int]) -> int:
        """Bit mask (over ``aps``) of the propositions on an edge, with either sign, whose source is reachable."""
        states = tuple(states)  # read twice
        return _union(self._reach_pos, states) | _union(self._reach_neg, states)

    def reachable_literals(self, states: Iterable[int]) -> frozenset[str]:
        """Literals (``"a"``, ``"!a"``) on edges whose source is reachable from ``states``."""
        states = tuple(states)  # read twice
        neg = self.names(_union(self._reach_neg, states))
        return self.names(_union(self._reach_pos, states)) | frozenset("!" + a for a in neg)


def _union(per_state: Sequence[int], states: Iterable[int]) -> int:
    """The union of the per-state bit masks of ``states``."""
    bits = 0
    for s in states:
        bits |= per_state[s]
    return bits


def _cubes(cond, var_bit: Mapping[int, int]) -> tuple[tuple[int, int], ...]:
    """A BDD label as an irredundant sum of cubes (``spot.minato_isop``), each (must-true, must-false)."""
    if cond.id() == 1:  # bddtrue
        return ((0, 0),)
    isop = spot.minato_isop(cond)
    low, high, var = buddy.bdd_low, buddy.bdd_high, buddy.bdd_var
    out = []
    c = isop.next()
    while c.id() != 0:  # bddfalse ends the enumeration
        pos = neg = 0
        x = c
        while x.id() != 1:
            v = var(x)
            lo = low(x)
            if lo.id() == 0:
                pos |= var_bit[v]
                x = high(x)
            else:
                neg |= var_bit[v]
                x = lo
        out.append((pos, neg))
        c = isop.next()
    return tuple(out)


# -- construction steps (module functions: each reads plain lists, none touches an Automaton) -------------
def _acceptance(twa) -> tuple[int, int, bool | None]:
    """(number of sets, the mask of all sets, True/False when every/no edge is accepting, else None)."""
    acc = twa.acc()
    if acc.is_t():
        return 1, 1, True  # every edge accepting: one virtual set on all edges
    if acc.is_f():
        return 1, 1, False  # never accepting: no edge carries the set
    return twa.num_sets(), (1 << twa.num_sets()) - 1, None


def _cube_reader(twa):
    """The function from an edge label (BDD) to its cubes for this automaton's propositions: a walk of
    Spot's ISOP (``spot.minato_isop``) through the BDD binding. Why not parse ``bdd_format_isop``'s printed
    text (~2x faster): it was a second reader of the same cubes, one that depended on Spot's print format
    and on the names of the propositions."""
    d = twa.get_dict()
    var_bit = {d.varnum(ap): 1 << i for i, ap in enumerate(twa.ap())}
    return lambda cond: _cubes(cond, var_bit)


def _compile_edges(twa, cubes_of, full: int, always: bool | None) -> tuple[tuple[tuple[Edge, ...], ...], int]:
    """Per state, its Edges (one per cube of each Spot edge), and the number of Spot edges. Labels and
    acceptance marks repeat across edges, so each distinct one is converted once."""
    cube_cache: dict[int, tuple[tuple[int, int], ...]] = {}
    mark_cache: dict[int, int] = {}
    out: list[tuple[Edge, ...]] = []
    num_edges = 0
    for s in range(twa.num_states()):
        row: list[Edge] = []
        for e in twa.out(s):
            num_edges += 1
            cond = e.cond
            key = cond.id()
            cubes = cube_cache.get(key)
            if cubes is None:
                cubes = cube_cache[key] = cubes_of(cond)
            if always is None:
                m = e.acc
                h = m.hash()
                marks = mark_cache.get(h)
                if marks is None:
                    marks = mark_cache[h] = sum(1 << j for j in m.sets())
            else:
                marks = full if always else 0
            a = marks == full
            dst = e.dst
            for pos, neg in cubes:
                row.append(Edge(s, dst, pos, neg, a, marks))
        out.append(tuple(row))
    return tuple(out), num_edges


_SCC_OPTIONS = spot.scc_info_options_PROCESS_UNREACHABLE_STATES | spot.scc_info_options_TRACK_STATES


def _sccs(twa) -> tuple[list[int], list[list[int]]]:
    """Strongly connected components by Spot (``spot.scc_info``, unreachable states included): (component
    of each state, the states of each component), numbered in reverse topological order (no edge leads to
    a higher number: sinks first). Why Spot's: a hand-written Tarjan was a second implementation to trust."""
    si = spot.scc_info(twa, twa.get_init_state_number(), None, None, _SCC_OPTIONS)
    return [si.scc_of(s) for s in range(twa.num_states())], [list(si.states_of(c)) for c in range(si.scc_count())]


def _accepting_sccs(out, scc: list[int], nsccs: int, full: int) -> tuple[bool, ...]:
    """Per SCC: its internal edges meet every set (for Büchi: an accepting edge on a cycle)."""
    inner = [0] * nsccs
    for row in out:
        for e in row:
            if e.marks and scc[e.src] == scc[e.dst]:
                inner[scc[e.src]] |= e.marks
    return tuple(full != 0 and m & full == full for m in inner)


def _progress_marks(out, scc: list[int], acc_scc: tuple[bool, ...]) -> list[int]:
    """Per state, the sets for which some edge out of it is progress (carried, inside an accepting SCC)."""
    marks = [0] * len(out)
    for s, row in enumerate(out):
        c = scc[s]
        if acc_scc[c]:
            for e in row:
                if e.marks and scc[e.dst] == c:
                    marks[s] |= e.marks
    return marks


def _set_distance(bit: int, progress: list[int], pred: list[list[int]]) -> tuple[int, ...]:
    """d_j per state by backward BFS (``bit`` = 1 << j): 1 where an edge out of the state is progress for
    set j, else 1 + the least d_j of a successor (UNREACHABLE: none)."""
    n = len(progress)
    dist = [UNREACHABLE] * n
    frontier = [s for s in range(n) if progress[s] & bit]
    for s in frontier:
        dist[s] = 1
    level = 1
    while frontier:
        level += 1
        nxt = []
        for v in frontier:
            for u in pred[v]:
                if dist[u] == UNREACHABLE:
                    dist[u] = level
                    nxt.append(u)
        frontier = nxt
    return tuple(dist)


def _reach_per_scc(out, scc: list[int], sccs: list[list[int]]) -> tuple[list[int], list[int], list[int]]:
    """Per SCC: the states reachable from it (bits), and the positive and negative literals on the edges
    out of those states; one pass, since sinks come first."""
    c_bits = [0] * len(sccs)
    c_pos = [0] * len(sccs)
    c_neg = [0] * len(sccs)
    for c, comp in enumerate(sccs):
        bits = pos = neg = 0
        for s in comp:
            bits |= 1 << s
            for e in out[s]:
                pos |= e.pos
                neg |= e.neg
                dc = scc[e.dst]
                if dc != c:
                    bits |= c_bits[dc]
                    pos |= c_pos[dc]
                    neg |= c_neg[dc]
        c_bits[c], c_pos[c], c_neg[c] = bits, pos, neg
    return c_bits, c_pos, c_neg


def _to_gba(twa, pairs):
    """Bring any acceptance to generalised Büchi (or t/f), keeping product pairs where possible."""
    acc = twa.acc()
    if acc.is_t() or acc.is_f() or acc.is_generalized_buchi():
        return twa, pairs
    code = twa.get_acceptance()
    if code.used_inf_fin_sets()[1] == 0 and all(d.used_sets().count() == 1 for d in code.top_disjuncts()):
        # Inf(0) | Inf(1) | ... (e.g. Spot's product_or): one edge mark decides, so rename every mark to set 0
        twa = spot.make_twa_graph(twa, spot.twa_prop_set.all())
        for e in twa.edges():
            e.acc = spot.mark_t([0]) if e.acc else spot.mark_t([])
        twa.set_buchi()
        return twa, pairs
    return spot.to_generalized_buchi(twa), None


# -- translation and its cache -----------------------------------------------------------------------
_lock = threading.Lock()
_by_text: dict[str, Automaton] = {}
_by_norm: dict[str, Automaton] = {}
_inflight: dict[str, threading.Event] = {}
_stats = {"hits": 0, "misses": 0, "failure_hits": 0}


class _Failure(NamedTuple):
    """A budgeted translation that failed, so the same formula is refused at once the next time.

    ``given_s``: the time it had when it ran out (a later attempt with clearly more time is tried again);
    ``states``: its size over the cap (a later attempt with a cap at least that large is tried again)."""

    kind: str
    message: str
    given_s: float | None = None
    states: int | None = None

    def applies(self, left_s: float, max_states: int | None) -> bool:
        if self.given_s is not None and left_s > 1.1 * self.given_s:
            return False
        return self.states is None or (max_states is not None and self.states > max_states)


_failed: dict[str, _Failure] = {}  # normalised formula -> its failure, oldest first
FAILURE_CACHE_MAX = 1024
"""Failed translations remembered (the oldest is forgotten first): a re-sent bomb costs nothing."""


def clear_cache() -> None:
    """Forget every cached translation and failure (benchmarks use it to measure cold translation)."""
    with _lock:
        _by_text.clear()
        _by_norm.clear()
        _failed.clear()


def cache_info() -> dict:
    """Sizes (``texts``, ``formulas``, ``failures``) and counters (``hits``, ``misses``, ``failure_hits``)."""
    with _lock:
        return {"texts": len(_by_text), "formulas": len(_by_norm), "failures": len(_failed), **_stats}


def _known_failure(norm: str, left_s: float, max_states: int | None) -> _Failure | None:
    with _lock:
        f = _failed.get(norm)
        if f is None or not f.applies(left_s, max_states):
            return None
        _stats["failure_hits"] += 1
        return f


def _remember_failure(norm: str, failure: _Failure) -> None:
    with _lock:
        _failed.pop(norm, None)
        _failed[norm] = failure
        while len(_failed) > FAILURE_CACHE_MAX:
            del _failed[next(iter(_failed))]


def _parse(ltl: str):
    try:
        f = spot.formula(ltl)
    except (SyntaxError, RuntimeError, ValueError) as exc:
        msg = str(exc).strip().replace("\n\n", "\n")
        raise RetaskError(f"Spot cannot parse LTL {ltl!r}: {msg}", kind="automaton") from None
    if not f.is_ltl_formula():
        raise RetaskError(f"not an LTL formula: {ltl!r}", kind="automaton")
    return f


def _check_size(aut: Automaton, ltl: str, max_states: int | None, ms: float | None) -> None:
    if max_states is not None and aut.num_states > max_states:
        took = f" in {ms:.1f} ms" if ms is not None else ""
        raise RetaskError(
            f"automaton for {ltl!r} has {aut.num_states} states ({aut.num_edges} edges){took}, "
            f"over the cap of {max_states}",
            kind="budget",
        )


def _lookup(ltl: str):
    """(cached automaton or None, normalised text or None). Parses only on a text miss."""
    with _lock:
        hit = _by_text.get(ltl)
        if hit is not None:
            _stats["hits"] += 1
            return hit, None, None
    f = _parse(ltl)
    norm = str(f)
    with _lock:
        hit = _by_norm.get(norm)
        if hit is not None:
            _by_text[ltl] = hit
            _stats["hits"] += 1
        return hit, norm, f


def _claim(ltl: str, norm: str):
    """(cached automaton, None), or (None, event to wait for), or (None, None): this thread translates."""
    with _lock:
        hit = _by_norm.get(norm)
        if hit is not None:
            _by_text[ltl] = hit
            return hit, None
        ev = _inflight.get(norm)
        if ev is None:
            _inflight[norm] = threading.Event()
        return None, ev


def _publish(ltl: str, norm: str, aut: Automaton | None) -> None:
    with _lock:
        if aut is not None:
            _by_norm[norm] = aut
            _by_text[ltl] = aut
            _by_text.setdefault(norm, aut)
            _stats["misses"] += 1
        ev = _inflight.pop(norm, None)
    if ev is not None:
        ev.set()


def _cached_or_claim(ltl: str, max_states: int | None, wait_s: float | None):
    """``(automaton, norm, formula)`` from the cache, or ``(None, norm, formula)`` once this thread has
    claimed the translation; waits (at most ``wait_s``) while another thread translates the same formula."""
    while True:
        hit, norm, f = _lookup(ltl)
        if hit is None:
            hit, ev = _claim(ltl, norm)
            if hit is None and ev is None:
                return None, norm, f
        if hit is not None:
            _check_size(hit, ltl, max_states, None)
            return hit, norm, f
        if not ev.wait(wait_s):
            raise RetaskError(f"translation of {ltl!r} did not finish within {wait_s:g} s", kind="budget")


def translate(ltl: str, *, timeout_s: float | None = None, max_states: int | None = None) -> Automaton:
    """LTL text -> transition-based Büchi :class:`Automaton` (deterministic when Spot can), cached.

    The cache is keyed by the text and by Spot's normalised formula, so an identical formula is never
    translated twice (also not by two threads at once). ``max_states`` raises RetaskError(kind="budget")
    with the measured size; the automaton stays cached. ``timeout_s`` runs the translation through
    :func:`translate_with_budget` (a helper process), because an in-process Spot call cannot be interrupted.
    Parse errors raise RetaskError(kind="automaton").
    """
    if timeout_s is not None:
        return translate_with_budget(ltl, timeout_s, max_states)
    hit, norm, f = _cached_or_claim(ltl, max_states, None)
    if hit is not None:
        return hit
    aut = None
    try:
        t0 = time.perf_counter()
        twa = spot.translate(f, *TRANSLATE_OPTIONS)
        aut = Automaton(twa, ltl=ltl)
        ms = (time.perf_counter() - t0) * 1e3
    finally:
        _publish(ltl, norm, aut)
    _check_size(aut, ltl, max_states, ms)
    return aut


def from_hoa(text: str, *, ltl: str | None = None) -> Automaton:
    """Parse HOA text (e.g. :meth:`Automaton.hoa`) back into an Automaton."""
    try:
        twa = spot.automaton(text)
    except (SyntaxError, RuntimeError, ValueError) as exc:
        raise RetaskError(f"bad HOA automaton: {str(exc).strip()}", kind="automaton") from None
    return Automaton(twa, ltl=ltl)


# -- budgeted translation in a helper process ----------------------------------------------------------
_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _worker_env() -> dict[str, str]:
    """This process's environment with the directory holding ``core`` first on the helper's path.

    Why: ``python -m core._spot_worker`` resolves ``core`` from the helper's own path, which starts at its
    working directory; a console started from elsewhere without an installed package would fail there."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (_ROOT, env.get("PYTHONPATH")) if p)
    return env


class _Worker:
    """One helper process (core/_spot_worker.py) that translates LTL and answers with HOA text, one JSON
    line per request."""

    def __init__(self) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "core._spot_worker"],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, bufsize=0, env=_worker_env(),
        )
        self.buf = b""
        line = self.readline(time.monotonic() + 30.0)
        if line is None or not json.loads(line).get("ready"):
            self.kill()
            raise RetaskError("the Spot helper process did not start", kind="automaton")

    def readline(self, deadline: float) -> bytes | None:
        """One line from the worker, or None when the deadline passes first (or the worker died)."""
        fd = self.proc.stdout.fileno()
        while b"\n" not in self.buf:
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            ready, _, _ = select.select([fd], [], [], left)
            if not ready:
                return None
            chunk = os.read(fd, 1 << 20)
            if not chunk:
                return None
            self.buf += chunk
        line, _, self.buf = self.buf.partition(b"\n")
        return line

    def send(self, data: bytes) -> bool:
        """Write request lines (the helper answers them in order); False if it died."""
        try:
            self.proc.stdin.write(data)
            self.proc.stdin.flush()
        except OSError:  # the helper died (e.g. killed from outside)
            return False
        return True

    def request(self, req: dict, deadline: float) -> dict | None:
        if not self.send((json.dumps(req) + "\n").encode()):
            return None
        line = self.readline(deadline)
        return None if line is None else json.loads(line)

    def kill(self) -> None:
        self.proc.kill()
        self.proc.wait()


_worker_lock = threading.Lock()
_worker: _Worker | None = None
_warm = threading.Event()  # set once a helper has started and translated its warm-up formula
_tried = threading.Event()  # set once a start has been tried (whether or not it worked)
WARM_LTL = "G(warm_e -> F warm_p) & G warm_q & (warm_r U warm_s)"
"""Translated once by every new helper (and its HOA parsed here), so that the first modification of a run
pays neither Spot's first translation in the helper nor the first HOA parse in this process."""


def _start_worker() -> _Worker:
    """A new helper, warmed up (call with ``_worker_lock`` held)."""
    w = _Worker()
    resp = w.request({"ltl": WARM_LTL, "opts": list(TRANSLATE_OPTIONS)}, time.monotonic() + 30.0)
    if resp is not None and resp.get("ok"):
        Automaton(spot.automaton(resp["hoa"]), ltl=WARM_LTL)  # not cached: the warm-up is no real formula
        _warm.set()
    return w


def start_budget_worker() -> None:
    """Start the helper process now and warm it up (~0.1-0.3 s, mostly importing Spot, in the helper), so the
    first budgeted call pays for neither. :class:`core.runtime.Executor` calls it in a background thread."""
    global _worker
    try:
        with _worker_lock:
            if _worker is None or _worker.proc.poll() is not None:
                _worker = _start_worker()
    finally:
        _tried.set()


def budget_worker_busy() -> bool:
    """True while a translation (or the helper's start) holds the Spot helper: a budgeted call made now waits
    for it, or is refused as busy when its budget runs out first."""
    return _worker_lock.locked()


def wait_warm(timeout_s: float) -> bool:
    """Wait (at most ``timeout_s``) until a helper has been started and warmed up; False if it is not (its start
    failed, or none was started). ``retask sim`` calls it before its first modification, whose sim time does
    not move meanwhile, so that the modification does not pay for the helper's start-up (~0.2 s)."""
    _tried.wait(timeout_s)
    return _warm.is_set()


def _restart_in_background() -> None:
    """After a kill, start the next helper at once, off the caller's thread, so that the next modification
    does not pay for its start-up."""

    def run() -> None:
        try:
            start_budget_worker()
        except Exception:  # noqa: BLE001 - the next budgeted call starts one (and reports the failure)
            pass

    threading.Thread(target=run, name="spot-helper-restart", daemon=True).start()


def stop_budget_worker() -> None:
    global _worker
    with _worker_lock:
        if _worker is not None:
            _worker.kill()
            _worker = None


atexit.register(stop_budget_worker)


def translate_with_budget(ltl: str, timeout_s: float, max_states: int | None = None, *,
                          deadline: float | None = None) -> Automaton:
    """Like :func:`translate` but gives up after ``timeout_s`` seconds or above ``max_states`` states.

    ``deadline`` (``time.monotonic()``; default now + ``timeout_s``) is when the time runs out, so that
    several translations share one budget (a modification's conjuncts: ``timeout_s`` is then that whole
    budget, named in messages). Cached formulas return at once; so do formulas that failed before under
    no more time and no larger cap (a re-sent bomb is refused without running Spot; ``cache_info()``
    counts ``failure_hits``). Otherwise Spot runs in a helper process (see the module docstring for why not
    a thread); on timeout the process is killed (a fresh one starts in the background) and
    RetaskError(kind="budget") is raised. Starting the helper is not counted against the time (call
    :func:`start_budget_worker` early). Safe to call from any thread; the wait releases the GIL.
    """
    hit, norm, _f = _cached_or_claim(ltl, max_states, timeout_s)
    if hit is not None:
        return hit
    aut = None
    try:
        if deadline is None:
            deadline = time.monotonic() + timeout_s
        _refuse_known_failure(ltl, norm, deadline, max_states)
        (aut,) = _translate_in_worker([(ltl, norm)], timeout_s, max_states, deadline)
        if not isinstance(aut, Automaton):
            raise aut
    finally:
        _publish(ltl, norm, aut if isinstance(aut, Automaton) else None)
    return aut


def translate_all_with_budget(ltls: Sequence[str], timeout_s: float, max_states: int | None = None, *,
                              deadline: float | None = None) -> list[Automaton]:
    """:func:`translate_with_budget` for several formulas under one deadline. The uncached ones go to the
    helper together and it translates them back to back, so a modification waits for one round trip to
    the helper, not one per conjunct (each costs a wake-up of both processes on a loaded machine)."""
    if deadline is None:
        deadline = time.monotonic() + timeout_s
    out: list[Automaton | None] = [None] * len(ltls)
    mine: dict[str, list[int]] = {}  # normalised formula -> the indices this call translates it for
    texts: dict[str, str] = {}
    others: list[int] = []  # being translated by another thread: wait for it below
    try:
        for i, ltl in enumerate(ltls):
            hit, norm, _f = _lookup(ltl)
            if hit is None and norm in mine:
                mine[norm].append(i)
                continue
            if hit is None:
                hit, ev = _claim(ltl, norm)
                if hit is None:
                    if ev is None:
                        mine[norm], texts[norm] = [i], ltl
                    else:
                        others.append(i)
                    continue
            _check_size(hit, ltl, max_states, None)
            out[i] = hit
        for norm, ltl in texts.items():
            _refuse_known_failure(ltl, norm, deadline, max_states)
        items = list(texts.items())
        results = _translate_in_worker([(ltl, norm) for norm, ltl in items], timeout_s, max_states,
                                       deadline) if items else []
        for (norm, ltl), r in zip(items, results, strict=True):
            if isinstance(r, Automaton):
                _publish(ltl, norm, r)
                del texts[norm]
                for i in mine[norm]:
                    out[i] = r
        error = next((r for r in results if isinstance(r, RetaskError)), None)
        if error is not None:
            raise error
    finally:
        for norm, ltl in texts.items():  # failed or never sent: let waiting threads try themselves
            _publish(ltl, norm, None)
    for i in others:
        out[i] = translate_with_budget(ltls[i], timeout_s, max_states, deadline=deadline)
    return out  # type: ignore[return-value]


def _refuse_known_failure(ltl: str, norm: str, deadline: float, max_states: int | None) -> None:
    failed = _known_failure(norm, deadline - time.monotonic(), max_states)
    if failed is not None:
        raise RetaskError(f"{failed.message}; refused at once: the same formula failed before", kind=failed.kind)


_PIPELINE_BYTES = 32 * 1024


def _translate_in_worker(items: list[tuple[str, str]], timeout_s: float, max_states: int | None,
                         deadline: float) -> list[Automaton | RetaskError | None]:
    """Translate ``(ltl, normalised)`` pairs in the helper, pipelined; per item an Automaton, the error it
    failed with (remembered in the failure cache), or None (not reached: an earlier one ran out of time)."""
    global _worker
    ltl0 = items[0][0]
    left = deadline - time.monotonic()
    if left <= 0 or not _worker_lock.acquire(timeout=left):
        raise RetaskError(f"translation of {ltl0!r} did not start within {timeout_s:g} s: the Spot "
                          "helper is busy with another translation" if left > 0 else
                          f"translation of {ltl0!r} did not start within {timeout_s:g} s: the time budget "
                          "shared with the formulas translated before it is spent", kind="budget")
    resps: list[dict | None] = [None] * len(items)
    try:
        if _worker is None or _worker.proc.poll() is not None:
            t_start = time.monotonic()
            _worker = _start_worker()
            deadline += time.monotonic() - t_start  # start-up is not counted
        reqs = [(json.dumps({"ltl": norm, "opts": list(TRANSLATE_OPTIONS), "max_states": max_states}) + "\n")
                .encode() for _ltl, norm in items]
        sent = inflight = 0
        for k, (ltl, norm) in enumerate(items):
            # unanswered requests stay under half a pipe buffer (at least one in flight), so writing never
            # blocks while the helper is blocked writing an answer that this thread has not read yet
            start = sent
            while sent < len(reqs) and (sent == k or inflight + len(reqs[sent]) <= _PIPELINE_BYTES):
                inflight += len(reqs[sent])
                sent += 1
            ok = start == sent or _worker.send(b"".join(reqs[start:sent]))
            inflight -= len(reqs[k])
            given = deadline - time.monotonic()
            t0 = time.perf_counter()
            line = _worker.readline(deadline) if ok else None
            ms = (time.perf_counter() - t0) * 1e3
            if line is not None:
                resps[k] = json.loads(line)
                continue
            died = _worker.proc.poll() is not None
            _worker.kill()
            _worker = None
            _restart_in_background()
            if died:  # not remembered: it may have been killed from outside
                err = RetaskError(f"the Spot helper process died translating {ltl!r} after {ms:.0f} ms",
                                  kind="budget")
            else:
                msg = (f"translation of {ltl!r} did not finish within {timeout_s:g} s (the time budget shared "
                       f"with the formulas translated before it: {given * 1e3:.0f} ms were left; stopped after "
                       f"{ms:.0f} ms)")
                _remember_failure(norm, _Failure("budget", msg, given_s=given))
                err = RetaskError(msg, kind="budget")
            return [_result(it, r, max_states) for it, r in zip(items[:k], resps[:k], strict=True)] + \
                [err] + [None] * (len(items) - k - 1)
    finally:
        _worker_lock.release()
    return [_result(it, r, max_states) for it, r in zip(items, resps, strict=True)]


def _result(item: tuple[str, str], resp: dict, max_states: int | None) -> Automaton | RetaskError:
    ltl, norm = item
    if resp["ok"]:
        return Automaton(spot.automaton(resp["hoa"]), ltl=ltl)
    if resp["kind"] == "budget":
        msg = (f"automaton for {ltl!r} has {resp['states']} states ({resp['edges']} edges) after "
               f"{resp['ms']:.1f} ms, over the cap of {max_states}")
        _remember_failure(norm, _Failure("budget", msg, states=resp["states"]))
        return RetaskError(msg, kind="budget")
    msg = f"Spot failed on {ltl!r}: {resp.get('error', '')}"
    _remember_failure(norm, _Failure("automaton", msg))
    return RetaskError(msg, kind="automaton")


class LassoWord(NamedTuple):
    """A lasso word from Spot: ``prefix`` then ``cycle`` repeated forever; each letter a tuple of literals
    ``(ap, value)`` (one cube); ``text`` is Spot's own print of it (``a & !b; cycle{b}``)."""

    prefix: tuple[tuple[tuple[str, bool], ...], ...]
    cycle: tuple[tuple[tuple[str, bool], ...], ...]
    text: str


def _lasso(word: dict) -> LassoWord:
    def letters(part: list) -> tuple[tuple[tuple[str, bool], ...], ...]:
        return tuple(tuple((str(ap), bool(v)) for ap, v in letter) for letter in part)

    return LassoWord(letters(word["prefix"]), letters(word["cycle"]), str(word["text"]))


def exclusive_word_with_budget(a: list[list[str]], b: list[list[str]], timeout_s: float,
                               mode: str = "exclusive") -> LassoWord | None:
    """A word accepted by exactly one of two specs, each given as a disjunction (outer list) of conjunctions
    (inner lists) of LTL formulas (Spot's word syntax), computed in the helper process under a time budget
    from per-formula translations and products; None when the languages are equal. ``mode="minus"``: a word
    of a that b rejects (only b is complemented), None if a is contained in b; ``mode="minus_conj"``: the
    same for a b that is a single conjunction, complementing its conjuncts one by one.
    The word comes as letters (``LassoWord``), not as text to parse. Raises RetaskError(kind="budget") on
    timeout."""
    global _worker
    with _worker_lock:
        if _worker is None or _worker.proc.poll() is not None:
            _worker = _start_worker()
        resp = _worker.request({"op": "xword", "a": a, "b": b, "mode": mode}, time.monotonic() + timeout_s)
        if resp is None:
            _worker.kill()
            _worker = None
            _restart_in_background()
            raise RetaskError(f"language comparison did not finish within {timeout_s:g} s", kind="budget")
    if not resp["ok"]:
        raise RetaskError(f"Spot failed comparing languages: {resp.get('error', '')}", kind="automaton")
    return None if resp["word"] is None else _lasso(resp["word"])


# -- products and language helpers ------------------------------------------------------------------
def product(a: Automaton, b: Automaton, a_state: int | None = None, b_state: int | None = None) -> Automaton:
    """Explicit synchronous product (language ∩), started from ``(a_state, b_state)`` (default: initials).

    Alphabets may differ (Spot takes the union). Acceptance stays generalised (``a.num_sets + b.num_sets``
    sets; see the module docstring for ``distance``). ``.pairs[s]`` is the ``(a_state, b_state)`` of ``s``.
    """
    ls = a.initial if a_state is None else a_state
    rs = b.initial if b_state is None else b_state
    _check_state(a, ls)
    _check_state(b, rs)
    twa = spot.product(a.twa, b.twa, ls, rs)
    return Automaton(twa, pairs=list(twa.get_product_states()))


def _check_state(a: Automaton, s: int) -> None:
    if not 0 <= s < a.num_states:
        raise RetaskError(f"state {s} is not in an automaton with {a.num_states} states", kind="automaton")


def are_equivalent(a: Automaton, b: Automaton) -> bool:
    """Same language (Spot's ``are_equivalent``)."""
    return bool(spot.are_equivalent(a.twa, b.twa))


def exclusive_word(a: Automaton, b: Automaton) -> str | None:
    """A lasso word accepted by exactly one of the two, in Spot's syntax (``a & !b; cycle{b}``), or None."""
    w = a.twa.exclusive_word(b.twa)
    if w is None:
        return None
    w.simplify()
    return str(w)
