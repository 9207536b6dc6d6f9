"""The paper's four online modifications (§V-B) on the simulated Stretch, as shipped scripts.

Each demo runs headless with an MCAP log; satisfaction is recomputed here from the logged states and
entity positions (distances and bearings by hand, trigger rising edges by hand), independently of the
executor's bookkeeping and of sim2d.task.monitor. The physical outcome (object grasped, carried, released
onto a depot) is checked separately from the STL verdict.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest

from sim2d.task.mcap_log import read_log
from sim2d.task.monitor import check_file
from sim2d.task.runner import run

ROOT = Path(__file__).resolve().parents[1]
LAB = ROOT / "static" / "scenarios" / "lab.toml"
LAB_FAR = ROOT / "static" / "scenarios" / "lab_far.toml"
SCRIPTS = ROOT / "static" / "scripts"
EPS = 1e-6
CONTACT = 0.17 + 0.1  # base radius + cone radius


class Run:
    def __init__(self, summary: dict, msgs: dict):
        self.sm = summary
        self.msgs = msgs
        st = msgs["/state"]
        self.t = np.array([m["t"] for m in st])
        for k in ("x", "y", "theta", "d", "z", "beta"):
            setattr(self, k, np.array([m["state"][k] for m in st]))
        self.ent = {n: np.array([m["entities"][n] for m in st]) for n in st[0]["entities"]}
        self.events = {e: np.array([e in m["events"] for m in st]) for e in ("pick",)}
        self.placed_on = st[-1]["placed_on"]
        self.followed = np.array([m["followed"] for m in msgs["/control"]])

    def dist(self, e):
        return np.hypot(self.ent[e][:, 0] - self.x, self.ent[e][:, 1] - self.y)

    def bearing(self, e):
        a = self.theta - np.arctan2(self.ent[e][:, 1] - self.y, self.ent[e][:, 0] - self.x) + math.pi / 2
        return np.abs(np.mod(a + math.pi, 2 * math.pi) - math.pi)

    def ez(self, e):
        return self.ent[e][:, 2]


def rising(mask):
    prev = np.concatenate([[False], mask[:-1]])
    return np.flatnonzero(mask & ~prev)


def first(r: Run, mask, lo, hi):
    """Time of the first sample in [lo, hi] where mask holds, else None (also None if hi is beyond the log)."""
    sel = np.flatnonzero(mask & (r.t >= lo - EPS) & (r.t <= hi + EPS))
    return float(r.t[sel[0]]) if sel.size else None


def collect(r: Run, obj="obj1", dep="dep1", pick_bound=30.0, retract_d=0.2, t_from=0.0):
    """Ψ_collect by hand: [(name, armed_at, deadline, met_at)] for every armed obligation."""
    out = []
    d_obj, th_obj, d_dep, th_dep = r.dist(obj), r.bearing(obj), r.dist(dep), r.bearing(dep)
    after = r.t >= t_from - EPS
    for i in rising(r.events["pick"] & after):
        te = r.t[i]
        out.append(("pick", te, te + pick_bound, first(r, d_obj < 1, te, te + pick_bound)))
    for i in rising((d_obj < 1) & after):
        te = r.t[i]
        out.append(("align", te, te + 15, first(r, th_obj < 0.1, te, te + 15)))
    for i in rising((d_obj < 1) & (th_obj < 0.1) & after):
        te = r.t[i]
        reach = (np.abs(r.z - r.ez(obj)) < 0.05) & (np.abs(r.d - d_obj) < 0.05)
        out.append(("extend", te, te + 10, first(r, reach, te, te + 10)))
        out.append(("grasp", te, te + 15, first(r, r.beta < 1, te + 10, te + 15)))
    for i in rising((r.beta < 1) & after):
        te = r.t[i]
        goal = (d_dep < 1) & (r.d < retract_d) & (np.abs(r.z - r.ez(dep)) < 0.1)
        tm = first(r, goal, te, te + 25)
        if tm is not None:
            held = r.beta[(r.t >= te - EPS) & (r.t < tm - EPS)] < 1
            tm = tm if held.all() else None
        out.append(("retract", te, te + 25, tm))
    for i in rising((d_dep < 1) & after):
        te = r.t[i]
        place = (th_dep < 0.1) & (np.abs(r.d - d_dep) < 0.05)
        out.append(("deposit", te, te + 20, first(r, place, te, te + 20)))
        out.append(("release", te, te + 25, first(r, r.beta > 3, te + 20, te + 25)))
    return out


def all_met(obls):
    return all(m is not None for *_, m in obls)


def run_demo(tmp_path_factory, n, scenario=LAB):
    log = tmp_path_factory.mktemp(f"demo{n}") / "run.mcap"
    sm = run(scenario, script=SCRIPTS / f"demo{n}.toml", log_path=str(log))
    r = Run(sm, read_log(log))
    r.path = str(log)
    return r


@pytest.fixture(scope="module")
def demo0(tmp_path_factory):
    return run_demo(tmp_path_factory, 0)


@pytest.fixture(scope="module")
def demo1(tmp_path_factory):
    return run_demo(tmp_path_factory, 1, LAB_FAR)


@pytest.fixture(scope="module")
def demo2(tmp_path_factory):
    return run_demo(tmp_path_factory, 2)


@pytest.fixture(scope="module")
def demo3(tmp_path_factory):
    return run_demo(tmp_path_factory, 3)


@pytest.fixture(scope="module")
def demo4(tmp_path_factory):
    return run_demo(tmp_path_factory, 4)


def _phases(obls):
    return [name for name, *_ in obls]


# ---------------------------------------------------------------- demo 0: Ψ_collect as written


def test_demo0_satisfied_without_warnings(demo0):
    obls = collect(demo0)
    assert {"pick", "align", "extend", "grasp", "retract", "deposit", "release"} <= set(_phases(obls)), obls
    assert all_met(obls), obls
    assert demo0.sm["satisfied"] and demo0.sm["executor"]["satisfied_so_far"]
    assert demo0.sm["warnings"] == []
    assert demo0.sm["final"]["contacts"] == {"wall": 0, "cone": 0}


def test_demo0_object_delivered(demo0):
    assert demo0.placed_on.get("obj1") == "dep1", demo0.sm["world_events"]


# ---------------------------------------------------------------- demo 1: too far, F[0,30] -> F[0,45]


def test_demo1_warns_then_timing_modification_satisfies(demo1):
    t_mod = demo1.sm["modifications"][0]["t"]
    assert demo1.sm["modifications"][0]["kinds"] == ["timing"]
    warn = [w for w in demo1.sm["warnings"] if w["kind"] == "deadline" and "d_obj < 1" in w["text"]]
    assert warn and warn[0]["t"] < t_mod, demo1.sm["warnings"]
    sugg = re.search(r"F\[0,\s*(\d+(?:\.\d+)?)\]\(d_obj < 1\)", warn[0]["suggestion"])
    assert sugg and float(sugg.group(1)) > 30
    obls = collect(demo1, pick_bound=45.0)
    assert all_met(obls), obls
    pick = [o for o in obls if o[0] == "pick"][0]
    assert pick[3] - pick[1] > 30.0  # the original F[0,30] would have been missed
    assert demo1.sm["satisfied"]


def test_demo1_object_delivered(demo1):
    assert demo1.placed_on.get("obj1") == "dep1", demo1.sm["world_events"]


# ---------------------------------------------------------------- demo 2: predicate changes


def test_demo2_predicate_changes_satisfied(demo2):
    mod = demo2.sm["modifications"][0]
    assert mod["kinds"] == ["predicate"] and mod["t"] < 5.0
    spec = demo2.sm["final"]["spec"]
    assert "d_obj2 < 1 -> F[0,15](theta_obj2 < 0.1)" in spec  # the trigger of Ψ_align changed too
    assert not re.search(r"\bd_obj\b", spec) and "d < 0.05" in spec
    obls = collect(demo2, obj="obj2", retract_d=0.05)
    assert {"pick", "align", "extend", "grasp", "retract", "deposit", "release"} <= set(_phases(obls)), obls
    assert all_met(obls), obls
    assert demo2.sm["satisfied"]
    # the arm is retracted below 0.05 when the carry ends (the U is met)
    t_carry = [o for o in obls if o[0] == "retract"][-1][3]
    assert demo2.d[np.searchsorted(demo2.t, t_carry - EPS)] < 0.05


def test_demo2_object2_delivered(demo2):
    assert demo2.placed_on.get("obj2") == "dep1", demo2.sm["world_events"]
    assert "obj1" not in demo2.placed_on


# ---------------------------------------------------------------- demo 3: conjunction with Ψ_avoid


def test_demo3_cones_are_on_the_unmodified_path(demo0, demo3):
    moves = {m["entity"]: (m["x"], m["y"]) for m in demo3.msgs["/move"]}
    assert set(moves) == {"cone1", "cone2"}
    for c, (cx, cy) in moves.items():
        gap = np.hypot(demo0.x - cx, demo0.y - cy).min()
        assert gap < CONTACT, (c, gap)  # Ψ_collect alone would drive into the cone


def test_demo3_avoids_cones_and_is_satisfied(demo3):
    mod = demo3.sm["modifications"][0]
    assert mod["kinds"] == ["conjunction"]
    gap = min(demo3.dist("cone1").min(), demo3.dist("cone2").min())
    assert gap > 0.3, gap
    assert demo3.sm["final"]["contacts"]["cone"] == 0
    obls = collect(demo3)
    assert all_met(obls), obls
    assert demo3.sm["satisfied"]


def test_demo3_object_delivered(demo3):
    assert demo3.placed_on.get("obj1") == "dep1", demo3.sm["world_events"]


# ---------------------------------------------------------------- demo 4: disjunction with Ψ_collect'


def test_demo4_choice_flips_when_depots_move(demo4):
    mod = demo4.sm["modifications"][0]
    assert mod["kinds"] == ["disjunction"]
    t_move = min(m["t"] for m in demo4.msgs["/move"])
    # the carry towards depot 1 has begun (gripper closed) and branch 0 (depot 1) is followed ...
    assert (demo4.beta[demo4.t < t_move] < 1).any()
    before = demo4.followed[(demo4.t > t_move - 2.0) & (demo4.t < t_move - EPS)]
    assert before.size and set(before.tolist()) == {0}, before
    # ... and right after the depots move, branch 1 (depot 2) is
    after = demo4.followed[(demo4.t > t_move - EPS) & (demo4.t < t_move + 2.0)]
    assert after[-1] == 1 and np.all(np.diff(after) >= 0), after
    ok1 = all_met(collect(demo4, dep="dep1"))
    ok2 = all_met(collect(demo4, dep="dep2"))
    assert ok1 or ok2
    assert demo4.sm["satisfied"]


def test_demo4_object_delivered_to_a_depot(demo4):
    assert demo4.placed_on.get("obj1") in ("dep1", "dep2"), demo4.sm["world_events"]
    # depot 2 was moved close to the robot while it carried the object: that is where it should go
    assert demo4.placed_on.get("obj1") == "dep2"


# ---------------------------------------------------------------- the verdict: monitor (from the log file) = executor


def test_demo_verdicts_agree(demo0, demo1, demo2, demo3, demo4):
    for d in (demo0, demo1, demo2, demo3, demo4):
        mon = check_file(d.path)  # the log file alone
        assert mon.satisfied == d.sm["satisfied"] == d.sm["executor"]["satisfied_so_far"] is True
        assert mon.satisfied_so_far and [o.to_dict() for o in mon.obligations] == d.sm["obligations"]


# ---------------------------------------------------------------- the step-time summary (speed itself: bench/step.py)


def test_demo_summaries_report_every_step_time(demo0, demo3, demo4):
    for d in (demo0, demo3, demo4):
        st = d.sm["step_ms"]
        assert st["n"] == len(d.t) - 1 or st["n"] == len(d.t), (st["n"], len(d.t))
        assert 0 < st["median"] <= st["p99"] <= st["max"] and 0 < st["executor_median"] <= st["executor_p99"]
        assert st["executor_median"] <= st["median"]  # the executor's share of the whole step
