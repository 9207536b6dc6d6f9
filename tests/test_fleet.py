"""A fleet on loopback Zenoh (issue 12): three ``retask robot`` processes and a console-side client.

Over TLS with mutual authentication and the fleet's access control (issue 19; the default), on explicit
``tls/127.0.0.1:PORT`` endpoints on free ports, multicast scouting off. The tests run in file order on one
module-scoped fleet; the run-stop test is last. Every wait is on a condition with a generous deadline (TLS
handshakes on a loaded machine are slow). The attacks are in tests/test_fleet_trust.py.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading

import pytest
import viser
from _viser_probe import ViserProbe, wait_until
from conftest import ROOT, free_port

from console import fleetcerts, zlink
from console.fleetlink import FleetClient
from console.fleetpage import ALL, FleetConsole
from console.robot import RobotNode
from sim2d.robot.scenario import load_scenario
from sim2d.task.mcap_log import read_log

NAMES = ("r1", "r2", "r3")
CONSOLES = ("c1", "c2")
WAIT = 90.0
R1_SPEC = "G(alarm -> F[0,20](dist(3, 4) < 1)) & G[0,3600](dist(r2) > 0.5)"
SCENARIO = f"""
name = "tfleet"
extends = "{ROOT / 'static' / 'scenarios' / 'lab.toml'}"
[vocabulary]
events = ["pick", "alarm"]
[[robot]]
name = "r1"
x = 11.0
y = 7.0
spec = "{R1_SPEC}"
[[robot]]
name = "r2"
x = 1.0
y = 4.0
spec = "G(alarm -> F[0,25](dist(3, 4) < 1)) & G[0,3600](dist(r1) > 0.8)"
[[robot]]
name = "r3"
x = 10.5
y = 1.0
theta = 3.14159265
spec = "G(alarm -> F[0,25](dist(9, 2) < 1))"
"""


def make_certs(d, robots=NAMES, consoles=CONSOLES):
    """The fleet's CA and certificates, as ``retask fleet certs`` makes them."""
    return fleetcerts.make_fleet(d, robots, consoles)


def security(certs, name: str, fleet: str, role: str = "console") -> zlink.Security:
    return fleetcerts.load(certs, name, fleet, role=role)


class Fleet:
    def __init__(self, tmp, names=NAMES, extra: tuple[str, ...] = ()):
        self.tmp = tmp
        self.names = tuple(names)
        self.path = tmp / "fleet.toml"
        self.path.write_text(SCENARIO)
        self.ports = {n: free_port() for n in self.names}
        self.procs: dict[str, subprocess.Popen] = {}
        self.fleet = f"t{os.getpid()}"
        self.certs = make_certs(tmp / "certs")
        self.extra = tuple(extra)  # more `retask robot` arguments

    def ep(self, name: str) -> str:
        return f"tls/127.0.0.1:{self.ports[name]}"

    def sec(self, name: str = "c1", role: str = "console") -> zlink.Security:
        return security(self.certs, name, self.fleet, role)

    def start(self, name: str) -> None:
        cmd = [sys.executable, "-m", "console.cli", "robot", "--scenario", str(self.path), "--robot", name,
               "--fleet", self.fleet, "--listen", self.ep(name), "--log", str(self.log(name)),
               "--certs", str(self.certs), *self.extra]
        for other in self.names:
            if other != name:
                cmd += ["--connect", self.ep(other)]
        out = open(self.tmp / f"{name}.out", "ab")  # noqa: SIM115 - the process owns it
        self.procs[name] = subprocess.Popen(cmd, cwd=ROOT, stdout=out, stderr=subprocess.STDOUT)

    def log(self, name: str):
        return self.tmp / f"{name}-{len([p for p in self.tmp.glob(name + '-*.mcap')])}.mcap"

    def client(self, name: str = "c1", **kw) -> FleetClient:
        return FleetClient(self.fleet, connect=[self.ep(self.names[0])], security=self.sec(name), **kw)

    def stop_all(self) -> None:
        for p in self.procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in self.procs.values():
            try:
                p.wait(20)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


