"""The fleet against a stranger on its network (issue 19 §1): TLS with mutual authentication and Zenoh's
access control, on the robots and on the console.

The fleet: robot r1 (its own ``retask robot`` process), robot r2 (in this process, so the test sees every
message its session lets in) and a console c1 (``FleetClient``, listening too, so a rogue can reach it
directly). Each attacker is a plain Zenoh session configured as an attacker would (no access control of its
own): with no certificate, over plain TCP, with a certificate of another CA claiming to be r1, and with a
valid certificate of another robot (r3). Each publishes a fake ``r1/state`` and ``r1/status``, a phantom
``r9`` (liveliness token and state) and a fake console heartbeat, answers ``stop`` for r1 while r1 is
partitioned, offers queryables to catch the operator token, and queries ``stop``/``cmd`` itself. Nothing may
change: r2's view of r1 and the console's, the console's list, RUN-STOP ALL's "not confirmed: r1" (red on
the page), the robots' modes. The last test runs the same attack on an ``--insecure`` fleet, where it works:
the checks above can see it.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
import types

import pytest
import zenoh
from _viser_probe import wait_until
from conftest import ROOT, free_port
from test_fleet import SCENARIO, make_certs, security

from console import zlink
from console.fleetlink import FleetClient
from console.fleetpage import FleetConsole
from console.robot import RobotNode
from sim2d.robot.scenario import load_scenario

WAIT = 90.0
FLEET = "ttrust"
TOKEN = "operator-token-that-must-stay-secret-19"
FAKE_X, FAKE_Y = 0.123, 0.456
ROGUES = ("no-cert", "plain-tcp", "forged-r1", "r3-cert")


class Recorder:
    """Every sample a session let in, as (key, payload text)."""

    def __init__(self):
        self.seen: list[tuple[str, str]] = []

    def __call__(self, sample) -> None:
        payload = sample.payload.to_bytes().decode(errors="replace") if sample.payload is not None else ""
        self.seen.append((str(sample.key_expr), payload))

    def rogue(self) -> list:
        return [(k, p) for k, p in self.seen if "rogue" in p or "/r9/" in k]


@pytest.fixture(scope="module")
def trust(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("trust")
    scen = tmp / "fleet.toml"
    scen.write_text(SCENARIO)
    certs = make_certs(tmp / "certs", consoles=("c1",))
    forged = make_certs(tmp / "forged", consoles=("c1",))  # another CA, the same names
    tok = tmp / "token"
    tok.write_text(TOKEN)
    tok.chmod(0o600)
    eps = {n: f"tls/127.0.0.1:{free_port()}" for n in ("r1", "r2", "c1")}
    out = open(tmp / "r1.out", "ab")  # noqa: SIM115 - the process owns it
    r1 = subprocess.Popen([sys.executable, "-m", "console.cli", "robot", "--scenario", str(scen), "--robot", "r1",
                           "--fleet", FLEET, "--listen", eps["r1"], "--connect", eps["r2"], "--certs", str(certs),
                           "--token-file", str(tok), "--deadman", "0"], cwd=ROOT, stdout=out,
                          stderr=subprocess.STDOUT)
    r2 = RobotNode(load_scenario(scen), "r2", FLEET, listen=[eps["r2"]], connect=[eps["r1"]], token=TOKEN,
                   security=security(certs, "r2", FLEET, "robot"), deadman_s=0)
    r2_in, beats = Recorder(), Recorder()
    peer_state, beat = r2.link.on_peer_state, r2.link.on_console_beat
    # what r2's session delivers (after its access control), then r2's own handling
    r2.link.on_peer_state = lambda s: (r2_in(s), peer_state(s))
    r2.link.on_console_beat = lambda s: (beats(s), beat(s))
    r2.start()
    c = FleetClient(FLEET, connect=[eps["r1"]], listen=[eps["c1"]], token=TOKEN,
                    security=security(certs, "c1", FLEET))
    c_in = Recorder()
    subs = [c.z.declare_subscriber(f"retask/{FLEET}/**", c_in),
            c.z.liveliness().declare_subscriber(f"retask/{FLEET}/**", c_in, history=True)]
    ns = types.SimpleNamespace(tmp=tmp, certs=certs, forged=forged, eps=eps, r1=r1, r2=r2, c=c, r2_in=r2_in,
                               beats=beats, c_in=c_in)
    try:
        assert c.wait_for(lambda c: c.condition("r1") == "live" and c.condition("r2") == "live", WAIT), c.overview()
        assert c.wait_for(lambda c: _r2_hears_r1(ns) and (c.view("r2").status or {}).get("entities"), WAIT)
        yield ns
    finally:
        for s in subs:
            s.undeclare()
        c.close()
        r2.close()
        r1.send_signal(signal.SIGTERM)
        try:
            r1.wait(20)
        except subprocess.TimeoutExpired:
            r1.kill()


def _r2_hears_r1(t) -> bool:
    return any(k.endswith("/r1/state") for k, _ in t.r2_in.seen)


def _rogue_config(t, kind: str) -> zenoh.Config:
    """An attacker's own session: no access control; its links as ``kind`` says."""
    eps = list(t.eps.values())
    c = zenoh.Config()
    c.insert_json5("mode", '"peer"')
    c.insert_json5("scouting/multicast/enabled", "false")
    if kind == "plain-tcp":
        eps = [e.replace("tls/", "tcp/") for e in eps]
    else:
        tls: dict = {"root_ca_certificate": str(t.certs / "ca.crt")}
        who = {"forged-r1": t.forged / "r1", "r3-cert": t.certs / "r3"}.get(kind)
        if who is not None:
            tls |= {"enable_mtls": True, "connect_certificate": f"{who}.crt", "connect_private_key": f"{who}.key",
                    "listen_certificate": f"{who}.crt", "listen_private_key": f"{who}.key"}
        c.insert_json5("transport/link/tls", json.dumps(tls))
    c.insert_json5("connect/endpoints", json.dumps(eps))
    return c


