"""Issue 10 §4: numbers are validated (finite, in range, any size of JSON integer) with an error naming
the field; the spec cap is 64 KiB of UTF-8; refused requests are logged through one rate limit for the
whole server; docs/api.md states the limits the code enforces."""

from __future__ import annotations

import json
import logging
import re
import time

import pytest
from conftest import LAB, ROOT, ApiClient, FakeClock

from console import api
from console.loop import MAX_STEP_N
from console.wire import COORD_LIMIT, SPEED_PERCENT_MAX, SPEED_PERCENT_MIN
from core.parse import MAX_BYTES

HUGE = "9" * 400
TOKEN = "tok-limits"


@pytest.fixture(scope="module")
def app(make_console_module):
    return make_console_module(LAB, viser=False)


@pytest.fixture
def c(app, api_client):
    return api_client(app)


@pytest.mark.parametrize(
    "req,field",
    [
        (f'{{"id": 1, "op": "move", "entity": "dep2", "x": {HUGE}, "y": 1}}', "x"),
        (f'{{"id": 1, "op": "move", "entity": "dep2", "x": 1, "y": -{HUGE}}}', "y"),
        (f'{{"id": 1, "op": "subscribe", "rate_hz": {HUGE}}}', "rate_hz"),
        (f'{{"id": 1, "op": "step", "n": {HUGE}}}', "n"),
        ('{"id": 1, "op": "move", "entity": "dep2", "x": 1e400, "y": 1}', "x"),  # JSON's 1e400 is inf
        ('{"id": 1, "op": "subscribe", "rate_hz": -1e400}', "rate_hz"),
        ('{"id": 1, "op": "move", "entity": "dep2", "x": 10000, "y": 1}', "x"),
        ('{"id": 1, "op": "subscribe", "rate_hz": 61}', "rate_hz"),
        (f'{{"id": 1, "op": "event", "name": "pick", "value": {HUGE}}}', "value"),
        (f'{{"id": 1, "op": "run_stop", "reason": {HUGE}}}', "reason"),
    ],
)
def test_numbers_of_any_size_get_a_located_bad_request(c, req, field):
    spec0 = c.ok("state")["spec"]
    rep = c.raw(req)
    assert rep["ok"] is False and rep["error"]["kind"] == "bad_request", rep
    assert rep["error"]["field"] == field
    op = json.loads(req)["op"]
    assert rep["error"]["message"].startswith(f"{op}.{field} "), rep
    assert len(rep["error"]["message"]) < 200 and HUGE not in rep["error"]["message"]
    assert c.ok("ping") == {"pong": True}
    st = c.ok("state")
    assert st["spec"] == spec0 and st["console"]["mode"] == "paused" and st["t"] == 0.0


def test_in_range_numbers_still_work(c):
    assert c.ok("subscribe", rate_hz=60)["rate_hz"] == 60.0
    assert c.ok("unsubscribe")["subscribed"] is False
    assert c.ok("move", entity="dep2", x=3, y=1.0) == {"entity": "dep2", "x": 3.0, "y": 1.0}


def test_an_integer_beyond_jsons_conversion_limit_is_bad_json_not_internal(c):
    rep = c.raw('{"id": 1, "op": "move", "entity": "dep2", "x": %s, "y": 1}' % ("9" * 5000))
    assert rep["ok"] is False and rep["error"]["kind"] == "bad_json", rep


def test_spec_cap_is_64_kib_of_utf8(c):
    rep = c.call("modify", spec="é" * 40_000, dry_run=True)  # 40 000 characters, 80 000 bytes
    assert rep["ok"] is False and rep["error"]["kind"] == "too_large", rep
    assert rep["error"]["field"] == "spec" and "80000 bytes" in rep["error"]["message"]
    rep = c.call("modify", spec="x" * (MAX_BYTES + 1), dry_run=True)
    assert rep["ok"] is False and rep["error"]["kind"] == "too_large", rep
    rep = c.call("modify", spec="x" * MAX_BYTES, dry_run=True)  # at the cap: read (and refused as a spec)
    assert rep["ok"] is False and rep["error"]["kind"] == "spec", rep


def test_refused_requests_are_logged_through_one_global_rate_limit(make_console, clocked_api, caplog):
    """4 connections send 300 unauthorized requests each. On a clock that stands still the log gets exactly
    the burst of lines and summary lines account for every one left out; a second later on that clock, the
    rate's worth more lines get through."""
    caplog.set_level(logging.INFO, logger="retask.console.api")
    app = make_console(LAB, token=TOKEN, viser=False)
    clock = FakeClock()
    url = clocked_api(app, clock)
    clients = [ApiClient(url) for _ in range(4)]

    def flood(n: int) -> None:
        for cl in clients:
            for i in range(n):
                cl.send_raw(json.dumps({"id": i, "op": "pause"}))
        for cl in clients:
            reps = [cl.reply() for _ in range(n)]
            assert {r["error"]["kind"] for r in reps} == {"unauthorized"}

    def counts() -> tuple[int, int]:
        msgs = [r.getMessage() for r in caplog.records if r.name == "retask.console.api"]
        lines = sum("refused (missing or wrong token)" in m for m in msgs)
        left_out = sum(int(m.split()[1]) for m in msgs if re.match(r"api: \d+ more refused request", m))
        return lines, left_out

    def settled(total: int) -> tuple[int, int]:  # the summary line comes REFUSED_LOG_SUMMARY_S later
        deadline = time.monotonic() + 90
        while sum(counts()) < total and time.monotonic() < deadline:
            time.sleep(0.05)
        return counts()

    try:
        flood(300)
        burst = int(api.REFUSED_LOG_BURST)
        assert settled(1200) == (burst, 1200 - burst)
        clock.advance(1.0)
        flood(20)
        assert settled(1280) == (burst + int(api.REFUSED_LOG_PER_S), 1280 - burst - int(api.REFUSED_LOG_PER_S))
        assert clients[0].ok("ping")["pong"]  # and the connections carry on
    finally:
        for cl in clients:
            cl.close()