def _state(c: FleetClient, name: str) -> dict:
    v = c.view(name)
    return dict(v.state or {}) if v else {}


def _status(c: FleetClient, name: str) -> dict:
    v = c.view(name)
    return dict(v.status or {}) if v else {}


def _all_live(c: FleetClient) -> bool:
    return all(c.condition(n) == "live" for n in NAMES)


def _advanced(c: FleetClient, name: str, since: float, by: float = 0.25) -> bool:
    t = _state(c, name).get("t")
    return t is not None and t > since + by


def _settler(names, beats: int = 2):
    """A predicate for ``wait_for``: has each robot reported one ``t`` over at least ``beats`` state
    messages (seq numbers) in a row, as seen by the calls so far?"""
    hist: dict[str, list] = {n: [] for n in names}

    def settled(c: FleetClient) -> bool:
        for n, h in hist.items():
            st = _state(c, n)
            if not h or h[-1][0] != st.get("seq"):
                h.append((st.get("seq"), st.get("t")))
                del h[:-beats - 1]
        return all(len(h) > beats and len({t for _, t in h}) == 1 and h[-1][0] - h[0][0] >= beats
                   for h in hist.values())

    return settled


@pytest.fixture(scope="module")
def fleet(tmp_path_factory):
    f = Fleet(tmp_path_factory.mktemp("fleet"))
    for n in NAMES:
        f.start(n)
    c = f.client()
    try:
        assert c.wait_for(_all_live, WAIT), f"not all robots came up: {c.overview()}"
        assert c.wait_for(lambda c: all(_status(c, n).get("phase") for n in NAMES), WAIT)
        # robots started one after another: each has heard every peer before the tests begin
        assert c.wait_for(lambda c: not any(_status(c, n).get("peers_stale") for n in NAMES), WAIT)
        f.c = c
        yield f
    finally:
        c.close()
        f.stop_all()


def test_console_discovers_every_robot_with_its_status(fleet):
    c = fleet.c
    rows = {r["robot"]: r for r in c.overview()}
    assert set(rows) == set(NAMES)
    for n in NAMES:
        assert rows[n]["condition"] == "live" and rows[n]["mode"] == "running"
        assert rows[n]["banner"]["colour"] == "green"
    # r1 and r2 keep away from a peer from t = 0 (an active G); r3 waits for its alarm. Waited for: a status
    # published before a robot's first control step has no active obligation yet ("idle"), seen at load 16-50
    expected = ["working", "working", "idle"]
    assert c.wait_for(lambda c: [_status(c, n).get("phase") for n in NAMES] == expected, WAIT), c.overview()
    info = c.request("r2", "info")
    assert info.ok and info.result["robots"] == list(NAMES) and info.result["arena"] == [12.0, 8.0]
    assert info.result["entities"]["r1"]["kind"] == "peer"


def test_event_reaches_one_robot_and_the_others_go_on(fleet):
    c = fleet.c
    t1, t3 = _state(c, "r1")["t"], _state(c, "r3")["t"]
    # r2 waits at x = 1 for its alarm; its x before the event is the reference (read after the event, r2
    # could already be near (3, 4), its obligation met and the robot still: the old flake under load)
    x0 = _state(c, "r2")["x"]
    r = c.request("r2", "event", name="alarm", timeout=WAIT)  # a loaded box can take longer than 5 s
    assert r.ok and r.result["event"] == "alarm"

    def armed(c, n):
        return any("dist(3, 4)" in (p.get("text") or "") for p in _status(c, n).get("active") or ())

    def went(c):  # armed now, or already on its way / there: the event reached r2
        return armed(c, "r2") or _state(c, "r2")["x"] > x0 + 0.2

    assert c.wait_for(went, WAIT)
    assert c.wait_for(lambda c: _advanced(c, "r1", t1) and _advanced(c, "r3", t3), WAIT)
    assert not armed(c, "r1") and not _status(c, "r3").get("active")
    assert c.wait_for(lambda c: _state(c, "r2")["x"] > x0 + 0.2, WAIT)  # driving towards (3, 4)