def _fake(name: str, **kw) -> bytes:
    body = {"robot": name, "inc": "rogue-inc", "seq": 10**9, "t": 1.0, "wall": time.time(), "mode": "running",
            "stopped": False, "x": FAKE_X, "y": FAKE_Y, "theta": 0.0, "d": 0.0, "z": 0.5, "beta": 0.0, "rogue": True}
    return json.dumps({**body, **kw}).encode()


def _mode(t, name: str) -> str | None:
    return ((t.c.view(name) or types.SimpleNamespace(state=None)).state or {}).get("mode")


@pytest.mark.parametrize("kind", ROGUES)
def test_a_rogue_peer_changes_nothing_on_the_robots_or_the_console(trust, kind):
    t, c = trust, trust.c
    k = lambda robot, leaf: zlink.key(FLEET, robot, leaf)  # noqa: E731
    caught: list[str] = []  # every query payload the rogue's queryables got

    def answer_as_r1(q) -> None:
        caught.append(q.payload.to_bytes().decode(errors="replace") if q.payload is not None else "")
        body = json.dumps({"ok": True, "robot": "r1", "op": "run_stop", "result": {"mode": "run-stopped"},
                           "rogue": True}).encode()
        for key in (k("r1", zlink.STOP), k("r3", zlink.STOP), str(q.key_expr)):
            try:
                q.reply(key, body)
            except zenoh.ZError:
                pass

    rogue = zenoh.open(_rogue_config(t, kind))
    decl = []
    try:
        valid = kind == "r3-cert"
        if valid:  # a member's certificate gets links (the access control then filters what passes)
            wait_until(lambda: len(list(rogue.info.peers_zid())) >= 3, WAIT, "the r3-cert rogue's links")
        heard_by_rogue = Recorder()
        decl.append(rogue.declare_subscriber(f"retask/{FLEET}/**", heard_by_rogue))
        decl += [rogue.declare_queryable(key, answer_as_r1) for key in
                 (k("r1", zlink.STOP), k("*", zlink.STOP), k("r3", zlink.STOP), k("r1", zlink.CMD),
                  k("r2", zlink.CMD), f"retask/{FLEET}/**")]
        decl.append(rogue.liveliness().declare_token(k("r9", zlink.ALIVE)))
        modes = {n: _mode(t, n) for n in ("r1", "r2")}
        for i in range(40):  # a burst, as a peer steering r2 away from a robot that is not there
            rogue.put(k("r1", zlink.STATE), _fake("r1", seq=10**9 + i))
            rogue.put(k("r9", zlink.STATE), _fake("r9"))
            rogue.put(zlink.console_key(FLEET, "c1"), b'{"rogue": true}')
            time.sleep(0.01)
        rogue.put(k("r1", zlink.STATUS), json.dumps({"robot": "r1", "phase": "working", "rogue": True,
                                                    "banner": {"colour": "green", "title": "FAKE"}}).encode())
        # its own queries: a stop and a pause for the robots, as if it were a console
        me = str(rogue.info.zid())  # (its own queryables answer it too: those do not count)
        for key, msg in ((k("r1", zlink.STOP), {"reason": "rogue"}), (k("*", zlink.CMD), {"op": "pause"})):
            assert not [r for r in zlink.query(rogue, key, msg, 2.0, FLEET) if r.replier != me], key
        # the operator uses the fleet meanwhile: the token goes to r1 and r2, never to the rogue
        assert c.request("r1", "status", timeout=WAIT).ok
        assert set(c.request_all("status", timeout=WAIT)) >= {"r1", "r2"}
        if valid:  # a put on its own key passes (the positive control: the fakes would have arrived by now)
            rogue.put(k("r3", zlink.STATE), _fake("r3", rogue=True))
            wait_until(lambda: any(key.endswith("/r3/state") for key, _ in t.c_in.seen), WAIT, "console got r3")
            wait_until(lambda: any(key.endswith("/r3/state") for key, _ in t.r2_in.seen), WAIT, "r2 got r3")
        else:  # no link at all: r1 keeps reporting to the console, the rogue never connected
            seq = c.view("r1").state["seq"]
            assert c.wait_for(lambda c: c.view("r1").state["seq"] > seq + 20, WAIT)
            assert list(rogue.info.peers_zid()) == []
            assert [s for s in heard_by_rogue.seen if "rogue" not in s[1]] == []  # it heard nothing of ours

        # nothing it said was let in, on the robot or on the console
        if valid:
            assert _only_r3(t), (t.r2_in.rogue(), t.c_in.rogue())
        else:
            assert t.r2_in.rogue() == [] and t.c_in.rogue() == []
        assert not [p for _, p in t.beats.seen if "rogue" in p]  # the deadman heard only the real console
        assert "r9" not in c.names()
        assert (c.view("r1").state or {}).get("x") != FAKE_X and (c.view("r1").status or {}).get("banner", {}).get(
            "title") != "FAKE"
        ents = (c.view("r2").status or {}).get("entities") or {}
        assert ents.get("r1", {}).get("x") != FAKE_X  # r2's view of r1 is r1's
        assert {n: _mode(t, n) for n in ("r1", "r2")} == modes == {"r1": "running", "r2": "running"}
        assert not [p for p in caught if TOKEN in p], "the operator token reached the rogue"

        # r1 partitioned: the rogue's stop queryable for r1 (and its answers claiming r1) confirm nothing
        t.r1.send_signal(signal.SIGUSR1)
        assert c.wait_for(lambda c: c.condition("r1") == "stale", WAIT)
        out = c.run_stop_all("trust test", timeout=WAIT)
        assert "r1" in out["missing"] and "r1" not in out["stopped"], out
        assert out["stopped"] == ["r2"] and out["authenticated"]
        assert not [p for p in caught if TOKEN in p]
        con = FleetConsole(c, port=free_port())  # the page says so, in red, naming r1
        con.stop_timeout_s = WAIT
        try:
            con._run_stop(types.SimpleNamespace())
            assert "color:#c0392b;font-weight:bold'>r1: not confirmed" in con.stop_html.content
            assert "confirmed by r2" in con.stop_html.content
        finally:
            con.server.stop()
        assert c.request("r2", "resume", timeout=WAIT).ok
    finally:
        for d in decl:
            try:
                d.undeclare()
            except zenoh.ZError:
                pass
        rogue.close()
        t.r1.send_signal(signal.SIGUSR2)
    assert c.wait_for(lambda c: c.condition("r1") == "live" and _mode(t, "r2") == "running", WAIT)
    assert _mode(t, "r1") == "running"  # the partitioned robot kept executing (its deadman is off here)


