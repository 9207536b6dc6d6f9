"""How well the predictor's warnings foretell what then happens (core/predict.py, issue 13 section 2).

Generated runs of Ψ_collect on the lab scenario: random start pose and object position, the pick deadline
F[0,D] with D from 0.5x to 2x the time the robot needs (measured first in a run with a loose bound), and a
random mid-run edit (another pick bound, or the depot moved, or none). Each run uses the session's
in-line predictor (``predict="sync"``, refreshed every simulated second and after every action).

Scored per obligation instance (a proposition and its arming time): a *violation* counts as foretold when a
deadline / predicted-miss / impossible / conflict warning about it stood at least LEAD_S before it; warnings
standing before an edit or move that came before the outcome are not counted (the edit changed the task).
Violations an edit made less than LEAD_S before they happened cannot be foretold that early: they are
counted apart (``edit_caused``; ``recall_all_pct`` includes them). A *false alarm* is an instance that was
warned about and then met. Goal: recall >= 95 %, false alarms <= 5 %
of the warned instances, median lead >= 5 s.

    .venv/bin/python bench/warnings.py [--runs N] [--seed S] [--quick] [--json] [--verbose]
"""

from __future__ import annotations

import random
import sys

from _common import emit, median

from sim2d.robot.scenario import load_scenario
from sim2d.task.session import Session

SCENARIO = "static/scenarios/lab.toml"
LEAD_S = 3.0
KINDS = ("deadline", "predicted-miss", "impossible", "conflict")
COLLECT = open("static/specs/collect.stl").read()  # noqa: SIM115 - read once at import
PICK = "F[0,30](d_obj < 1)"
assert PICK in COLLECT


def spec(bound: float) -> str:
    return COLLECT.replace(PICK, f"F[0,{bound:g}](d_obj < 1)")


def _setup(rng: random.Random) -> dict:
    return {"x": rng.uniform(7.5, 11.5), "y": rng.uniform(1.0, 7.0), "theta": rng.uniform(-3.1, 3.1),
            "obj": (rng.uniform(3.5, 8.5), rng.uniform(2.0, 6.0))}


def _session(sc, setup: dict, bound: float, predict: str) -> Session:
    s = Session(sc.with_robot(x=setup["x"], y=setup["y"], theta=setup["theta"]), spec(bound), predict=predict)
    s.move("obj1", *setup["obj"])
    return s


def pick_need(sc, setup: dict) -> float | None:
    """Seconds from the pick event to d_obj < 1 with a loose bound (no prediction)."""
    s = _session(sc, setup, 200.0, "off")
    s.step(20)
    s.event("pick")
    for _ in range(int(120 / s.dt)):
        s.step()
        st = next(s.executor.pstate[n] for n, p in s.executor.props.items() if p.text.startswith("F[0,200]"))
        if st.met_at is not None:
            return st.met_at - st.armed_at
    return None


def one_run(sc, rng: random.Random, until: float) -> dict | None:
    setup = _setup(rng)
    need = pick_need(sc, setup)
    if need is None:
        return None
    bound = round(need * rng.uniform(0.5, 2.0), 1)
    s = _session(sc, setup, bound, "sync")
    edit = rng.choice(("none", "bound", "depot"))
    t_edit = rng.uniform(3.0, max(4.0, 0.8 * bound))
    instances: dict[tuple[str, float], dict] = {}
    seen: list[tuple[float, str, str]] = []  # (t, prop, text) of every standing warning observation
    edits: list[float] = []
    s.step(20)
    s.event("pick")
    while s.t < until:
        if edit != "none" and not edits and s.t >= t_edit:
            edits.append(s.t)
            if edit == "bound":
                new = round(need * rng.uniform(0.5, 2.0), 1)
                s.modify(s.executor.spec_text.replace(f"F[0,{bound:g}](d_obj < 1)", f"F[0,{new:g}](d_obj < 1)"))
            else:
                moved = (rng.uniform(0.8, 11.0), rng.uniform(0.8, 7.2))
                s.move("dep1", *moved)
                setup["moved"] = moved
        r = s.step()
        for w in r.warnings:
            if w.kind in KINDS and w.prop is not None:
                seen.append((r.t, w.prop, w.text))
        for n, st in s.executor.pstate.items():
            if st.armed_at is None:
                continue
            rec = instances.setdefault((n, st.armed_at), {"met": None, "violated": None})
            if st.met_at is not None and rec["met"] is None:
                rec["met"] = st.met_at
            if st.violated_at is not None and rec["violated"] is None:
                rec["violated"] = st.violated_at
    res = score(instances, seen, edits, s.executor)
    res["setup"] = {**setup, "need": need, "bound": bound, "edit": edit, "t_edit": edits[0] if edits else None}
    return res


