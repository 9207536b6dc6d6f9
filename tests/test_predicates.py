"""core.predicates: h signs, hand-computed values, analytic gradients vs finite differences, guards, speed."""

from __future__ import annotations

import math

import numpy as np
import pytest
from _lab import LAB  # noqa: E402  (tests/ is on sys.path, as for _corpus)

from core.ast import Always, Bound, Let, Name, Num, Pred, Spec
from core.errors import SpecError
from core.parse import parse
from core.predicates import (
    CompiledPredicate,
    Scope,
    _Grad,
    _NumpyGrad,
    compile_expr,
    compile_predicate,
    wrap_angle,
)
from core.vocabulary import POINT_ROBOT, Vocabulary

PI = math.pi


def pred(text: str, vocab: Vocabulary = LAB, grad=None) -> CompiledPredicate:
    spec = parse(f"G[0,1]({text})", vocab)
    return compile_predicate(spec.formula.body, Scope.for_spec(spec, vocab), _grad=grad)


def state(x=0.0, y=0.0, theta=0.0, d=0.0, z=0.0, beta=0.0):
    return np.array([x, y, theta, d, z, beta], dtype=float)


def env(**ents):
    return LAB.env_vector({k: dict(zip("xyz", v, strict=False)) for k, v in ents.items()})


# ---------------------------------------------------------------- signs and hand-computed values


def test_h_signs():
    x = np.array([0.2, 0.0])
    assert pred("x < 1", POINT_ROBOT).value(x, None) == pytest.approx(0.8)
    assert pred("x <= 1", POINT_ROBOT).value(x, None) == pytest.approx(0.8)
    assert pred("x > 1", POINT_ROBOT).value(x, None) == pytest.approx(-0.8)
    assert pred("x >= 1", POINT_ROBOT).value(x, None) == pytest.approx(-0.8)
    assert pred("1 > x", POINT_ROBOT).value(x, None) == pytest.approx(0.8)
    assert pred("1 < x", POINT_ROBOT).value(x, None) == pytest.approx(-0.8)
    v, g = pred("x < 1", POINT_ROBOT).value_grad(x, None)
    assert g.tolist() == [-1.0, 0.0]
    v, g = pred("x > 1", POINT_ROBOT).value_grad(x, None)
    assert g.tolist() == [1.0, 0.0]


def test_alarm_predicate_point_robot():
    p = pred("dist(3, 4) < 1", POINT_ROBOT)
    for xy, h in (((0, 0), 1 - 5), ((3, 3), 0.0), ((3, 4.5), 0.5)):
        v, g = p.value_grad(np.array(xy, float), None)
        assert v == pytest.approx(h)
    v, g = p.value_grad(np.array([0.0, 0.0]), None)
    assert g == pytest.approx([3 / 5, 4 / 5])  # h = 1 - r, dr/dx = (x - 3)/r


# three hand-computed states: (state, env, expected d_obj, theta_obj)
CASES = [
    # robot at origin facing +x, object at (3, 4): atan2(4, 3) = 0.9273; w = 0 - 0.9273 + pi/2 = atan2(3, 4)
    (state(0, 0, 0, d=0.3, z=0.5), env(obj1=(3, 4, 0.7)), 5.0, math.atan2(3, 4)),
    # robot at (3, 3) facing -x (theta = pi), object straight ahead in +y: w = pi - pi/2 + pi/2 = pi
    (state(3, 3, PI, d=1.0, z=0.7), env(obj1=(3, 4, 0.7)), 1.0, PI),
    # robot at (1, 0) facing -y, object at (2, 0): w = -pi/2 - 0 + pi/2 = 0 (arm side faces it)
    (state(1, 0, -PI / 2, d=0.95, z=0.0), env(obj1=(2, 0, 0.2)), 1.0, 0.0),
]


@pytest.mark.parametrize("x,e,d_obj,theta_obj", CASES)
def test_hand_computed_values(x, e, d_obj, theta_obj):
    assert pred("d_obj < 1").value(x, e) == pytest.approx(1 - d_obj)
    assert pred("theta_obj < 0.1").value(x, e) == pytest.approx(0.1 - theta_obj, abs=1e-12)
    assert pred("abs(d - d_obj) < 0.05").value(x, e) == pytest.approx(0.05 - abs(x[3] - d_obj))
    assert pred("abs(z - obj1.z) < 0.05").value(x, e) == pytest.approx(0.05 - abs(x[4] - e[2]))
    assert pred("beta > 3").value(x, e) == pytest.approx(x[5] - 3)