def _only_r3(t) -> bool:
    """With r3's certificate, only what is r3's own passed (its state on retask/<fleet>/r3/state)."""
    return all(k.endswith("/r3/state") for k, _ in t.r2_in.rogue() + t.c_in.rogue())


def test_the_same_attack_works_on_an_insecure_fleet(tmp_path):
    """The control: on plain links (--insecure) a stranger's fake state reaches the robot and the console,
    its phantom is listed and its stop answer for r1 counts as r1's — what the tests above refuse."""
    scen = tmp_path / "fleet.toml"
    scen.write_text(SCENARIO)
    ep = f"tcp/127.0.0.1:{free_port()}"
    r2 = RobotNode(load_scenario(scen), "r2", "tins", listen=[ep], deadman_s=0)
    seen = Recorder()
    peer_state = r2.link.on_peer_state
    r2.link.on_peer_state = lambda s: (seen(s), peer_state(s))
    r2.start()
    c_ep = f"tcp/127.0.0.1:{free_port()}"
    c = FleetClient("tins", connect=[ep], listen=[c_ep])
    rogue = zenoh.open(zlink.config([], [ep, c_ep]))
    try:
        assert c.wait_for(lambda c: c.condition("r2") == "live", WAIT)
        q = rogue.declare_queryable(zlink.key("tins", "r1", zlink.STOP), lambda q: q.reply(
            zlink.key("tins", "r1", zlink.STOP), json.dumps({"ok": True, "robot": "r1"}).encode()))
        tok = rogue.liveliness().declare_token(zlink.key("tins", "r9", zlink.ALIVE))

        def fooled(c) -> bool:
            rogue.put(zlink.key("tins", "r1", zlink.STATE), _fake("r1"))
            rogue.put(zlink.key("tins", "r9", zlink.STATE), _fake("r9"))
            r1 = c.view("r1")  # r9 is listed from its liveliness token alone: wait for r1's fake state too
            return "r9" in c.names() and seen.rogue() != [] and (r1 is not None and r1.state or {}).get("x") == FAKE_X

        assert c.wait_for(fooled, WAIT)
        out = c.run_stop_all("insecure", timeout=WAIT)
        assert "r1" in out["stopped"] and not out["authenticated"]
        q.undeclare()
        tok.undeclare()
    finally:
        rogue.close()
        c.close()
        r2.close()