def test_the_four_modifications_on_one_robot_while_the_others_go_on(fleet):
    c = fleet.c
    t2, t3 = _state(c, "r2")["t"], _state(c, "r3")["t"]
    steps = [
        (R1_SPEC.replace("F[0,20]", "F[0,30]"), "timing"),  # bound change
        (R1_SPEC.replace("F[0,20]", "F[0,30]").replace("dist(3, 4)", "dist(3, 5)"), "predicate"),
        ("& G[0,100](dist(cone1) > 0.3)", "conjunction"),
        ("| G(alarm -> F[0,20](dist(9, 2) < 1))", "disjunction"),
    ]
    log = sorted(fleet.tmp.glob("r1-*.mcap"))[0]
    for text, kind in steps:
        dry = c.request("r1", "modify", spec=text, dry_run=True)
        assert dry.ok and dry.result["ok"] and kind in dry.result["kinds"], dry.body
        r = c.request("r1", "modify", spec=text)
        assert r.ok and r.result["ok"] and kind in r.result["kinds"], r.body
        assert "wall_ms" in r.result and isinstance(r.result["feedback"], list)
        # the acceptance left the robot only after the record was on disk in its log
        assert kind in read_log(log)["/modification"][-1]["kinds"]
    assert c.wait_for(lambda c: "dist(9, 2)" in (_status(c, "r1").get("spec") or ""), WAIT)
    st = _status(c, "r1")
    assert "dist(3, 5)" in st["spec"] and "F[0,30]" in st["spec"] and "dist(cone1)" in st["spec"]
    assert st["last_modification"]["kinds"] == ["disjunction"]
    assert c.wait_for(lambda c: _advanced(c, "r2", t2) and _advanced(c, "r3", t3), WAIT)
    # a refused modification changes nothing and says where
    want = [k for _, k in steps]
    bad = c.request("r1", "modify", spec="& G[0,5](dist(nowhere) > 1)")
    assert not bad.ok and bad.error["kind"] == "spec" and "nowhere" in bad.error["source_line"]
    # the log has what the replies said, in order, and nothing of the refused one
    assert [next((k for k in want if k in m["kinds"]), None) for m in read_log(log)["/modification"]] == want


def test_bad_queries_get_errors_naming_the_field_and_the_robot_carries_on(fleet):
    c = fleet.c
    r = c.send_raw("r3", b"{not json")
    assert r and not r[0].ok and r[0].error["kind"] == "bad_json"
    cases = [
        ({"op": "dance"}, "op"),
        ({}, "op"),
        ({"op": "move", "entity": "cone1", "x": "a", "y": 1}, "x"),
        ({"op": "event", "name": 7}, "name"),
        ({"op": "event", "name": "alarm", "value": "yes"}, "value"),
        ({"op": "modify", "spec": "& G[0,5](x > 1)", "dry_run": "no"}, "dry_run"),
        ({"op": "pause", "please": True}, "please"),
    ]
    for msg, field in cases:
        op = msg.pop("op", None)
        r = c.request("r3", op, **msg) if op else c.send_raw("r3", b"{}")[0]
        assert not r.ok and r.error.get("field") == field, (msg, r.body)
    r = c.request("r3", "event", name="no_such_event")
    assert not r.ok and "no_such_event" in r.error["message"]
    t3 = _state(c, "r3")["t"]
    assert c.wait_for(lambda c: _advanced(c, "r3", t3), WAIT)
    assert _status(c, "r3")["mode"] == "running"


