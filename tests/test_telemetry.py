"""Telemetry stays under 256 KiB a message (issue 10 §3): summaries in `state` and the stream, the rest
through `detail` pages. A client built on websockets' defaults (max_size 1 MiB) stays connected."""

from __future__ import annotations

import json

import pytest
from conftest import LAB

from console.telemetry import LIST_CAP, MAX_TELEMETRY_BYTES, fit, page, summarize

N_PROPS = 80


def many_props(n: int) -> str:
    return "\n& ".join(f"G(pick -> F[0,{30 + i}](d_obj < {1 + i / 100:.2f} & d_dep2 > 0.{i % 10}))" for i in range(n))


def pages(c, what: str) -> list:
    items, offset = [], 0
    while offset is not None:
        r = c.ok("detail", what=what, offset=offset, limit=200)
        assert len(json.dumps(r)) < MAX_TELEMETRY_BYTES
        items += r["items"]
        offset = r["next"]
    return items


def test_a_task_with_many_propositions_is_summarised_and_paged(make_console, api_client):
    app = make_console(LAB, viser=False, spec_text=many_props(N_PROPS))
    c = api_client(app)
    c.ok("event", name="pick")
    c.ok("step", n=2)
    st = c.ok("state")
    assert st["counts"]["props"] == N_PROPS and len(st["props"]) == LIST_CAP
    assert "props" in st["truncated"] and "active" in st["truncated"]
    names = [p["name"] for p in pages(c, "props")]
    assert len(names) == N_PROPS and len(set(names)) == N_PROPS
    assert names[:LIST_CAP] == [p["name"] for p in st["props"]]
    active = pages(c, "active")
    assert len(active) == st["counts"]["active"] > LIST_CAP and all(p["armed_at"] is not None for p in active)
    spec = c.ok("detail", what="spec")
    assert spec["text"] == app.session.executor.spec_text and spec["next"] is None
    for bad in ({"what": "nope"}, {"what": "props", "offset": -1}, {"what": "props", "limit": 0}):
        rep = c.call("detail", **bad)
        assert rep["ok"] is False and rep["error"]["kind"] == "bad_request", rep


def test_a_long_modification_history_keeps_default_clients_connected(make_console, api_client):
    """50 modifications of 25 000 characters each (a commented full spec): ~2.5 MB of history."""
    from websockets.sync.client import connect

    app = make_console(LAB, viser=False, spec_text=many_props(8))
    c = api_client(app)
    pad = "# " + "x" * 25_000 + "\n"
    for k in range(50):
        text = pad + many_props(8).replace("F[0,30]", f"F[0,{31 + k}]", 1)
        r = c.ok("modify", spec=text)
        assert "timing" in r["kinds"], r
    st = c.ok("state")
    assert len(json.dumps(st)) < MAX_TELEMETRY_BYTES
    assert st["counts"]["history"] == 50 and "history" in st["truncated"]
    assert st["history"][-1]["kinds"] == ["timing"] and "F[0,80]" in st["history"][-1]["text"] + st["spec"]
    history = pages(c, "history")
    assert len(history) == 50 and history[-1]["text"].endswith(text[-200:])
    assert all(len(h["text"]) == len(pad) + len(many_props(8)) for h in history)
    with connect(app.api_url, open_timeout=10) as ws:  # websockets' defaults: max_size = 1 MiB
        ws.send(json.dumps({"id": 1, "op": "subscribe", "rate_hz": 20}))
        seen = 0
        while seen < 10:
            raw = ws.recv(timeout=90)
            assert len(raw.encode()) < MAX_TELEMETRY_BYTES
            msg = json.loads(raw)
            seen += msg.get("type") == "telemetry"
        ws.send(json.dumps({"id": 2, "op": "ping"}))
        while "type" in (m := json.loads(ws.recv(timeout=90))):
            pass
        assert m == {"id": 2, "ok": True, "result": {"pong": True}}


@pytest.mark.parametrize("n_chars", [300_000, 3_000_000])
def test_summary_fits_whatever_the_snapshot_holds(n_chars):
    """Pathological snapshots (huge non-ASCII texts, huge entity maps): the summary still fits, and says
    what it left out."""
    big = "ψ" * n_chars
    snap = {
        "t": 1.0,
        "steps": 20,
        "spec": big,
        "props": [{"name": f"p{i}", "text": big[:5000]} for i in range(500)],
        "history": [{"t": 0.0, "text": big, "spec": big, "kinds": ["timing"]} for _ in range(50)],
        "entities": {f"e{i}": {"x": 0.0, "note": "ψ" * 1000} for i in range(n_chars // 1000)},
        "console": {"mode": "running"},
    }
    out = summarize(snap)
    assert len(json.dumps(out)) < MAX_TELEMETRY_BYTES
    assert out["t"] == 1.0 and out["console"] == {"mode": "running"}
    assert out["counts"]["props"] == 500 and out["counts"]["spec"] == n_chars
    p = page(snap, "history", 0, 200)
    assert len(json.dumps(p)) < MAX_TELEMETRY_BYTES and p["items"] and p["next"] is not None
    s = page(snap, "spec", 0)
    assert len(json.dumps(s)) < MAX_TELEMETRY_BYTES and s["next"] == len(s["text"])
    assert "entities" in out["omitted"]  # 1.8 or 18 MB of entity notes: left out, and said so
    small = fit({"t": 1.0, "props": [{"name": "p"}]})
    assert small == {"t": 1.0, "props": [{"name": "p"}]}  # nothing left out when it fits
