"""A generated campaign of random-edit runs (issue 18, "Done when"): the CI test (tests/test_campaign.py,
about 20 runs) and the full bench (bench/campaign.py, 200+) share it.

One run: the lab scenario, a base spec (Ψ_collect, or a reach/trigger task next to a keep-out), the pick
event fired one to three times, and one to three online modifications at random times, each of a random
kind: conjunction, disjunction, predicate, timing (point windows [a, a] included) or let edit (the whole
spec with a ``let`` redefined). Everything is drawn from one ``random.Random(seed)``; an edit's text is
drawn when it is applied, from the running spec then, which the seed determines, so a seed is a run.

Two properties are checked:
- agreement: at every checkpoint, the monitor's ``satisfied_so_far`` (sim2d.task.monitor, from the log records
  alone) equals the executor's;
- invariants: a G obligation that holds when its window opens (h >= 0 at its first sample in the window)
  has h >= -BARRIER_TOL at every sample of its window while the followed alternative needs it (h: the
  executor's robustness of its predicate on the real state, with the version in force at that sample).
"""

from __future__ import annotations

import random
import re
from dataclasses import dataclass, field
from pathlib import Path

from core.errors import RetaskError, SpecError
from sim2d.robot.scenario import Scenario, load_scenario
from sim2d.task.monitor import check_records
from sim2d.task.runner import _Records
from sim2d.task.session import Session

ROOT = Path(__file__).resolve().parents[1]
LAB = ROOT / "static" / "scenarios" / "lab.toml"
COLLECT = (ROOT / "static" / "specs" / "collect.stl").read_text(encoding="utf-8")
COLLECT_DEP2 = "\n".join(ln for ln in (ROOT / "static" / "specs" / "collect_dep2.stl").read_text(
    encoding="utf-8").splitlines() if not ln.startswith("#"))

OPS = ("conjunction", "disjunction", "predicate", "timing", "let")
BARRIER_TOL = 0.02
"""How far (in the predicate's units, metres for the generated keep-outs) a holding G's h may dip below 0:
the integration tolerance of one control step (dt = 0.05 s at the base's 0.3 m/s is 0.015 m), rounded up."""
UNTIL_S = 40.0
CHECKPOINTS_S = (10.0, 20.0, 30.0, 40.0)
LET_FLIPS = (("d_obj", "dist(obj1)", "dist(obj2)"), ("theta_obj", "bearing(obj1)", "bearing(obj2)"),
             ("d_obj2", "dist(obj2)", "dist(obj1)"), ("d_dep", "dist(dep1)", "dist(dep2)"))
"""A let edit sets one of these names (that the running spec reads) to the definition it does not have."""


@dataclass
class Outcome:
    """One run's result: what was done, the verdicts at each checkpoint, the invariants' worst dips."""

    seed: int
    base: str
    edits: list = field(default_factory=list)
    """(t, op, text, outcome) with outcome 'applied', a feedback kind, or 'refused: ...'."""
    picks: list = field(default_factory=list)
    checks: list = field(default_factory=list)
    """(t, monitor satisfied_so_far, executor satisfied_so_far)."""
    dips: list = field(default_factory=list)
    """(prop text, armed_at, worst h) of every holding G whose h went below -BARRIER_TOL."""
    holding_g: int = 0
    worst_h: float = float("inf")
    """The lowest h of any holding G (inf: none held)."""

    @property
    def agree(self) -> bool:
        return all(m == e for _, m, e in self.checks)

    def describe(self) -> str:
        return (f"seed {self.seed} base {self.base} picks {self.picks}\n  edits: {self.edits}\n"
                f"  checks: {self.checks}\n  dips: {self.dips}")


# ---------------------------------------------------------------- generation


ROUTE_POINTS = ((11.0, 7.0), (6.0, 3.0), (6.5, 5.0), (2.0, 1.2), (1.5, 7.0))
"""The lab's start, objects and depots: where the robot's obligations take it."""