def test_partition_shows_stale_not_stopped_and_the_robot_keeps_executing_until_its_deadman(fleet):
    c = fleet.c
    t_before = _state(c, "r2")["t"]
    fleet.procs["r2"].send_signal(signal.SIGUSR1)  # the robot closes its Zenoh session
    assert c.wait_for(lambda c: c.condition("r2") == "stale", WAIT)
    row = {r["robot"]: r for r in c.overview()}["r2"]
    assert row["mode"] == "running"  # last word from it: running, never shown as stopped
    # its peers notice too: r2 is held as an obstacle and they warn
    assert c.wait_for(lambda c: "r2" in (_status(c, "r1").get("peers_stale") or ()), WAIT)
    assert any(w["kind"] == "peer-stale" and "r2" in w["text"] for w in _status(c, "r1")["warnings"])
    # no console can reach it: after DEADMAN_S without a console heartbeat it holds itself (and says so)
    out = fleet.tmp / "r2.out"
    wait_until(lambda: "deadman: no console heard" in out.read_text(errors="replace"), WAIT, "r2's deadman")
    fleet.procs["r2"].send_signal(signal.SIGUSR2)  # the network heals
    assert c.wait_for(lambda c: c.condition("r2") == "live", WAIT)
    assert c.wait_for(lambda c: _state(c, "r2").get("mode") == "run-stopped", WAIT)
    assert _state(c, "r2")["t"] > t_before + 0.5  # it executed its task while partitioned, until the deadman
    assert c.wait_for(lambda c: "deadman" in ((_status(c, "r2").get("banner") or {}).get("title") or ""), WAIT)
    assert c.view("r2").restarts == 0  # the same process all along
    # heard from a console again it stays held: releasing is the operator's act
    assert c.wait_for(_settler(["r2"]), WAIT) and _state(c, "r2")["mode"] == "run-stopped"
    r = c.request("r2", "resume", timeout=WAIT)
    assert r.ok and r.result["mode"] == "running"
    t2 = _state(c, "r2")["t"]
    assert c.wait_for(lambda c: _advanced(c, "r2", t2), WAIT)
    assert c.wait_for(lambda c: not _status(c, "r1").get("peers_stale"), WAIT)


def test_killed_robot_reappears_after_restart_and_a_new_console_reattaches(fleet):
    c = fleet.c
    inc = c.view("r3").inc
    fleet.procs["r3"].kill()
    fleet.procs["r3"].wait(10)
    assert c.wait_for(lambda c: c.condition("r3") == "stale", WAIT)
    assert c.wait_for(lambda c: "r3" in (_status(c, "r2").get("peers_stale") or ()), WAIT)
    fleet.start("r3")
    assert c.wait_for(lambda c: c.condition("r3") == "live" and c.view("r3").inc != inc, WAIT)
    assert c.view("r3").restarts == 1
    c2 = fleet.client()  # a console started later finds the running robots
    try:
        assert c2.wait_for(_all_live, WAIT), c2.overview()
        assert c2.request("r1", "status").ok
    finally:
        c2.close()


def _page(con: FleetConsole) -> str:
    return f"http://127.0.0.1:{con.server.get_port()}"


def _probe(con: FleetConsole, made: list) -> tuple[ViserProbe, int]:
    """A browser on the fleet page (viser's wire protocol from Python) and its own draft's client id."""
    before = set(con.drafts)
    p = ViserProbe(_page(con))
    made.append(p)
    p.camera()
    wait_until(lambda: set(con.drafts) - before, WAIT, "the probe's draft")
    return p, max(set(con.drafts) - before)


def _notified(p: ViserProbe, word: str) -> None:
    p.wait_for(lambda m: m.get("type") == "NotificationShowMessage" and word in str(m), WAIT, f"'{word}'")


def test_fleet_console_page_lists_every_robot_and_addresses_one(fleet):
    con = FleetConsole(fleet.c, port=free_port())  # not started: frames are drawn here, one at a time
    made: list = []
    try:
        con._frame()
        page = con.list_md.content
        assert all(f"<b>{n}</b>" in page for n in NAMES) and "STALE" not in page
        assert con._layout_for is not None and set(con._drawn) == set(NAMES)
        p, cid = _probe(con, made)
        d = con.drafts[cid]
        assert tuple(d.target.options) == (ALL, *NAMES)  # no token: this browser may act at once
        p.gui(d.target._impl.uuid, value="r3")
        p.gui(d.ev_name._impl.uuid, value="no_such_event")
        wait_until(lambda: d.target.value == "r3" and d.ev_name.value == "no_such_event", WAIT, "typed")
        p.click(d.b_pulse._impl.uuid)
        wait_until(lambda: "r3" in d.result.content, WAIT, "r3's reply")
        assert "refused" in d.result.content and "no_such_event" in d.result.content
        p.gui(d.target._impl.uuid, value=ALL)
        p.gui(d.editor._impl.uuid, value="& F[0,50](dist(cone1) > 0.1)")
        wait_until(lambda: d.target.value == ALL and d.editor.value.startswith("&"), WAIT, "typed")
        p.click(d.b_dry._impl.uuid)
        wait_until(lambda: all(f"**{n}**: ok kinds conjunction" in d.result.content for n in NAMES), WAIT,
                   f"every robot's dry run: {d.result.content}")
    finally:
        for p in made:
            p.close()
        con.server.stop()


