"""Issue 14 §7: the MCAP log carries the run in Foxglove's well-known schemas (/tf, /scene) beside the JSON.

The log is read back with the mcap reader and mcap-protobuf-support's decoder, which builds the message
classes from the schema stored in the file (not from our imports): what Foxglove itself would do. The
frames, entities and rings are checked against the JSON /state trace of the same run.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from google.protobuf.descriptor_pb2 import FileDescriptorSet
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from core import ast as A
from sim2d.robot.scenario import load_scenario
from sim2d.task.foxglove_scene import KEEP_OUT
from sim2d.task.mcap_log import read_log
from sim2d.task.rings import Circle, planar_circle
from sim2d.task.runner import run
from sim2d.task.session import Session

ROOT = Path(__file__).resolve().parent.parent
LAB = ROOT / "static" / "scenarios" / "lab.toml"
DEMO3 = ROOT / "static" / "scripts" / "demo3.toml"  # cones moved at 0.5 s, pick at 1 s, Ψ_avoid at 1.5 s


def _quat_yaw(q) -> float:
    assert abs(q.x) < 1e-12 and abs(q.y) < 1e-12
    return 2 * math.atan2(q.z, q.w)


@pytest.fixture(scope="module", params=["pymunk", "mujoco"])
def log(tmp_path_factory, request) -> dict:
    """demo3 for 30 s (obj1 is reached at ~20 s): schemas, decoded /tf and /scene, and /state by log time, on
    each backend (a MuJoCo log opens in Foxglove like a pymunk one: the frames are its measured joints)."""
    if request.param == "mujoco":
        pytest.importorskip("mujoco", reason="pip install 'retask[mujoco]'")
    path = tmp_path_factory.mktemp("fox") / "run.mcap"
    summary = run(LAB, script=DEMO3, until=30.0, log_path=str(path), backend=request.param)
    assert summary["backend"] == request.param
    assert [m["ok"] for m in summary["modifications"]] == [True]  # Ψ_avoid's conjunction
    out: dict = {"path": path, "tf": [], "scene": [], "state": {}, "channels": {}, "backend": request.param}
    factory = DecoderFactory()
    with open(path, "rb") as f:
        reader = make_reader(f)
        s = reader.get_summary()
        for ch in s.channels.values():
            sch = s.schemas[ch.schema_id]
            out["channels"][ch.topic] = (ch.message_encoding, sch.name, sch.encoding, sch.data)
        for sch, ch, msg in reader.iter_messages(log_time_order=True):
            if ch.topic in ("/tf", "/scene"):
                decode = factory.decoder_for(ch.message_encoding, sch)
                out[ch.topic[1:]].append((msg.log_time, decode(msg.data)))
            elif ch.topic == "/state":
                out["state"][msg.log_time] = json.loads(msg.data)
    return out


def test_scene_channels_use_foxglove_protobuf_schemas(log):
    ch = log["channels"]
    assert ch["/tf"][:3] == ("protobuf", "foxglove.FrameTransforms", "protobuf")
    assert ch["/scene"][:3] == ("protobuf", "foxglove.SceneUpdate", "protobuf")
    assert ch["/state"][:3] == ("json", "retask.State", "jsonschema")  # the JSON channels stay
    files = {fd.name for fd in FileDescriptorSet.FromString(ch["/scene"][3]).file}
    assert {"foxglove/SceneUpdate.proto", "foxglove/SceneEntity.proto", "foxglove/LinePrimitive.proto"} <= files
    # read_log (replay, tests) still sees the JSON topics only, and every step of them
    msgs = read_log(log["path"])
    assert "/scene" not in msgs and len(msgs["/state"]) == 601


def test_frames_follow_the_logged_state_at_ten_hz(log):
    tf = log["tf"]
    times = np.array([ns for ns, _ in tf], dtype=np.int64)
    assert len(tf) == 301 and np.all(np.abs(np.diff(times) - 100_000_000) < 1000)  # every 0.1 s of sim time
    assert [ns for ns, _ in log["scene"]] == list(times)
    # drawn right after a step, at the world's time then: the state the next step starts from (and logs);
    # the last one follows the run's last step
    assert times[-1] > max(log["state"]) and all(ns in log["state"] for ns in times[:-1])
    for ns, msg in tf[:-1]:
        st = log["state"][ns]  # the JSON state at the same time
        x = st["state"]
        by = {(t.parent_frame_id, t.child_frame_id): t for t in msg.transforms if "/" not in t.child_frame_id}
        assert set(by) == {("world", "base_link"), ("base_link", "lift"), ("lift", "gripper")}
        urdf = {t.child_frame_id: t.translation for t in msg.transforms if t.child_frame_id.startswith("urdf/")}
        if log["backend"] == "pymunk":
            assert urdf == {}
        else:  # MuJoCo's own link frames: the URDF's base where the state says, its lift carriage at z + 0.195
            assert {"urdf/base_link", "urdf/link_lift", "urdf/link_arm_l0", "urdf/link_wrist_yaw"} <= set(urdf)
            b = urdf["urdf/base_link"]
            assert (b.x, b.y) == pytest.approx((x["x"], x["y"]), abs=1e-6)
            assert urdf["urdf/link_lift"].z - x["z"] == pytest.approx(0.195, abs=0.02)  # (the coupling's lag)
        for t in msg.transforms:
            assert t.timestamp.seconds * 10**9 + t.timestamp.nanos == ns
        base = by[("world", "base_link")]
        assert (base.translation.x, base.translation.y, base.translation.z) == pytest.approx((x["x"], x["y"], 0.0))
        assert math.remainder(_quat_yaw(base.rotation) - x["theta"], 2 * math.pi) == pytest.approx(0.0, abs=1e-9)
        # world -> base_link -> lift -> gripper lands on the logged gripper tip
        lift, grip = by[("base_link", "lift")], by[("lift", "gripper")]
        yaw = _quat_yaw(base.rotation)
        lx, ly = grip.translation.x + lift.translation.x, grip.translation.y + lift.translation.y
        tip = (base.translation.x + lx * math.cos(yaw) - ly * math.sin(yaw),
               base.translation.y + lx * math.sin(yaw) + ly * math.cos(yaw),
               lift.translation.z + grip.translation.z)
        assert tip == pytest.approx((st["tip"]["x"], st["tip"]["y"], st["tip"]["z"]), abs=1e-9)


def _entities(msg) -> dict:
    return {e.id: e for e in msg.entities}


def _ring_radius(entity) -> tuple[tuple[float, float], float]:
    (line,) = entity.lines
    pts = np.array([(p.x, p.y) for p in line.points])
    centre = pts.mean(axis=0)
    r = np.hypot(*(pts - centre).T)
    assert np.ptp(r) < 1e-9  # a circle
    return (float(centre[0]), float(centre[1])), float(r[0])


def test_entities_and_rings_match_the_trace(log):
    seen_keep_out = seen_reach = 0
    reach: list[float] = []
    for ns, msg in log["scene"][:-1]:
        st = log["state"][ns]
        ents = _entities(msg)
        assert {"lab/floor", "robot/base", "robot/arm", "robot/gripper"} <= set(ents)
        for name, (x, y, z) in st["entities"].items():
            e = ents[f"entity/{name}"]
            prim = (e.spheres or e.cylinders)[0]
            assert (prim.pose.position.x, prim.pose.position.y) == pytest.approx((x, y), abs=1e-12)
            if e.spheres:  # objects sit at their grasp height (a held one rides with the gripper)
                assert prim.pose.position.z == pytest.approx(z, abs=1e-12)
            assert e.timestamp.seconds * 10**9 + e.timestamp.nanos == ns
        t, robot = st["t"], (st["state"]["x"], st["state"]["y"])
        rings = {k: v for k, v in ents.items() if k.startswith("ring/")}
        for e in rings.values():
            (disc,) = e.cylinders
            centre, r_safe = _ring_radius(e)
            assert (disc.pose.position.x, disc.pose.position.y) == pytest.approx(centre, abs=1e-9)
            r, dist = disc.size.x / 2, math.dist(robot, centre)
            # the barrier ring is the edge of the current safe set {h >= gamma(t)}: the robot is inside it
            if (disc.color.r, disc.color.g, disc.color.b, disc.color.a) == pytest.approx(KEEP_OUT):  # keep-out: Ψ_avoid
                seen_keep_out += 1
                assert r == pytest.approx(0.3) and r - 1e-9 <= r_safe <= dist + 0.02, (t, r_safe, dist)
                assert any(centre == pytest.approx(tuple(st["entities"][c][:2])) for c in ("cone1", "cone2"))
            else:  # a reach: F[0,30](d_obj < 1) around object 1; gamma(t) rises, the safe set shrinks to the goal
                seen_reach += 1
                assert r == pytest.approx(1.0) and dist - 0.02 <= r_safe, (t, r_safe, dist)
                assert centre == pytest.approx(tuple(st["entities"]["obj1"][:2]))
                reach.append(r_safe)
        if 2.0 <= t <= 15.0:  # after Ψ_avoid and before obj1 is reached: both cones and the pick goal
            assert len(rings) == 3, (t, sorted(rings))
    assert seen_keep_out > 100 and seen_reach > 50
    assert reach[0] > 6.0 and reach[-1] < 3.0, reach  # it starts around the robot, 6.4 m away, and closes in


def test_vanished_entities_are_deleted(log):
    prev: set[str] = set()
    deleted: list[str] = []
    for ns, msg in log["scene"]:
        ids = set(_entities(msg))
        gone = {d.id for d in msg.deletions}
        assert gone == prev - ids, (ns, gone, prev - ids)
        assert all(d.timestamp.seconds * 10**9 + d.timestamp.nanos == ns for d in msg.deletions)
        deleted += sorted(gone)
        prev = ids
    assert "ring/p1/0" in deleted  # the pick goal's ring goes once obj1 is reached


def test_planar_circle_reads_distances_through_lets_and_both_orders():
    d = A.Call("dist", (A.Name("obj1"),))
    lets = {"d_obj": d, "alias": A.Name("d_obj")}
    assert planar_circle(A.Pred(d, "<", A.Num(1.0)), lets) == Circle(("entity", "obj1"), 1.0, -1)
    assert planar_circle(A.Pred(A.Name("alias"), ">", A.Num(0.3)), lets) == Circle(("entity", "obj1"), 0.3, 1)
    assert planar_circle(A.Pred(A.Num(2.0), ">", A.Name("d_obj")), lets) == Circle(("entity", "obj1"), 2.0, -1)
    pt = A.Call("dist", (A.Num(3.0), A.Num(4.0)))
    assert planar_circle(A.Pred(A.Num(0.5), "<=", pt), lets) == Circle(("point", 3.0, 4.0), 0.5, 1)
    neg = A.Call("dist", (A.Neg(A.Num(1.0)), A.Num(2.0)))  # dist(-(1), 2)
    assert planar_circle(A.Pred(neg, ">", A.Num(1.0)), lets) == Circle(("point", -1.0, 2.0), 1.0, 1)
    assert planar_circle(A.Pred(A.Name("d"), ">", A.Num(0.2)), lets) is None  # the arm, not the plane
    assert planar_circle(A.Pred(d, "<", A.Name("d")), lets) is None


def test_ring_geometry_agrees_with_the_barriers_h():
    """h of every planar barrier row is sign * c * (distance - r) (the sign logic the rings are drawn with)."""
    from core.parse import resolved_lets

    sc = load_scenario(LAB)
    s = Session(sc)
    s.move("cone1", 9.0, 5.0)
    s.event("pick")
    s.step()
    s.modify("& G[0,100](dist(cone1) > 0.3 & dist(cone2) > 0.3)")
    checked = 0
    for _ in range(20):
        x, y = (float(v) for v in s.world.state()[:2])  # the state the step's barriers are built at
        r = s.step()
        lets = resolved_lets(s.executor.spec, sc.vocabulary)
        for b in r.barriers:
            circle = planar_circle(b.pred, lets)
            if circle is None:
                continue
            (_, name), rad, c = circle.centre, circle.r, circle.sign
            e = s.world.entities_[name]
            assert b.h == pytest.approx(b.sign * c * (math.hypot(x - e.x, y - e.y) - rad), abs=1e-9)
            checked += 1
    assert checked >= 40


def test_every_part_of_a_rotated_log_carries_the_scene_channels(tmp_path):
    from sim2d.task.mcap_log import McapLog

    sc = load_scenario(LAB)
    with McapLog(tmp_path / "run.mcap", max_bytes=60_000) as lg:
        s = Session(sc, log=lg)
        s.event("pick")
        s.step(500)
    assert len(lg.paths) >= 3 and lg.error is None, (lg.paths, lg.error)
    factory = DecoderFactory()
    total = 0
    for path in lg.paths:
        with open(path, "rb") as f:
            reader = make_reader(f)
            topics = {ch.topic for ch in reader.get_summary().channels.values()}
            assert {"/tf", "/scene", "/state"} <= topics, (path, topics)
            n = 0
            for sch, ch, msg in reader.iter_messages(topics=["/tf"]):
                tf = factory.decoder_for(ch.message_encoding, sch)(msg.data)
                assert tf.transforms[0].child_frame_id == "base_link"
                n += 1
        assert n > 0, path
        total += n
    assert total == 250  # every 0.1 s of the 25 s, none lost at a rotation