def test_hand_computed_gradients_at_first_state():
    x, e = CASES[0][0], CASES[0][1]
    _, g = pred("d_obj < 1").value_grad(x, e)
    assert g == pytest.approx([3 / 5, 4 / 5, 0, 0, 0, 0])
    # h = 0.1 - |theta - atan2(4 - y, 3 - x) + pi/2| with w > 0: dh/dtheta = -1,
    # dphi/dx = dy/r^2 = 4/25, dphi/dy = -dx/r^2 = -3/25, dw = -dphi
    _, g = pred("theta_obj < 0.1").value_grad(x, e)
    assert g == pytest.approx([4 / 25, -3 / 25, -1, 0, 0, 0])
    # h = 0.05 - |d - r| = 0.05 - r + d (d < r): dh/dd = 1, dh/dx = -dr/dx = -(x - 3)/5 = 3/5
    _, g = pred("abs(d - d_obj) < 0.05").value_grad(x, e)
    assert g == pytest.approx([3 / 5, 4 / 5, 0, 1, 0, 0])


def test_bearing_wraps_into_zero_pi():
    p = compile_expr(parse("G[0,1](bearing(obj1) < 1)", LAB).formula.body.left, Scope.for_vocab(LAB))
    e = env(obj1=(1, 0, 0))
    for theta in np.linspace(-7 * PI, 7 * PI, 301):
        v = p.value(state(0, 0, theta), e)
        assert 0.0 <= v <= PI
        assert v == pytest.approx(abs(wrap_angle(theta + PI / 2)), abs=1e-9)
    assert wrap_angle(PI) == pytest.approx(PI) and wrap_angle(-PI) == pytest.approx(PI)
    assert wrap_angle(3 * PI + 0.1) == pytest.approx(-PI + 0.1)


# ---------------------------------------------------------------- gradients vs central differences

FD_EXPRS = [
    "abs(d - d_obj) < 0.05",
    "theta_obj < 0.1",
    "theta_dep2 > 0.3",
    "abs(z - obj1.z) < 0.05",
    "min(x, y * 2) + max(z, beta ^ 2) > 1",
    "min(d_obj, d_dep, d_obj2) < 1",
    "max(x - y, theta, -d) > 0",
    "hypot(x - 1, y) / (2 + d) < sqrt(z ^ 2 + 2)",
    "atan2(y + 0.3, x - 2) + sin(theta) * cos(d) < 2",
    "dist(1, 2) > abs(x) ^ 1.5",
    "dist(x, obj2.y) < 3",
    "dist(obj1.x + 1, d) < 3",
    "-x * y - obj1.z / (1 + beta ^ 2) < 3",
    "(x - dep1.x) ^ 2 + (y - dep1.y) ^ 2 < 4",
    "2 ^ x + d ^ z > 1",
    "bearing(cone1) + dist(cone2) * theta > 1",
]


@pytest.mark.parametrize("text", FD_EXPRS)
@pytest.mark.parametrize("backend", [_Grad, _NumpyGrad])
def test_gradient_matches_central_differences(text, backend):
    rng = np.random.default_rng(abs(hash(text)) % 2**32)
    p = pred(text, grad=backend)
    for _ in range(60):
        x = rng.uniform(-2, 2, 6)
        x[4] = rng.uniform(0.1, 2)  # z > 0 for d ^ z
        x[3] = rng.uniform(0.1, 2)
        e = rng.uniform(-3, 3, LAB.env_size)
        v, g = p.value_grad(x, e)
        assert v == pytest.approx(p.value(x, e), rel=1e-12, abs=1e-12)
        assert g.shape == (6,) and np.all(np.isfinite(g))
        h = 1e-6
        fd = np.array(
            [(p.value(x + h * np.eye(6)[i], e) - p.value(x - h * np.eye(6)[i], e)) / (2 * h) for i in range(6)]
        )
        if not np.allclose(g, fd, rtol=1e-4, atol=1e-5):
            # at most a kink (abs/min/max/wrap) within the step: a smaller step must then agree
            h = 1e-9
            fd2 = np.array(
                [(p.value(x + h * np.eye(6)[i], e) - p.value(x - h * np.eye(6)[i], e)) / (2 * h) for i in range(6)]
            )
            assert np.allclose(g, fd2, rtol=1e-3, atol=1e-3), (text, x, g, fd)