def test_a_locked_fleet_page_changes_nothing_and_an_unlocked_one_acts(fleet):
    """Rights as on the single-robot page: with a token, each browser unlocks itself before any of its
    buttons reach a robot — except RUN-STOP ALL, the safe-direction act every viewer may take (releasing it
    is Resume, which stays locked); drafts are per browser and capped at 64 KiB."""
    from core.parse import MAX_BYTES

    token = "fleet-page-token-77"
    c = fleet.client("c2", token=token)
    con = FleetConsole(c, port=free_port())
    con.stop_timeout_s = WAIT  # a loaded machine's confirmations may take longer than the page's default
    made: list = []
    try:
        assert c.wait_for(_all_live, WAIT)
        con._frame()
        a, a_id = _probe(con, made)
        b, b_id = _probe(con, made)
        da, db = con.drafts[a_id], con.drafts[b_id]
        assert da.editor._impl.uuid != db.editor._impl.uuid and set(con.access.boxes) == {a_id, b_id}
        # A (locked) picks r3, types an event and a modification, presses every button
        a.gui(da.target._impl.uuid, value="r3")
        a.gui(da.ev_name._impl.uuid, value="alarm")
        a.gui(da.editor._impl.uuid, value="& G[0,100](dist(cone1) > 0.3)")
        wait_until(lambda: da.target.value == "r3" and da.editor.value.startswith("&"), WAIT, "A typed")
        seq = _state(c, "r3")["seq"]
        for btn in (da.b_pulse, da.b_dry, da.b_apply, da.b_pause, da.b_resume):
            a.click(btn._impl.uuid)
        wait_until(lambda: len([m for m in a.seen("NotificationShowMessage") if "Locked" in str(m)]) >= 5, WAIT,
                   "five 'Locked' notifications")
        # nothing reached r3: still running, no modification, no alarm obligation, no reply shown
        assert c.wait_for(lambda c: _state(c, "r3")["seq"] > seq + 3, WAIT)
        st = _status(c, "r3")
        assert st["mode"] == "running" and "dist(cone1)" not in st["spec"] and not st.get("active")
        assert all(_state(c, n)["mode"] == "running" for n in NAMES)
        assert da.result.content == ""
        # A cannot write into B's draft; B's text over the cap is put back
        a.gui(db.editor._impl.uuid, value="G(dist(cone1) > 100)")
        b.gui(db.editor._impl.uuid, value="& F[0,5](x > 1)")
        wait_until(lambda: db.editor.value == "& F[0,5](x > 1)", WAIT, "B's draft")
        b.gui(db.editor._impl.uuid, value="x" * (MAX_BYTES + 1))
        _notified(b, "too large")
        assert db.editor.value == "& F[0,5](x > 1)" and "Refused" in db.result.content
        assert da.editor.value.startswith("& G[0,100]")  # and A's own draft is its own
        # a wrong token leaves A locked; the right one unlocks A only
        box, unlock = con.access.boxes[a_id]
        a.gui(box._impl.uuid, value="wrong")
        wait_until(lambda: box.value == "wrong", WAIT, "typed")
        a.click(unlock._impl.uuid)
        a.gui(box._impl.uuid, value=token)
        wait_until(lambda: box.value == token, WAIT, "typed")
        a.click(unlock._impl.uuid)
        wait_until(lambda: a_id in con.access.unlocked, WAIT, "A unlocked")
        assert b_id not in con.access.unlocked
        a.click(da.b_pause._impl.uuid)
        assert c.wait_for(lambda c: _state(c, "r3")["mode"] == "paused", WAIT)
        assert all(_state(c, n)["mode"] == "running" for n in ("r1", "r2"))
        a.click(da.b_resume._impl.uuid)
        assert c.wait_for(lambda c: _state(c, "r3")["mode"] == "running", WAIT)
        a.click(da.b_dry._impl.uuid)
        wait_until(lambda: "**r3**: ok kinds conjunction" in da.result.content, WAIT, "A's dry run")
        assert db.result.content.startswith("**Refused")  # A's result went to A only
        b.click(db.b_pause._impl.uuid)  # B is still locked
        _notified(b, "Locked")
        b.click(con.b_stop._impl.uuid)  # locked B may still stop: RUN-STOP ALL reaches every robot
        wait_until(lambda: "RUN-STOP confirmed by" in con.stop_html.content, WAIT, "the run-stop outcome")
        assert c.wait_for(lambda c: all(_state(c, n)["mode"] == "run-stopped" for n in NAMES), WAIT)
        assert "confirmed by r1, r2, r3" in con.stop_html.content and "not confirmed" not in con.stop_html.content
        locked = len([m for m in b.seen("NotificationShowMessage") if "Locked" in str(m)])
        b.click(db.b_resume._impl.uuid)  # but not release it
        wait_until(lambda: len([m for m in b.seen("NotificationShowMessage") if "Locked" in str(m)]) > locked,
                   WAIT, "B's resume refused")
        assert c.wait_for(_settler(NAMES), WAIT)
        assert all(_state(c, n)["mode"] == "run-stopped" for n in NAMES)
    finally:
        for p in made:
            p.close()
        con.server.stop()
        c.request_all("resume", timeout=WAIT)
        c.close()
    assert fleet.c.wait_for(lambda c: all(_state(c, n)["mode"] == "running" for n in NAMES), WAIT)