def _instance_of(instances, prop: str, t: float):
    """The instance a warning at t about prop speaks of: the one armed and undecided at t, else the next."""
    cands = sorted(a for (n, a) in instances if n == prop)
    cur = None
    for a in cands:
        rec = instances[(prop, a)]
        end = rec["violated"] if rec["violated"] is not None else rec["met"]
        if a <= t and (end is None or end >= t):
            cur = a
        elif a > t and cur is None:
            return a
    return cur


def score(instances, seen, edits, ex) -> dict:
    warned: dict[tuple[str, float], list[float]] = {}
    texts: dict[tuple[str, float], str] = {}
    for t, prop, text in seen:
        a = _instance_of(instances, prop, t)
        if a is not None:
            warned.setdefault((prop, a), []).append(t)
            texts.setdefault((prop, a), f"t = {t:.2f}: {text}")
    out = {"violations": 0, "foretold": 0, "warned": 0, "false_alarms": 0, "leads": [], "instances": 0,
           "edit_caused": 0, "warned_edit_caused": 0, "missed": [], "alarms": []}
    for key, rec in instances.items():
        end = rec["violated"] if rec["violated"] is not None else rec["met"]
        if end is None:
            continue
        out["instances"] += 1
        last_edit = max((e for e in edits if e < end), default=-1.0)
        ts = [t for t in warned.get(key, []) if t >= last_edit]
        if ts:
            out["warned"] += 1
        if rec["violated"] is not None:
            out["violations"] += 1
            if rec["violated"] - last_edit < LEAD_S:  # the edit itself left less than LEAD_S: not foretellable
                out["edit_caused"] += 1
                out["warned_edit_caused"] += bool(ts)
                continue
            early = [t for t in ts if t <= rec["violated"] - LEAD_S]
            if early:
                out["foretold"] += 1
                out["leads"].append(rec["violated"] - min(early))
            else:
                out["missed"].append(f"{ex.props[key[0]].text} armed {key[1]:.2f} violated {rec['violated']:.2f}")
        elif ts:
            out["false_alarms"] += 1
            out["alarms"].append(f"{texts[key]} (met at {rec['met']:.2f})")
    return out


def main(argv: list[str]) -> None:
    runs = 4 if "--quick" in argv else 12
    seed = 13
    for i, a in enumerate(argv):
        if a == "--runs":
            runs = int(argv[i + 1])
        if a == "--seed":
            seed = int(argv[i + 1])
    sc = load_scenario(SCENARIO)
    rng = random.Random(seed)
    tot = {"violations": 0, "foretold": 0, "warned": 0, "false_alarms": 0, "leads": [], "instances": 0,
           "edit_caused": 0, "warned_edit_caused": 0}
    rows = []
    for k in range(runs):
        res = one_run(sc, rng, until=110.0)
        if res is None:
            continue
        rows.append({"run": k, **{n: res[n] for n in ("instances", "violations", "foretold", "warned",
                                                       "false_alarms")}})
        for n in tot:
            tot[n] += res[n]
        if "--verbose" in argv:
            for line in res["missed"]:
                print(f"run {k} not foretold: {line}  {res['setup']}", file=sys.stderr)
            for line in res["alarms"]:
                print(f"run {k} false alarm: {line}  {res['setup']}", file=sys.stderr)
    v, w, ec = tot["violations"], tot["warned"], tot["edit_caused"]
    figures = {
        "rows": rows,
        "runs": len(rows),
        "instances": tot["instances"],
        "violations": v,
        "edit_caused": ec,
        "edit_caused_warned": tot["warned_edit_caused"],
        "recall_pct": 100.0 * tot["foretold"] / (v - ec) if v - ec else 100.0,
        "recall_all_pct": 100.0 * tot["foretold"] / v if v else 100.0,
        "false_alarm_pct": 100.0 * tot["false_alarms"] / w if w else 0.0,
        "false_alarms_of_met_pct": 100.0 * tot["false_alarms"] / max(1, tot["instances"] - v),
        "lead_median_s": median(tot["leads"]) if tot["leads"] else float("nan"),
        "lead_s": LEAD_S,
    }
    emit(figures, argv, title=f"pre-failure warnings vs outcomes ({len(rows)} generated runs, seed {seed})")


if __name__ == "__main__":
    main(sys.argv[1:])