def test_backends_agree():
    rng = np.random.default_rng(7)
    for text in FD_EXPRS:
        a, b = pred(text, grad=_Grad), pred(text, grad=_NumpyGrad)
        x, e = rng.uniform(-2, 2, 6), rng.uniform(-3, 3, LAB.env_size)
        x[3:5] = np.abs(x[3:5]) + 0.1
        va, ga = a.value_grad(x, e)
        vb, gb = b.value_grad(x, e)
        assert va == pytest.approx(vb) and ga == pytest.approx(gb)


def test_state_deps_and_env_use():
    p = pred("abs(d - d_obj) < 0.05")
    assert p.state_deps == frozenset({0, 1, 3}) and p.uses_env
    q = pred("x < 1", POINT_ROBOT)
    assert q.state_deps == frozenset({0}) and not q.uses_env
    assert q.value(np.array([0.5, 0.0])) == pytest.approx(0.5)  # env may be omitted
    c = pred("1 < 2", POINT_ROBOT)
    v, g = c.value_grad(np.array([0.5, 0.0]), None)
    assert v == 1.0 and g.tolist() == [0.0, 0.0] and c.state_deps == frozenset()
    assert isinstance(p.source, Pred)


def test_returned_gradients_are_fresh():
    for backend in (_Grad, _NumpyGrad):
        p = pred("x > 1", grad=backend)  # gradient is a shared unit vector internally
        x = state(0.5)
        _, g = p.value_grad(x, None)
        g[0] = 99.0
        assert p.value_grad(x, None)[1][0] == 1.0
        _, gl = p.value_grad_lists(x.tolist(), None)
        gl[0] = 99.0
        assert p.value_grad_lists(x.tolist(), None)[1][0] == 1.0


def test_lists_api_matches_arrays():
    p = pred("abs(d - d_obj) < 0.05")
    x, e = CASES[0][0], CASES[0][1]
    assert p.value_lists(x.tolist(), e.tolist()) == p.value(x, e)
    v, g = p.value_grad_lists(x.tolist(), e.tolist())
    v2, g2 = p.value_grad(x, e)
    assert v == v2 and g == pytest.approx(g2.tolist())


# ---------------------------------------------------------------- guards: no exceptions, no nan from guards


def _vg(text, x, e=None, vocab=LAB):
    return pred(text, vocab).value_grad(x, e if e is not None else np.zeros(vocab.env_size))


def test_sqrt_hypot_dist_abs_at_zero_have_zero_gradient():
    v, g = _vg("sqrt(x) < 1", state(0.0))
    assert v == 1.0 and g.tolist() == [0.0] * 6
    v, g = _vg("hypot(x, y) < 1", state(0.0, 0.0))
    assert v == 1.0 and not np.any(g)
    v, g = _vg("dist(obj1) < 1", state(3, 4), env(obj1=(3, 4, 0)))
    assert v == 1.0 and not np.any(g)
    v, g = _vg("abs(x) < 1", state(0.0))
    assert v == 1.0 and not np.any(g)
    v, g = _vg("theta_obj < 1", state(3, 4, 0.2), env(obj1=(3, 4, 0)))  # robot on the object
    assert np.all(np.isfinite(g)) and g[2] in (1.0, -1.0) and g[0] == g[1] == 0.0


def test_min_max_take_the_active_branch():
    _, g = _vg("min(x, y) > 0", state(1.0, 2.0))
    assert g.tolist()[:2] == [1.0, 0.0]
    _, g = _vg("max(x, y) > 0", state(1.0, 2.0))
    assert g.tolist()[:2] == [0.0, 1.0]
    _, g = _vg("min(x, 5) > 0", state(7.0))  # the constant branch is active
    assert not np.any(g)