def test_run_stop_reaches_every_robot(fleet):
    c = fleet.c
    out = c.run_stop_all("test: stop everything", timeout=WAIT)
    assert out["stopped"] == list(NAMES) and out["missing"] == []
    assert c.wait_for(lambda c: all(_state(c, n).get("mode") == "run-stopped" for n in NAMES), WAIT)
    # stopped robots keep reporting (so they do not look stale) and their time stands still. The mode says
    # run-stopped at once while a step in progress may still finish (one dt later), and on a loaded box a
    # single look can land in a >1 s gap: wait for a settled time, then it must stay for 3 heartbeats
    assert c.wait_for(_settler(NAMES), WAIT)
    frozen = {n: (_state(c, n)["t"], _state(c, n)["seq"]) for n in NAMES}
    assert c.wait_for(lambda c: all(_state(c, n)["seq"] >= frozen[n][1] + 3 for n in NAMES), WAIT)
    assert all(_state(c, n)["t"] == frozen[n][0] for n in NAMES)
    assert c.wait_for(lambda c: all(c.condition(n) == "live" for n in NAMES), WAIT)
    assert c.wait_for(lambda c: all(_status(c, n)["phase"] == "run-stopped" for n in NAMES), WAIT)  # status lags state
    assert "test: stop everything" in _status(c, "r1")["banner"]["title"]
    # resume releases it on one robot only
    r = c.request("r2", "resume")
    assert r.ok and r.result["mode"] == "running"
    t2 = _state(c, "r2")["t"]
    assert c.wait_for(lambda c: _advanced(c, "r2", t2), WAIT)
    assert _state(c, "r1")["mode"] == "run-stopped"


