"""Issue 7, soak: the lab Session at accelerated speed with random events, moves and valid and invalid
modifications every few simulated seconds.

Bounded for CI: the issue asks for one hour of simulated time; the loop stops at SIM_S (one hour) or after
WALL_BUDGET_S of wall time, whichever comes first, but never before MIN_SIM_S (however loaded the machine).
On this 2-core machine the Session runs ~75x real time with the edits (a full simulated hour in ~50 s when
the machine is otherwise idle). The printed summary (pytest -s) gives simulated seconds per wall second,
step p99 and memory.

Asserted: no exception but RetaskError from an operator action and none at all from a step (no run-stop);
history capped by ExecutorOptions.history_limit, warning log capped, step-time buffers capped; memory
(RSS and live Python objects) flat between the first and the last checkpoints; every
accepted modification in the MCAP log, in order.
"""

from __future__ import annotations

import gc
import os
import random
import re
import time
from pathlib import Path

import _corpus as C
import numpy as np
import pytest

from core.automata import start_budget_worker
from core.errors import RetaskError
from core.runtime import ExecutorOptions
from sim2d.robot.scenario import load_scenario
from sim2d.task.mcap_log import McapLog, read_log
from sim2d.task.session import Session

ROOT = Path(__file__).resolve().parents[1]
LAB_SC = load_scenario(ROOT / "static" / "scenarios" / "lab.toml")
COLLECT = (ROOT / "static" / "specs" / "collect.stl").read_text(encoding="utf-8")

SIM_S = 3600.0
WALL_BUDGET_S = 60.0
MIN_SIM_S = 900.0
HISTORY_LIMIT = 60
CHUNK = 20  # control steps between operator actions checks (1 simulated second)
PLACES = {"cone1": [(6.0, 7.6), (9.0, 5.0), (4.0, 1.2), (8.0, 2.0)], "cone2": [(6.6, 7.6), (3.0, 6.0)],
          "dep2": [(1.5, 7.0), (1.0, 4.0), (10.5, 1.0)], "dep1": [(2.0, 1.2), (3.0, 1.0)]}


def _rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def _valid_edit(rng: random.Random, s: Session) -> tuple[str, bool]:
    """A modification that should be accepted: (text, replace_spec)."""
    ex = s.executor
    cur = ex.spec_text
    n_parts = sum(len(r.components) for r in ex.runs)
    if n_parts > 9 or len(ex.runs) > 3:  # keep the task (and the step cost) bounded: start over
        return COLLECT, True
    r = rng.randrange(5)
    if r == 0 and re.search(r"G\(pick -> F\[0,\d+\]", cur):
        return re.sub(r"G\(pick -> F\[0,\d+\]", f"G(pick -> F[0,{rng.randrange(25, 60)}]", cur, count=1), False
    if r == 1 and re.search(r"\(d_obj < [\d.]+\)", cur):  # the pick obligation's predicate
        return re.sub(r"\(d_obj < [\d.]+\)", f"(d_obj < {rng.choice(('1', '1.1', '1.2', '0.9'))})", cur, count=1), False
    if r == 2:
        return f"& G[0,{rng.randrange(5, 120)}](dist(cone1) > 0.2)", False
    if r == 3:
        return f"| G(pick -> F[0,{rng.randrange(20, 60)}](d_obj2 < 1))", False
    return f"& G[0,{rng.randrange(5, 60)}](dist(cone2) > 0.2 & dist(cone1) > 0.2)", False


def _invalid_edit(rng: random.Random, s: Session) -> str:
    cur = s.executor.spec_text
    r = rng.randrange(6)
    if r == 0:
        return C.mutate(cur, rng)
    if r == 1:
        return cur[: rng.randrange(len(cur))]
    if r == 2:
        return "& " + C.mutate("G[0,100](dist(cone1) > 0.3)", rng)
    if r == 3:
        return C.random_unicode(rng, 30)
    if r == 4:
        return "G(pick -> F[0,30](d_obj < 1))"  # valid, but not a modification of the running spec
    return rng.choice([t for _, t in C.special_inputs()])


