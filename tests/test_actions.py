"""The GUI's action queue (console/actions.py): click order kept, every action acknowledged, a refusal says
why, a broken action does not stop the ones behind it."""

from __future__ import annotations

import threading

from console.actions import DONE, FAILED, QUEUED, REFUSED, ActionQueue
from core.errors import RetaskError


def test_actions_run_one_at_a_time_in_submission_order_with_acknowledgements():
    q = ActionQueue()
    gate = threading.Event()
    ran: list[int] = []
    running: list[int] = []

    def act(i: int):
        def fn() -> str:
            running.append(i)
            assert len(running) == 1  # never two at once
            if i == 0:
                gate.wait(30)
            ran.append(i)
            running.pop()
            return f"did {i}"

        return fn

    try:
        acks = [q.submit(f"a{i}", act(i), client_id=7) for i in range(20)]
        assert [a.status for a in acks] == [QUEUED] * 20
        assert q.get(acks[5].seq).status == QUEUED  # held behind the first
        gate.set()
        assert q.wait_idle(30)
        assert ran == list(range(20))
        done = [q.get(a.seq) for a in acks]
        assert [d.status for d in done] == [DONE] * 20
        assert [d.detail for d in done] == [f"did {i}" for i in range(20)]
        assert [a.label for a in q.recent(3)] == ["a19", "a18", "a17"]  # newest first
    finally:
        q.close()


def test_a_refusal_says_why_and_a_crash_does_not_stop_the_queue():
    seen: list[int] = []
    q = ActionQueue(on_change=lambda: seen.append(1))
    try:

        def refuse() -> str:
            raise RetaskError("not applied: the simulator run-stopped (wall); Reset first", kind="state")

        def crash() -> str:
            raise ZeroDivisionError("boom")

        a = q.submit("event pick", refuse)
        b = q.submit("broken", crash)
        c = q.submit("after", lambda: "fine")
        r = q.record("RUN-STOP", DONE, "engaged at t = 1.00 s")
        assert q.wait_idle(30)
        assert q.get(a.seq).status == REFUSED
        assert q.get(a.seq).detail == "not applied: the simulator run-stopped (wall); Reset first"
        assert q.get(b.seq).status == FAILED and "ZeroDivisionError" in q.get(b.seq).detail
        assert (q.get(c.seq).status, q.get(c.seq).detail) == (DONE, "fine")
        assert q.get(r.seq).seq > c.seq and q.get(r.seq).status == DONE
        assert len(seen) >= 7  # every submission and every completion redraws the page's list
    finally:
        q.close()
