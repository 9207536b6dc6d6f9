"""The API's telemetry fanout (console/fanout.py) never takes more than FANOUT_DUTY of its loop: every push
is followed by a rest as long as the push took (at 0.5), so subscribers that ask for more than the machine
can send get the latest later, and a run_stop frame always finds the loop free half of the time.

On a fake clock: the "send" advances it, the rests are recorded, so nothing here depends on the machine."""

from __future__ import annotations

import asyncio
from types import SimpleNamespace

import pytest
from websockets.protocol import State

import console.fanout as fanout

SEND_S = 0.004  # what one subscriber's send costs on the fake clock


class _Clock:
    def __init__(self):
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


class _Ws:
    """A subscriber's connection as the fanout reads it: open, nothing unsent."""

    protocol = SimpleNamespace(state=State.OPEN)
    transport = SimpleNamespace(get_write_buffer_size=lambda: 0)


def _ws():
    return _Ws()


@pytest.fixture
def fake(monkeypatch):
    clock = _Clock()
    rests: list[float] = []
    sent: list[int] = []
    real_sleep = asyncio.sleep

    def broadcast(ready, data, text=True):
        sent.append(len(ready))
        clock.t += SEND_S * len(ready)

    async def sleep(d):
        if d > 0:
            rests.append(d)
            clock.t += d
        await real_sleep(0)

    monkeypatch.setattr(fanout.time, "monotonic", clock)
    monkeypatch.setattr(fanout, "broadcast", broadcast)
    monkeypatch.setattr(fanout.asyncio, "sleep", sleep)
    return clock, rests, sent, real_sleep


def _run(fan, pushes: int, real_sleep) -> None:
    async def main():
        task = asyncio.ensure_future(fan.run())
        for _ in range(100_000):
            if fan.pushes >= pushes:
                break
            await real_sleep(0)
        task.cancel()
        try:
            await task
        except asyncio.CancelledError:
            pass

    asyncio.run(main())


def test_every_push_is_followed_by_a_rest_as_long_as_it(fake):
    clock, rests, sent, real_sleep = fake
    version = [0]
    fan = fanout.TelemetryFanout(lambda seq: f'{{"seq":{seq}}}', lambda: version[0], max_push_hz=100.0)
    subs = [_ws() for _ in range(40)]
    for ws in subs:
        fan.add(ws, 60.0)  # 40 subscribers that want the latest 60 times a second
    t0 = clock.t
    _run(fan, 12, real_sleep)
    assert fan.pushes >= 12 and sum(sent) >= (fan.pushes - 1) * len(subs)  # the last one may be cut by the cancel
    assert fan.busy_s == pytest.approx(SEND_S * len(subs) * (fan.pushes - 1))  # whole pushes, each to all
    # the pushes' own slices yield with sleep(0) (not recorded); each push's rest equals its time
    push_s = SEND_S * len(subs)
    full_rests = [r for r in rests if r == pytest.approx(push_s * (1 - fanout.FANOUT_DUTY) / fanout.FANOUT_DUTY)]
    assert len(full_rests) >= fan.pushes - 2  # every whole push but the one the cancel cut
    assert fan.busy_s / (clock.t - t0) <= fanout.FANOUT_DUTY + 1e-6


def test_a_push_runs_inside_the_busy_section_it_was_given(fake):
    clock, rests, sent, real_sleep = fake
    inside: list[bool] = []
    depth = [0]

    class Busy:
        def __enter__(self):
            depth[0] += 1

        def __exit__(self, *exc):
            depth[0] -= 1

    def text(seq):
        inside.append(depth[0] == 1)
        return "{}"

    fan = fanout.TelemetryFanout(text, lambda: 0, max_push_hz=100.0, busy=Busy)
    fan.add(_ws(), 20.0)
    _run(fan, 3, real_sleep)
    assert inside and all(inside) and depth[0] == 0
