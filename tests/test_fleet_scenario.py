"""Fleet pieces that need no network (issue 12): [[robot]] scenarios, peer entities, staleness, requests."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import ROOT

from console import zlink
from console.cli import main
from console.robotwatch import PeerTracker
from core.errors import RetaskError
from core.parse import parse
from retask_static import resolve
from sim2d.robot.pymunk_lab import EntitySpec, RobotStart, World
from sim2d.robot.scenario import load_scenario
from sim2d.task.session import Session

FLEET = ROOT / "static" / "scenarios" / "lab_fleet.toml"
LAB = ROOT / "static" / "scenarios" / "lab.toml"


def _write(tmp_path, body: str):
    p = tmp_path / "f.toml"
    p.write_text(f'extends = "{LAB}"\n[vocabulary]\nevents = ["pick", "alarm"]\n' + body)
    return p


def test_shipped_fleet_scenario_gives_each_robot_its_start_task_and_peers():
    sc = load_scenario(FLEET)
    assert [f.name for f in sc.fleet] == ["r1", "r2", "r3"]
    r2 = sc.for_robot("r2")
    assert (r2.robot.x, r2.robot.y) == (1.0, 4.0)
    assert "dist(r1)" in r2.spec_text
    peers = {e.name: e for e in r2.entities if e.kind == "peer"}
    assert set(peers) == {"r1", "r3"} and (peers["r1"].x, peers["r1"].y) == (11.0, 7.0)
    # r1 has no spec of its own in the table's spec key: it runs the file it names (the paper's collect)
    assert "pick" in sc.for_robot("r1").spec_text
    # a peer is an entity of the vocabulary: dist(r3) parses for r2, and not in the single-robot lab
    parse("G[0,5](dist(r3) > 1)", r2.vocabulary)
    with pytest.raises(RetaskError):
        parse("G[0,5](dist(r3) > 1)", load_scenario(LAB).vocabulary)


def test_single_robot_scenarios_have_no_fleet():
    sc = load_scenario(LAB)
    assert sc.fleet == ()
    with pytest.raises(RetaskError, match="no robot 'r1'"):
        sc.for_robot("r1")


@pytest.mark.parametrize(
    ("body", "where"),
    [
        ('[[robot]]\nname = "r1"\nx = 1.0\ny = 1.0\n[[robot]]\nname = "r1"\nx = 3.0\ny = 3.0\n', "robot[1].name"),
        ('[[robot]]\nname = "obj1"\nx = 1.0\ny = 1.0\n', "robot[0].name"),
        ('[[robot]]\nname = "r1"\nx = 1.0\ny = 1.0\ncolour = 3\n', "robot[0].colour"),
        ('[[robot]]\nname = "r1"\nx = 40.0\ny = 1.0\n', "robot[0]"),
        ('[[robot]]\nname = "r1"\nx = 1.0\ny = 1.0\n[[robot]]\nname = "r2"\nx = 1.1\ny = 1.0\n', "robot[1]"),
        ('[[robot]]\nname = "r1"\nx = 1.0\ny = 1.0\nspec = "G[0,5](dist(r9) > 1)"\n', "robot[0].spec"),
        ('[[robot]]\nname = "r1"\ny = 1.0\n', "robot[0].x"),
    ],
)
def test_bad_robot_tables_name_the_place(tmp_path, body, where):
    with pytest.raises(RetaskError) as ei:
        load_scenario(_write(tmp_path, body))
    assert f": {where}: " in ei.value.message


def test_a_stale_peer_is_an_obstacle_and_a_fresh_one_is_not():
    start = RobotStart(2.0, 2.0, 0.0)
    peer = EntitySpec("r2", "peer", 3.0, 2.0, 0.0, 0.17)
    for obstacle, expect_contact in ((False, False), (True, True)):
        w = World((8.0, 5.0), start, [peer])
        assert w.set_peer("r2", 3.0, 2.0, obstacle=obstacle) is obstacle
        for _ in range(80):  # drive +x at full speed into the peer
            w.step(np.array([0.3, 0.0, 0.0, 0.0, 0.0, 0.0]))
        x = float(w.state()[0])
        assert (w.contacts.get("peer", 0) > 0) is expect_contact
        assert (x < 3.0 - 0.3) is expect_contact  # blocked in front of it, or driven through
    with pytest.raises(RetaskError, match="another robot"):
        w.move("r2", 1.0, 1.0)


def test_peer_tracker_goes_stale_warns_once_and_recovers():
    now = [0.0]
    sc = load_scenario(FLEET).for_robot("r1")
    s = Session(sc)
    tr = PeerTracker(["r2", "r3"], stale_s=1.0, clock=lambda: now[0])
    seen = []
    tr.heard("r2", 4.0, 4.0)
    tr.heard("r3", 5.0, 1.0)
    tr.apply(s.world, lambda n, t: seen.append((n, t)))
    assert (s.world.entity("r2").x, s.world.entity("r2").y) == (4.0, 4.0) and not tr.stale
    now[0] = 0.8
    tr.heard("r3", 5.5, 1.0)
    now[0] = 1.5  # r2 silent 1.5 s, r3 0.7 s
    tr.apply(s.world, lambda n, t: seen.append((n, t)))
    tr.apply(s.world, lambda n, t: seen.append((n, t)))
    assert list(tr.stale) == ["r2"] and len(seen) == 1 and seen[0][0] == "r2" and "(4.00, 4.00)" in seen[0][1]
    assert "r2" in s.world._peer_bodies and "r3" not in s.world._peer_bodies
    assert s.world.entity("r3").x == 5.5
    tr.heard("r2", 4.2, 4.0)
    tr.apply(s.world, lambda n, t: seen.append((n, t)))
    assert not tr.stale and seen[-1] == ("r2", None) and "r2" not in s.world._peer_bodies
    tr.heard("r2", float("nan"), 1.0)  # garbage from the network is ignored
    assert s.world.entity("r2").x == 4.2


def test_dist_to_a_peer_is_what_the_executor_sees():
    sc = load_scenario(FLEET).for_robot("r2")
    s = Session(sc, spec_text="G[0,100](dist(r1) > 0.8)")
    s.world.set_peer("r1", 1.5, 4.0, obstacle=False)  # 0.5 m in front of r2 at (1, 4)
    r = s.step(1)
    (p,) = [p for p in r.active]
    assert p.robustness == pytest.approx(0.5 - 0.8, abs=0.02)


class _Payload:
    def __init__(self, b: bytes):
        self.b = b

    def to_bytes(self) -> bytes:
        return self.b


@pytest.mark.parametrize(
    ("raw", "kind", "text"),
    [
        (b"{nope", "bad_json", "not JSON"),
        (b"[1, 2]", "bad_request", "JSON object"),
        (b"\xff\xfe", "bad_request", "UTF-8"),
        (b" " + b"x" * zlink.MAX_REQUEST_BYTES, "too_large", "bytes"),
    ],
)
def test_malformed_requests_are_named(raw, kind, text):
    with pytest.raises(RetaskError) as ei:
        zlink.decode_request(_Payload(raw))
    assert ei.value.kind == kind and text in ei.value.message


def test_requests_and_names():
    assert zlink.decode_request(None) == {}
    assert zlink.decode_request(_Payload(json.dumps({"op": "info"}).encode())) == {"op": "info"}
    with pytest.raises(RetaskError, match="speed: unknown field"):
        zlink.check_fields({"op": "move", "speed": 3}, {"entity", "x", "y"})
    for bad in ("a/b", "*", "", "r 1", 3):
        with pytest.raises(RetaskError):
            zlink.check_name(bad, "robot")
    with pytest.raises(RetaskError, match="endpoint"):
        zlink.config(listen=["127.0.0.1:7447"])
    assert zlink.robot_of("retask/lab/r2/state", "lab") == "r2"
    assert zlink.robot_of("retask/other/r2/state", "lab") is None


def test_cli_refuses_bad_robot_and_console_arguments_before_touching_the_network(capsys):
    assert main(["robot", "--scenario", str(LAB), "--robot", "r1"]) == 2
    assert "no robot 'r1'" in capsys.readouterr().err
    assert main(["robot", "--scenario", str(FLEET), "--robot", "r1", "--listen", "localhost:1", "--insecure"]) == 2
    assert "endpoint 'localhost:1'" in capsys.readouterr().err
    # TLS is the default: without certificates the robot does not start, and says where they should be
    assert main(["robot", "--scenario", str(FLEET), "--robot", "r1", "--certs", "/nonexistent/certs"]) == 2
    assert "/nonexistent/certs/fleet.json: missing" in capsys.readouterr().err
    assert main(["console", "--fleet", "a/b"]) == 2
    assert "fleet must be an identifier" in capsys.readouterr().err


def test_the_fleet_scenario_ships_as_a_built_in_name():
    assert load_scenario(resolve("scenario", "lab_fleet")).fleet == load_scenario(FLEET).fleet
