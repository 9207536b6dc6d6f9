"""The token bucket behind the API's request limit and its refused-log limit (console/ratelimit.py), on a
fake clock: exact counts, no race against the machine."""

from __future__ import annotations

import pytest
from conftest import FakeClock

from console.ratelimit import TokenBucket


def test_the_burst_goes_through_then_nothing_until_time_passes():
    clock = FakeClock()
    b = TokenBucket(rate=10.0, burst=5.0, clock=clock)
    assert [b.take() for _ in range(7)] == [True] * 5 + [False] * 2


def test_the_bucket_refills_at_its_rate_and_never_beyond_its_burst():
    clock = FakeClock()
    b = TokenBucket(rate=8.0, burst=5.0, clock=clock)  # binary fractions below: exact arithmetic
    while b.take():
        pass
    clock.advance(0.3125)  # 2.5 tokens
    assert [b.take() for _ in range(3)] == [True, True, False]
    clock.advance(0.0625)  # the half token left plus half of one more
    assert [b.take() for _ in range(2)] == [True, False]
    clock.advance(3600.0)  # an hour idle: still only the burst
    assert sum(b.take() for _ in range(20)) == 5


def test_a_clock_that_steps_back_neither_refills_nor_drains():
    clock = FakeClock()
    b = TokenBucket(rate=10.0, burst=3.0, clock=clock)
    assert b.take()
    clock.advance(-100.0)
    assert [b.take() for _ in range(3)] == [True, True, False]


@pytest.mark.parametrize("rate,burst", [(-1.0, 5.0), (10.0, 0.5), (float("nan"), 5.0)])
def test_a_bucket_that_could_never_let_anything_through_is_refused(rate, burst):
    with pytest.raises(ValueError, match="token bucket"):
        TokenBucket(rate, burst)