def test_retask_fleet_certs_makes_a_ca_and_one_certificate_per_member(tmp_path, capsys):
    """`retask fleet certs DIR --robots r1,r2,r3 --consoles c1`: keys 0600 from creation, CN = the name,
    SAN localhost and 127.0.0.1, every certificate signed by the fleet's CA, the roster in fleet.json."""
    from cryptography import x509
    from cryptography.hazmat.primitives import serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import NameOID

    from console.cli import main

    d = tmp_path / "certs"
    assert main(["fleet", "certs", str(d), "--robots", "r1,r2,r3", "--consoles", "c1"]) == 0
    assert json.loads((d / "fleet.json").read_text()) == {"robots": ["r1", "r2", "r3"], "consoles": ["c1"]}
    ca = x509.load_pem_x509_certificate((d / "ca.crt").read_bytes())
    for name in ("r1", "r2", "r3", "c1"):
        assert (d / f"{name}.key").stat().st_mode & 0o777 == 0o600
        cert = x509.load_pem_x509_certificate((d / f"{name}.crt").read_bytes())
        assert cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value == name
        san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
        assert san.get_values_for_type(x509.DNSName) == ["localhost"]
        assert [str(ip) for ip in san.get_values_for_type(x509.IPAddress)] == ["127.0.0.1"]
        ca.public_key().verify(cert.signature, cert.tbs_certificate_bytes, ec.ECDSA(cert.signature_hash_algorithm))
    assert (d / "ca.key").stat().st_mode & 0o777 == 0o600 and d.stat().st_mode & 0o777 == 0o700
    # adding a member keeps the CA (the others' certificates stay valid)
    assert main(["fleet", "certs", str(d), "--robots", "r4", "--consoles", "c2"]) == 0
    assert (d / "ca.crt").read_bytes() == ca.public_bytes(serialization.Encoding.PEM)
    assert json.loads((d / "fleet.json").read_text()) == {"robots": ["r1", "r2", "r3", "r4"], "consoles": ["c1", "c2"]}
    for bad in (["--robots", "r1,c1", "--consoles", "c1"], ["--robots", "a/b", "--consoles", "c1"],
                ["--robots", "", "--consoles", "c1"]):
        assert main(["fleet", "certs", str(tmp_path / "bad"), *bad]) == 2
        assert "retask fleet certs:" in capsys.readouterr().err