# ---------------------------------------------------------------------------------------------- docs


def _doc_limits() -> dict[str, str]:
    """The "Limits and defaults" table of docs/api.md: {limit: value}."""
    text = (ROOT / "docs" / "api.md").read_text(encoding="utf-8")
    section = text.split("## Limits and defaults", 1)[1]
    rows = {}
    for line in section.splitlines():
        cells = [x.strip() for x in re.split(r"(?<!\\)\|", line.strip()[1:-1])] if line.startswith("|") else []
        if len(cells) >= 2 and cells[0] not in ("limit", "---"):
            rows[cells[0]] = " | ".join(cells[1:])
    return rows


def _num(s: str) -> float:
    return float(s.replace(" ", "").replace("\u202f", "").replace(",", ""))


def test_docs_state_the_limits_the_code_enforces(c):
    rows = _doc_limits()
    m = re.fullmatch(r"([\d ,]+) / s per connection, burst ([\d ,]+)", rows["request rate"])
    assert m, rows["request rate"]
    assert (_num(m[1]), _num(m[2])) == (api.RATE_PER_S, api.RATE_BURST)
    m = re.fullmatch(r"(\d+) KiB \(([\d ,]+) bytes of UTF-8\)", rows["spec text"])
    assert m, rows["spec text"]
    assert int(m[1]) * 1024 == _num(m[2]) == MAX_BYTES
    m = re.match(r"(\d+) MiB \(error reply\); frames above (\d+) MiB close", rows["request size"])
    assert m and (int(m[1]) << 20, int(m[2]) << 20) == (api.MAX_MESSAGE_BYTES, api.MAX_FRAME_BYTES)
    m = re.fullmatch(r"(\d+) – (\d+)", rows["`speed` percent"])
    assert m and (int(m[1]), int(m[2])) == (SPEED_PERCENT_MIN, SPEED_PERCENT_MAX)
    m = re.fullmatch(r"1 – (\d+) per request", rows["`step` n"])
    assert m and int(m[1]) == MAX_STEP_N
    m = re.search(r"\\\|y\\\| < ([\d ,]+) m", rows["`move` coordinates"])
    assert m and _num(m[1]) == COORD_LIMIT
    m = re.fullmatch(r"(\d+) – (\d+) Hz \(default (\d+)\)", rows["telemetry rate"])
    assert m and tuple(map(float, m.groups())) == (*api.TELEMETRY_HZ_RANGE, api.TELEMETRY_HZ_DEFAULT)
    m = re.fullmatch(r"string ≤ (\d+) characters or integer \\\|id\\\| < 2\^(\d+)", rows["`id`"])
    assert m and int(m[1]) == api.MAX_ID_CHARS
    big, ok = 2 ** int(m[2]), 2 ** (int(m[2]) - 1)  # through the API: the limit the docs state is enforced
    assert c.raw(json.dumps({"id": big, "op": "ping"}))["error"]["kind"] == "bad_request"
    assert c.raw(json.dumps({"id": ok, "op": "ping"})) == {"id": ok, "ok": True, "result": {"pong": True}}
    assert c.raw(json.dumps({"id": "x" * (api.MAX_ID_CHARS + 1), "op": "ping"}))["error"]["kind"] == "bad_request"
    m = re.fullmatch(r"([\d ,]+) lines / s for the whole server, burst ([\d ,]+); the rest counted",
                     rows["refused-request log"])
    assert m and (_num(m[1]), _num(m[2])) == (api.REFUSED_LOG_PER_S, api.REFUSED_LOG_BURST)


def test_docs_error_table_states_the_same_limits():
    text = (ROOT / "docs" / "api.md").read_text(encoding="utf-8")
    rate = re.search(r"\| `rate_limited` \| more than ([\d ,]+) requests per second \(burst ([\d ,]+)\)", text)
    assert rate and (_num(rate[1]), _num(rate[2])) == (api.RATE_PER_S, api.RATE_BURST)
    assert api.RATE_MESSAGE == f"too many requests: at most {_num(rate[1]):g} per second (burst {_num(rate[2]):g})"
    big = re.search(r"\| `too_large` \| request above (\d+) MiB, or a spec above (\d+) KiB of UTF-8", text)
    assert big and int(big[1]) << 20 == api.MAX_MESSAGE_BYTES and int(big[2]) * 1024 == MAX_BYTES