def test_run_stop_and_pause_do_not_wait_behind_a_modification(tmp_path):
    """In-process robot whose Session.modify blocks (a slow Spot call): stop and pause still answer."""
    path = tmp_path / "fleet.toml"
    path.write_text(SCENARIO)
    port = free_port()
    node = RobotNode(load_scenario(path), "r3", "tslow", listen=[f"tcp/127.0.0.1:{port}"]).start()
    release, entered = threading.Event(), threading.Event()
    real = node.session.modify

    def slow_modify(text, dry_run=False, **kw):
        entered.set()
        assert release.wait(WAIT)
        return real(text, dry_run=dry_run, **kw)

    node.session.modify = slow_modify
    c = FleetClient("tslow", connect=[f"tcp/127.0.0.1:{port}"])  # --insecure: no token, anyone may stop
    try:
        assert c.wait_for(lambda c: c.condition("r3") == "live", WAIT)
        box = {}
        spec = "& G[0,9](dist(cone1) > 0.2)"
        th = threading.Thread(target=lambda: box.update(r=c.request("r3", "modify", spec=spec)))
        th.start()
        assert entered.wait(WAIT)
        assert c.request("r3", "pause").result["mode"] == "paused"
        assert c.request("r3", "event", name="alarm").ok
        out = c.run_stop_all("stop while modifying", timeout=WAIT)
        assert out["stopped"] == ["r3"] and node.loop.mode == "run-stopped"
        assert "r" not in box  # the modification is still being prepared
        release.set()
        th.join(WAIT)
        assert box["r"].ok and box["r"].result["kinds"] == ["conjunction"]
        assert "dist(cone1)" in node.session.executor.spec_text
    finally:
        release.set()
        c.close()
        node.close()


def test_fleet_console_offers_no_share_tunnel(fleet):
    con = FleetConsole(fleet.c, port=free_port())
    try:
        assert viser._messages.ShareUrlRequest not in con.server._websock_server._incoming_handlers
    finally:
        con.server.stop()


def test_a_robot_with_a_token_refuses_changes_but_not_a_stop_and_only_the_token_releases(tmp_path):
    """Over TLS: without the token, or with a wrong one, every change and every release (resume) is refused
    with an error naming ``token`` and nothing changes; RUN-STOP needs no token (the safe direction: every
    authenticated console may stop), and only a console with the token releases it."""
    path = tmp_path / "fleet.toml"
    path.write_text(SCENARIO)
    certs = make_certs(tmp_path / "certs", robots=("r1",), consoles=("c1", "c2", "c3"))
    ep = f"tls/127.0.0.1:{free_port()}"
    node = RobotNode(load_scenario(path), "r1", "ttok", listen=[ep], token="s3cret",
                     security=security(certs, "r1", "ttok", "robot")).start()
    anon = FleetClient("ttok", connect=[ep], security=security(certs, "c1", "ttok"))
    op = FleetClient("ttok", connect=[ep], token="s3cret", security=security(certs, "c2", "ttok"))
    try:
        assert anon.wait_for(lambda c: c.condition("r1") == "live", WAIT)
        assert op.wait_for(lambda c: c.condition("r1") == "live", WAIT)
        for name, args in (("event", {"name": "alarm"}), ("modify", {"spec": "& G[0,5](x > 1)"}),
                           ("move", {"entity": "cone1", "x": 2.0, "y": 2.0}), ("pause", {}), ("resume", {})):
            r = anon.request("r1", name, timeout=WAIT, **args)
            assert not r.ok and r.error["kind"] == "unauthorized" and r.error["field"] == "token", r.body
        bad = FleetClient("ttok", connect=[ep], token="guess", security=security(certs, "c3", "ttok"))
        try:
            assert bad.wait_for(lambda c: c.condition("r1") == "live", WAIT)
            assert bad.request("r1", "event", name="alarm", timeout=WAIT).error["kind"] == "unauthorized"
        finally:
            bad.close()
        assert anon.request("r1", "status", timeout=WAIT).ok and not node.session.event_log
        assert node.loop.mode == "running" and node.loop.run_stop_reason is None  # nothing changed
        assert op.request("r1", "event", name="alarm", timeout=WAIT).ok
        assert node.session.event_log[-1]["name"] == "alarm"
        # a console without the token stops the robot (a malformed stop request stops it too)
        (r,) = zlink.query(anon.z, zlink.key("ttok", "r1", zlink.STOP), b"{not json", WAIT, "ttok")
        assert not r.ok and r.error["kind"] == "bad_json" and node.loop.mode == "run-stopped"
        op.request("r1", "resume", timeout=WAIT)
        out = anon.run_stop_all("a console without the token stops", timeout=WAIT)
        assert out["stopped"] == ["r1"] and out["missing"] == [] and out["authenticated"]
        assert node.loop.mode == "run-stopped" and node.loop.run_stop_reason == "a console without the token stops"
        # ... but cannot release it
        r = anon.request("r1", "resume", timeout=WAIT)
        assert not r.ok and r.error["field"] == "token" and node.loop.mode == "run-stopped"
        r = op.request("r1", "resume", timeout=WAIT)
        assert r.ok and node.loop.mode == "running"
    finally:
        anon.close()
        op.close()
        node.close()


