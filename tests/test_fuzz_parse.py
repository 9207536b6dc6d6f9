"""Bad spec text, fuzzed: parse returns a Spec that prints back to itself or raises a located SpecError,
in bounded time, and nothing else escapes.

Inputs: the grammar walk under hypothesis, seeded mutations, every truncation of every shipped spec,
random bytes and unicode, and the named pathological inputs of ``tests/_corpus.py``.
"""

from __future__ import annotations

import dataclasses
import json
import math
import random
import time
from pathlib import Path

import _corpus as C
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from core.ast import Spec
from core.errors import SpecError
from core.parse import parse
from core.printer import format_spec
from core.vocabulary import POINT_ROBOT
from sim2d.robot.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]
LAB_TOML = ROOT / "static" / "scenarios" / "lab.toml"
LAB_SC = load_scenario(LAB_TOML)
LAB = LAB_SC.vocabulary
# the corpus's triggers use the events pick, alarm and go: the fuzzed lab declares them (a scenario's events are
# a closed list; an undeclared one is a located error, tests/test_parse.py)
VOCABS = {"lab": dataclasses.replace(LAB, events=C.EVENTS), "point": POINT_ROBOT}
SPECS = C.spec_texts()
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
    assert tally.ok > 100 and tally.err > 1000, vars(tally)
    print(f"\nmutations: {tally.n} inputs, {tally.ok} valid, slowest {tally.slowest[0] * 1e3:.1f} ms CPU")


def test_spec_fuzz_truncations_at_every_offset():
    tally = Tally()
    for name, text in SPECS.items():
        vocab = _vocab_for(name)
        for k in range(len(text) + 1):
            check_parse(text[:k], vocab, tally)
        assert parse(text, vocab)  # the whole file is fine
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