@pytest.mark.parametrize(
    "text,x",
    [
        ("x / y < 1", state(1.0, 0.0)),
        ("0 / y < 1", state(0.0, 0.0)),
        ("sqrt(x) < 1", state(-1.0)),
        ("x ^ 0.5 < 1", state(-1.0)),
        ("x ^ 3 < 1", state(1e200)),
        ("x ^ 2 < 1", state(1e200)),
        ("sin(x / y) < 1", state(1.0, 0.0)),
        ("cos(x / y) < 1", state(1.0, 0.0)),
        ("(-8) ^ (1 / 3) < x", state(0.0)),
        ("2 ^ x > 1", state(1e6)),
        ("atan2(x, y) < 1", state(0.0, 0.0)),
    ],
)
def test_numeric_edge_cases_never_raise(text, x):
    p = pred(text)
    v = p.value(x, np.zeros(LAB.env_size))
    v2, g = p.value_grad(x, np.zeros(LAB.env_size))
    assert (v == v2) or (math.isnan(v) and math.isnan(v2))
    assert g.shape == (6,)


def test_division_by_zero_gives_signed_infinity():
    p = pred("x / y < 1")
    assert p.value(state(1.0, 0.0), None) == -math.inf
    assert p.value(state(-1.0, 0.0), None) == math.inf
    assert math.isnan(p.value(state(0.0, 0.0), None))


# ---------------------------------------------------------------- scope and lets


def test_spec_lets_override_vocabulary_lets():
    x, e = state(0, 0), env(obj1=(3, 4, 0), obj2=(0, 2, 0))
    assert pred("d_obj < 1").value(x, e) == pytest.approx(-4.0)
    spec = parse("let d_obj = dist(obj2)\nG[0,1](d_obj < 1)", LAB)
    p = compile_predicate(spec.formula.body, Scope.for_spec(spec, LAB))
    assert p.value(x, e) == pytest.approx(-1.0)
    # a vocabulary let defined through an overridden one follows the override
    v2 = Vocabulary(LAB.state, heading="theta", entities=LAB.entities, lets=(("a", "dist(obj1)"), ("b", "a * 2")))
    s2 = parse("let a = dist(obj2)\nG[0,1](b < 1)", v2)
    assert compile_predicate(s2.formula.body, Scope.for_spec(s2, v2)).value(x, e) == pytest.approx(1 - 4.0)


def test_scope_for_vocab_parses_let_text():
    sc = Scope.for_vocab(LAB)
    assert sc.lets["theta_dep"] == parse("G[0,1](bearing(dep1) < 1)", LAB).formula.body.left
    c = compile_expr(Name("d_dep"), sc)
    assert c.value(state(0, 0), env(dep1=(0, 2, 0))) == pytest.approx(2.0)


def test_cyclic_lets_are_refused():
    f = Always(Bound(0, 1), Pred(Name("a"), "<", Num(1.0)))
    cyc = Spec((Let("a", Name("b")), Let("b", Name("a"))), f)
    with pytest.raises(SpecError, match="refers to itself"):
        Scope.for_spec(cyc, POINT_ROBOT)
    # a hand-built scope with a cycle is caught at compile time, not by RecursionError
    bad = Scope(POINT_ROBOT, {"a": Name("b"), "b": Name("a")})
    with pytest.raises(SpecError, match="refers to itself"):
        compile_predicate(f.body, bad)


def test_unknown_names_at_compile_time_are_spec_errors():
    sc = Scope.for_vocab(POINT_ROBOT)
    with pytest.raises(SpecError, match="unknown name 'q'"):
        compile_predicate(Pred(Name("q"), "<", Num(1.0)), sc)
    with pytest.raises(SpecError):
        compile_predicate(Name("x"), sc)  # type: ignore[arg-type]


def test_compiled_predicate_is_frozen():
    p = pred("x < 1")
    with pytest.raises(AttributeError):
        p.source = None  # type: ignore[misc]


# ---------------------------------------------------------------- speed (targets: value <= 3 us, value_grad <= 15 us)








# ---------------------------------------------------------------- lets compile to a DAG (issue 10 section 3)