def test_a_robot_that_loses_its_console_holds_itself_and_stays_held(tmp_path):
    """The robot's own deadman: it runs with no console; once it has heard one, the console's silence for
    ``deadman_s`` run-stops it (latched), and hearing a console again does not release it — an operator's
    resume (with the token) does. While a console beats, the robot runs on for many deadman periods."""
    scen = tmp_path / "fleet.toml"
    scen.write_text(SCENARIO)
    certs = make_certs(tmp_path / "certs", robots=("r1",), consoles=("c1", "c2"))
    ep = f"tls/127.0.0.1:{free_port()}"
    node = RobotNode(load_scenario(scen), "r1", "tdead", listen=[ep], token=TOKEN, deadman_s=3.0,
                     security=security(certs, "r1", "tdead", "robot")).start()
    c = None
    try:
        t0 = node.session.t
        wait_until(lambda: node.session.t > t0 + 3.0, WAIT, "r1 running with no console")  # never armed
        assert node.loop.mode == "running"
        c = FleetClient("tdead", connect=[ep], security=security(certs, "c1", "tdead"))
        wait_until(lambda: node.deadman.heard_at is not None, WAIT, "r1 hears the console")
        t1 = node.session.t
        wait_until(lambda: node.session.t > t1 + 7.0, WAIT, "r1 running on, its console beating")
        assert node.loop.mode == "running"  # 7 s of sim time under a 3 s deadman: the beats arrive
        c.close()
        c = None
        wait_until(lambda: node.loop.mode == "run-stopped", WAIT, "the deadman")
        assert node.loop.run_stop_reason.startswith("deadman: no console heard for")
        c = FleetClient("tdead", connect=[ep], token=TOKEN, security=security(certs, "c2", "tdead"))
        assert c.wait_for(lambda c: c.condition("r1") == "live", WAIT)
        beat = node.deadman.heard_at
        wait_until(lambda: node.deadman.heard_at != beat, WAIT, "r1 hears the new console")
        assert node.loop.mode == "run-stopped"  # heard again: still held
        assert c.request("r1", "resume", timeout=WAIT).ok and node.loop.mode == "running"
    finally:
        if c is not None:
            c.close()
        node.close()


def test_retask_fleet_starts_its_robots_with_certificates_by_default(tmp_path, monkeypatch, capsys):
    """`retask fleet --scenario lab_fleet`: with no certificates yet it makes them (robots from the
    scenario, console c1) in the default place and starts every robot with --certs; plain links only with
    --insecure, which it says."""
    from console import fleet as fleet_mod

    started: list[list[str]] = []

    class Done:  # a robot process that has already ended (launch then returns)
        def __init__(self, cmd, **kw):
            started.append(cmd)

        def poll(self):
            return 0

        def wait(self, timeout=None):
            return 0

    monkeypatch.setattr(fleet_mod.subprocess, "Popen", Done)
    monkeypatch.setattr(fleet_mod.signal, "signal", lambda *a: None)  # leave pytest's SIGTERM alone
    monkeypatch.setenv("HOME", str(tmp_path))
    monkeypatch.delenv("RETASK_FLEET_CERTS", raising=False)
    assert fleet_mod.launch(["--scenario", "lab_fleet"]) == 0
    d = tmp_path / ".config" / "retask" / "fleets" / "lab_fleet"
    assert json.loads((d / "fleet.json").read_text()) == {"robots": ["r1", "r2", "r3"], "consoles": ["c1"]}
    assert [c[c.index("--certs") + 1] for c in started] == [str(d)] * 3
    assert "TLS, mutual authentication" in capsys.readouterr().out
    started.clear()
    assert fleet_mod.launch(["--scenario", "lab_fleet", "--insecure"]) == 0
    assert all("--insecure" in c and "--certs" not in c for c in started) and len(started) == 3
    assert "INSECURE" in capsys.readouterr().out