class Gen:
    """The run's random draws. ``clear_paths``: keep-outs lie off every straight route between the route
    points, the robot's position and the run's F targets (drawn up front, ``targets``), so no liveness
    obligation has to cross an invariant (issue 18 §1, safety first, is where crossing ones belong)."""

    def __init__(self, seed: int, clear_paths: bool = False):
        self.rng = random.Random(seed)
        self.clear = clear_paths
        self.targets = [self._point() for _ in range(3)]

    def _point(self) -> tuple[float, float]:
        return round(self.rng.uniform(1.0, 11.0), 1), round(self.rng.uniform(1.0, 7.0), 1)

    def target(self) -> tuple[float, float]:
        return self.rng.choice(self.targets) if self.clear else self._point()

    def keep_out(self, robot: tuple[float, float]) -> str:
        """``dist(cx, cy) > r`` with the robot outside it now (so the G holds when it is added)."""
        pts = (*ROUTE_POINTS, robot, *self.targets)
        segs = [(p, q) for i, p in enumerate(pts) for q in pts[i + 1:]] if self.clear else []
        for _ in range(100):
            (cx, cy), r = self._point(), self.rng.choice((0.5, 1.0, 1.5))
            if (cx - robot[0]) ** 2 + (cy - robot[1]) ** 2 <= (r + 0.6) ** 2:
                continue
            if all(_seg_dist((cx, cy), p, q) > r + 0.8 for p, q in segs):
                return f"dist({cx:g}, {cy:g}) > {r:g}"
        return "dist(0.2, 0.2) > 0.1"


def _seg_dist(c, p, q) -> float:
    (cx, cy), (px, py), (qx, qy) = c, p, q
    dx, dy = qx - px, qy - py
    u = max(0.0, min(1.0, ((cx - px) * dx + (cy - py) * dy) / ((dx * dx + dy * dy) or 1.0)))
    return ((px + u * dx - cx) ** 2 + (py + u * dy - cy) ** 2) ** 0.5


def base_spec(g: Gen) -> tuple[str, str]:
    rng = g.rng
    kind = rng.choice(("collect", "reach", "trigger"))
    if kind == "collect":
        return kind, COLLECT
    keep = g.keep_out((11.0, 7.0))
    if kind == "reach":
        return kind, f"F[0,{rng.choice((20, 30, 45))}](d_obj2 < 1) & G[0,{rng.choice((30, 60))}]({keep})"
    return kind, f"G(pick -> F[0,{rng.choice((15, 30))}](d_obj < 1)) & G[0,60]({keep})"


def _conjunction(g: Gen, robot) -> str:
    rng = g.rng
    c = rng.choice(("F", "G", "trig", "point-F", "point-G"))
    x, y = g.target()
    T = rng.choice((5, 10, 20, 40))
    if c == "F":
        return f"& F[0,{T}](dist({x:g}, {y:g}) < 1.5)"
    if c == "G":
        return f"& G[0,{T}]({g.keep_out(robot)})"
    if c == "trig":
        return f"& G(pick -> F[0,{T}](d_obj2 < 1))"
    a = rng.choice((2, 5, 8))  # a point window [a, a]
    if c == "point-F":
        return f"& F[{a},{a}](dist({x:g}, {y:g}) < {rng.choice((3, 6, 9))})"
    return f"& G[{a},{a}]({g.keep_out(robot)})"


def _disjunction(g: Gen, spec: str) -> str:
    rng = g.rng
    c = rng.choice(("F", "trig", "collect'"))
    x, y = g.target()
    T = rng.choice((10, 20, 40, 80))
    if c == "collect'" and "d_dep <" in spec and "d_dep2" not in spec:
        return "| " + COLLECT_DEP2
    if c == "trig":
        return f"| G(pick -> F[0,{T}](dist({x:g}, {y:g}) < 1))"
    return f"| F[0,{T}](dist({x:g}, {y:g}) < 1)"


_BOUND = re.compile(r"\[(\d+(?:\.\d+)?),(\d+(?:\.\d+)?)\]")
_CONST = re.compile(r"([<>]) (\d+(?:\.\d+)?)\)")


def _timing(rng, spec: str) -> str | None:
    bounds = list(_BOUND.finditer(spec))
    if not bounds:
        return None
    m = rng.choice(bounds)
    lo, hi = float(m.group(1)), float(m.group(2))
    c = rng.choice(("longer", "shorter", "point"))
    if c == "point":
        a = round(rng.uniform(lo, hi), 0)
        new = f"[{a:g},{a:g}]"
    elif c == "longer":
        new = f"[{lo:g},{lo + rng.choice((8, 15, 30, 60)):g}]"
    else:
        new = f"[{lo:g},{max(lo + 1, round(hi * rng.uniform(0.3, 0.9))):g}]"
    return spec[: m.start()] + new + spec[m.end():]


def _predicate(rng, spec: str, clear: bool = False) -> str | None:
    """One constant of the running spec scaled; with ``clear`` a ``> c`` (a keep-out's radius) only shrinks,
    so it stays off the routes."""
    consts = list(_CONST.finditer(spec))
    if not consts:
        return None
    m = rng.choice(consts)
    v = float(m.group(2)) * rng.choice((0.5, 0.8) if clear and m.group(1) == ">" else (0.5, 0.8, 1.5, 2.0))
    return spec[: m.start(2)] + f"{v:g}" + spec[m.end(2):]