class _CountingState(list):
    """A state list that counts reads: every evaluation of a state leaf reads it once."""

    reads = 0

    def __getitem__(self, i):
        self.reads += 1
        return super().__getitem__(i)


def _chain(n: int, link: str) -> str:
    lines = ["let a0 = x + 0.5 * y"] + [f"let a{i} = {link.format(p=f'a{i - 1}')}" for i in range(1, n + 1)]
    return "\n".join(lines) + f"\nF[0,1](a{n} > 1)"


def _chain_pred(n: int, link: str) -> CompiledPredicate:
    spec = parse(_chain(n, link), POINT_ROBOT)
    return compile_predicate(spec.formula.body, Scope.for_spec(spec, POINT_ROBOT))


def test_a_24_link_doubling_chain_has_its_closed_form_value_and_gradient():
    p = _chain_pred(24, "{p} + {p}")  # a_24 = 2^24 * (x + y / 2)
    x = np.array([0.3, 0.2])
    v, g = p.value_grad(x)
    assert v == 2.0**24 * 0.4 - 1.0
    assert g.tolist() == [2.0**24, 2.0**23]
    assert p.value(x) == v


@pytest.mark.parametrize("n", [4, 8, 16, 24])
def test_let_chain_evaluation_count_is_linear_in_its_length(n):
    # a_i = 2 a_{i-1} + x reads x once per link: n + 1 reads when each let is computed once per evaluation
    # (inlined, 2^(n+1) - 1 -- 33 million at n = 24)
    p = _chain_pred(n, "{p} + {p} + x")
    xs = _CountingState([0.25, 0.5])
    v = p.value_lists(xs)
    assert xs.reads == n + 2  # a0 reads x and y, each link reads x once
    assert v == (2.0 ** (n + 1) - 1) * 0.25 + 2.0**n * 0.25 - 1.0
    xs.reads = 0
    v2, g = p.value_grad_lists(xs)
    assert xs.reads == n + 2
    assert v2 == v and g == [2.0 ** (n + 1) - 1.0, 2.0 ** (n - 1)]


@pytest.mark.parametrize("grad", [_Grad, _NumpyGrad])
def test_shared_lets_over_entities_match_finite_differences(grad):
    # d_obj (an entity distance) is used four times; q twice: both are computed once into the frame
    text = "let q = d_obj * d_obj - theta_obj\nG[0,1](q + max(q, d_obj) + d_obj / (1 + d_obj) < 2)"
    spec = parse(text, LAB)
    p = compile_predicate(spec.formula.body, Scope.for_spec(spec, LAB), _grad=grad)
    x, e = state(0.4, -0.3, 0.7, 0.2, 0.5, 0.1), env(obj1=(1.5, 0.8, 0.6))

    def h(xx):
        dx, dy = xx[0] - 1.5, xx[1] - 0.8
        d = math.hypot(dx, dy)
        w = wrap_angle(xx[2] - math.atan2(-dy, -dx) + PI / 2)
        q = d * d - abs(w)
        return 2 - (q + max(q, d) + d / (1 + d))

    v, g = p.value_grad(x, e)
    assert v == pytest.approx(h(x), abs=1e-12)
    num = [(h(x + 1e-6 * np.eye(6)[i]) - h(x - 1e-6 * np.eye(6)[i])) / 2e-6 for i in range(6)]
    assert g == pytest.approx(num, abs=1e-6)
    assert p.value(x, e) == v


def test_a_let_cycle_deeper_than_the_recursion_limit_is_refused_cleanly():
    names = [f"a{i}" for i in range(3000)]
    lets = {n: Name(names[(i + 1) % len(names)]) for i, n in enumerate(names)}
    with pytest.raises(SpecError, match="refers to itself"):
        compile_predicate(Pred(Name("a0"), "<", Num(1.0)), Scope(POINT_ROBOT, lets))
    lets[names[-1]] = Name("x")  # no cycle: a chain of 3000 lets compiles without recursing per link
    p = compile_predicate(Pred(Name("a0"), "<", Num(1.0)), Scope(POINT_ROBOT, lets))
    assert p.value(np.array([0.25, 0.0])) == 0.75