@pytest.mark.slow
def test_soak_lab_session_with_random_events_and_edits(tmp_path):
    start_budget_worker()
    rng = random.Random(20240607)
    log_path = tmp_path / "soak.mcap"
    log = McapLog(log_path)
    s = Session(LAB_SC, options=ExecutorOptions(history_limit=HISTORY_LIMIT), log=log)
    accepted: list[str] = []
    counts = {"valid_refused": 0, "invalid": 0, "invalid_accepted": 0, "events": 0, "moves": 0,
              "moves_refused": 0, "replaces": 0}
    checkpoints: list[dict] = []
    next_action = 2.0
    next_check = 0.0
    t_wall0 = time.perf_counter()
    wall = 0.0
    while s.t < SIM_S and (wall < WALL_BUDGET_S or s.t < MIN_SIM_S):
        s.step(CHUNK)
        assert s.stopped is None
        if s.t >= next_action:
            next_action = s.t + rng.uniform(1.0, 5.0)
            kind = rng.randrange(10)
            try:
                if kind < 3:
                    s.event("pick")
                    counts["events"] += 1
                elif kind == 3:
                    ent = rng.choice(sorted(PLACES))
                    x, y = rng.choice(PLACES[ent])
                    try:
                        s.move(ent, x, y)
                        counts["moves"] += 1
                    except RetaskError:  # e.g. the robot stands there, or the depot's object is held
                        counts["moves_refused"] += 1
                elif kind < 7:
                    text, repl = _valid_edit(rng, s)
                    try:
                        res = s.modify(text, replace_spec=repl)
                    except RetaskError:
                        counts["valid_refused"] += 1
                    else:
                        assert res.ok
                        accepted.append(text)
                        counts["replaces"] += repl
                else:
                    text = _invalid_edit(rng, s)
                    try:
                        s.modify(text)
                    except RetaskError:
                        counts["invalid"] += 1
                    else:
                        accepted.append(text)
                        counts["invalid_accepted"] += 1
            except RetaskError as e:  # an operator action may be refused, never crash anything
                assert e.message
        wall = time.perf_counter() - t_wall0
        if s.t >= next_check:
            next_check = s.t + 60.0
            gc.collect()
            ex = s.executor
            stats = s.step_stats()
            checkpoints.append({
                "t": s.t, "wall": wall, "rss": _rss_mb(), "objects": len(gc.get_objects()),
                "history": len(ex.history), "warn_log": len(ex.board.log), "props": len(ex.props),
                "step_buf": len(s._step_ms), "exec_median": stats["executor"]["median"],
            })
            assert len(ex.history) <= HISTORY_LIMIT
            assert len(ex.board.log) <= 2000
    log.close()
    sim = s.t
    stats = s.step_stats()
    # -- coverage of the run
    assert sim >= min(SIM_S, MIN_SIM_S), f"only {sim:.0f} s simulated in {wall:.0f} s"
    n_valid = len(accepted) - counts["invalid_accepted"]
    assert n_valid > sim / 30 and counts["invalid"] > sim / 40 and counts["events"] > sim / 30, counts
    assert counts["valid_refused"] == 0, counts  # the valid edits really are valid
    # -- bounded: history, warning log, buffers
    ex = s.executor
    assert len(ex.history) == min(HISTORY_LIMIT, len(accepted))
    assert [h.spec_text for h in ex.history] == [m["spec"] for m in s.modifications[-len(ex.history):]]
    assert s._step_ms.maxlen and s._exec_ms.maxlen and len(s._step_ms) == min(s.steps, s._step_ms.maxlen)
    # -- every accepted modification is in the log, in order
    logged = read_log(log_path)["/modification"]
    assert [m["text"] for m in logged] == accepted
    # -- memory and step time flat: compare the checkpoints after warm-up (the first 3 minutes)
    warm = [c for c in checkpoints if c["t"] >= 180.0]
    assert len(warm) >= 5, checkpoints
    first, last = warm[0], warm[-1]
    rss_growth = last["rss"] - first["rss"]
    obj_growth = last["objects"] - first["objects"]
    per_hour = 3600.0 / max(last["t"] - first["t"], 1.0)
    # Session.modifications/feedback keep one small dict per accepted edit (by design, for the runner's
    # summary): that is the only per-edit growth allowed, a few objects each
    assert obj_growth < 40 * len(accepted) + 20_000, (obj_growth, len(accepted))
    # measured ~10 MB per simulated hour, almost all of it the Session's step-time deques (maxlen 200 000
    # each: they stop growing after 2.8 simulated hours)
    assert rss_growth * per_hour < 60.0, f"RSS grows {rss_growth:.1f} MB in {last['t'] - first['t']:.0f} s"
    p99 = stats["executor"]["p99"]  # printed, not asserted: step time is bench/step.py's figure
    print(f"\nsoak: {sim:.0f} s simulated in {wall:.1f} s wall ({sim / wall:.0f} sim-s per wall-s), "
          f"{s.steps} steps; accepted {len(accepted)} edits ({counts['replaces']} replaces), refused "
          f"{counts['invalid']} invalid + {counts['valid_refused']} valid, {counts['events']} events, "
          f"{counts['moves']} moves; step median {stats['step']['median']:.2f} ms p99 {stats['step']['p99']:.2f} ms "
          f"(executor p99 {p99:.2f} ms); RSS {first['rss']:.0f} -> {last['rss']:.0f} MB, objects "
          f"{first['objects']} -> {last['objects']}; history {len(ex.history)}/{HISTORY_LIMIT}, "
          f"warning log {len(ex.board.log)}")
    assert np.isfinite(sim)