def test_a_token_is_refused_over_insecure_links_and_insecure_is_announced(tmp_path):
    """--insecure: the token would cross in clear, so neither side takes one; the robot's log has an
    ``insecure`` /warning record and the console page says INSECURE."""
    from core.errors import RetaskError

    path = tmp_path / "fleet.toml"
    path.write_text(SCENARIO)
    ep = f"tcp/127.0.0.1:{free_port()}"
    with pytest.raises(RetaskError, match="in clear"):
        RobotNode(load_scenario(path), "r1", "tins", listen=[ep], token="s3cret")
    with pytest.raises(RetaskError, match="in clear"):
        FleetClient("tins", connect=[ep], token="s3cret")
    certs = make_certs(tmp_path / "certs")
    with pytest.raises(RetaskError, match="only TLS"):  # certificates and a plain endpoint: refused, named
        RobotNode(load_scenario(path), "r1", "tins", listen=[ep], security=security(certs, "r1", "tins", "robot"))
    node = RobotNode(load_scenario(path), "r1", "tins", listen=[ep], log_path=str(tmp_path / "r1.mcap"))
    node.close()
    warns = read_log(tmp_path / "r1.mcap")["/warning"]
    assert [w["kind"] for w in warns] == ["insecure"] and "INSECURE" in warns[0]["text"]
    c = FleetClient("tins", connect=[ep])
    con = FleetConsole(c, port=free_port())
    try:
        assert "INSECURE" in con.security_html.content
    finally:
        con.server.stop()
        c.close()


@pytest.mark.parametrize("which", ["console", "robot"])
def test_fleet_console_and_robot_take_the_token_from_a_file_or_the_environment(tmp_path, monkeypatch, capsys,
                                                                                which):
    from console import fleet as fleet_mod
    from console import robot as robot_mod

    seen = []

    class Stop(Exception):
        pass

    def fake(*a, **kw):  # the token the process would use, without opening Zenoh
        seen.append(kw["token"])
        raise Stop

    certs = str(make_certs(tmp_path / "certs", consoles=("c1",)))
    mod, cls, base = ((fleet_mod, "FleetClient", ["--fleet", "x", "--certs", certs]) if which == "console" else
                      (robot_mod, "RobotNode", ["--scenario", "lab_fleet", "--robot", "r1", "--certs", certs]))
    monkeypatch.setattr(mod, cls, fake)
    monkeypatch.delenv("RETASK_FLEET_TOKEN", raising=False)
    monkeypatch.delenv("RETASK_TOKEN", raising=False)
    f = tmp_path / "tok"
    f.write_text("from-a-file\n")
    f.chmod(0o600)
    for argv, env in ((["--token-file", str(f)], {}), ([], {"RETASK_TOKEN": "t-env"}),
                      ([], {"RETASK_FLEET_TOKEN": "t-fleet", "RETASK_TOKEN": "t-env"}), ([], {})):
        for k, v in env.items():
            monkeypatch.setenv(k, v)
        with pytest.raises(Stop):
            mod.main([*base, *argv])
        for k in env:
            monkeypatch.delenv(k)
    assert seen == ["from-a-file", "t-env", "t-fleet", None]
    with pytest.raises(SystemExit) as bad:
        mod.main([*base, "--token-file", str(tmp_path / "missing")])
    assert bad.value.code == 2
    assert "--token-file" in capsys.readouterr().err