def _let(rng, spec: str) -> str | None:
    """The whole running spec with one let it reads set to the definition it does not have."""
    lines = spec.splitlines()
    lets = {ln.split("=")[0].split()[1]: ln.split("=", 1)[1].strip() for ln in lines if ln.startswith("let ")}
    body = "\n".join(ln for ln in lines if not ln.startswith("let "))
    options = [(n, a, b) for n, a, b in LET_FLIPS if re.search(rf"\b{n}\b", body)]
    if not options:
        return None
    name, a, b = rng.choice(options)
    lets[name] = a if lets.get(name, a) == b else b
    return "".join(f"let {n} = {e}\n" for n, e in lets.items()) + body


def edit_text(g: Gen, op: str, spec: str, robot: tuple[float, float]) -> str:
    """One modification of kind ``op`` of the running ``spec`` (a conjunction where the kind finds nothing
    to change: a spec without bounds, constants or lets to flip)."""
    out = None
    rng = g.rng
    if op == "disjunction":
        out = _disjunction(g, spec)
    elif op == "timing":
        out = _timing(rng, spec)
    elif op == "predicate":
        out = _predicate(rng, spec, g.clear)
    elif op == "let":
        out = _let(rng, spec)
    return out if out is not None else _conjunction(g, robot)


# ---------------------------------------------------------------- one run


def run_case(seed: int, sc: Scenario | None = None, ops: tuple[str, ...] = OPS, until: float = UNTIL_S,
             clear_paths: bool = False) -> Outcome:
    """The run ``seed`` draws (edit kinds from ``ops``; keep-outs off the routes with ``clear_paths``); its
    verdicts and invariants."""
    sc = sc or load_scenario(LAB)
    g = Gen(seed, clear_paths)
    rng = g.rng
    base, spec = base_spec(g)
    picks = sorted(round(rng.uniform(0.5, 35.0), 2) for _ in range(rng.randint(1, 3)))
    edits = sorted(round(rng.uniform(1.0, 30.0), 2) for _ in range(rng.randint(1, 3)))
    kinds = [rng.choice(ops) for _ in edits]
    out = Outcome(seed, base, picks=list(picks))
    rec = _Records()
    s = Session(sc, spec, log=rec)
    inv: dict[tuple, list] = {}  # (prop, armed_at, text) -> [text, first h in window, worst h]
    checks = [c for c in CHECKPOINTS_S if c <= until]
    while checks:
        if picks and s.t >= picks[0] - 1e-9:
            s.event("pick")
            picks.pop(0)
        if edits and s.t >= edits[0] - 1e-9:
            edits.pop(0)
            op = kinds.pop(0)
            x = s.world.state()
            text = edit_text(g, op, s.executor.spec_text, (float(x[0]), float(x[1])))
            try:
                res = s.modify(text)
                outcome = ",".join(f.kind for f in res.feedback)
            except (SpecError, RetaskError) as e:  # e.g. a window emptied: refused, nothing changes
                outcome = f"refused: {e.kind}"
            out.edits.append((round(s.t, 2), op, text if len(text) < 90 else text[:87] + "...", outcome))
        r = s.step()
        _watch_g(r, inv, s.executor)
        if s.t >= checks[0] - 1e-9:
            checks.pop(0)
            out.checks.append((round(s.t, 2), check_records(rec.messages).satisfied_so_far, r.satisfied_so_far))
    out.holding_g = sum(1 for v in inv.values() if v[1] >= 0.0)
    out.worst_h = min((v[2] for v in inv.values() if v[1] >= 0.0), default=float("inf"))
    out.dips = [(v[0], k[1], round(v[2], 4)) for k, v in inv.items() if v[1] >= 0.0 and v[2] < -BARRIER_TOL]
    return out


def _watch_g(r, g: dict, ex) -> None:
    """Per G instance inside its window, while the followed alternative needs it: its h at the first such
    sample, and the worst h since. Why "followed": a disjunction met by another alternative does not need
    this one's invariant (Psi | Psi' holds by Psi'), so its barrier is rightly no longer enforced."""
    followed = ex.run_props(ex.runs[r.followed]) if ex.runs else set()
    for p in r.props:
        if (p.kind != "G" or p.window is None or p.armed_at is None or not p.window[0] <= r.t <= p.window[1]
                or p.name not in followed):
            continue
        key = (p.name, p.armed_at, p.text)  # a predicate edit starts a new version: held or not anew
        v = g.get(key)
        if v is None:
            g[key] = [p.text, p.robustness, p.robustness]
        else:
            v[2] = min(v[2], p.robustness)
