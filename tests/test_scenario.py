"""Scenario files: the shipped lab, its vocabulary, and errors that name the file, key and problem."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import pytest

from core.errors import RetaskError
from sim2d.robot.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]
LAB = ROOT / "static" / "scenarios" / "lab.toml"
LAB_FAR = ROOT / "static" / "scenarios" / "lab_far.toml"

MINI = """
name = "mini"
spec = "G(pick -> F[0,30] (d_obj < 1))"
[arena]
width = 6.0
height = 4.0
[[walls]]
a = [3.0, 0.0]
b = [3.0, 2.0]
[robot]
x = 5.0
y = 3.0
[entities.obj1]
kind = "object"
x = 1.0
y = 1.0
z = 0.4
[entities.dep1]
kind = "depot"
x = 1.0
y = 3.0
z = 0.6
[vocabulary]
events = ["pick"]
[vocabulary.lets]
d_obj = "dist(obj1)"
"""


def write(tmp_path, text, name="s.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_lab_is_the_papers_layout():
    sc = load_scenario(LAB)
    assert sc.name == "lab"
    names = {e.name: e for e in sc.entities}
    assert set(names) >= {"obj1", "obj2", "dep1", "dep2", "cone1", "cone2"}
    w, h = sc.arena
    # robot top right, depot 1 bottom left
    assert sc.robot.x > 0.75 * w and sc.robot.y > 0.75 * h
    assert names["dep1"].x < 0.25 * w and names["dep1"].y < 0.25 * h
    assert names["obj1"].kind == names["obj2"].kind == "object"
    assert names["cone1"].kind == "cone" and names["dep2"].kind == "depot"
    assert sc.spec_text and "pick" in sc.spec_text
    assert sc.spec_path.endswith("collect.stl")
    # reach within F[0,30] at the controller's planar box: (max(|dx|,|dy|) - 1) / 0.212 < 30 with margin
    o = names["obj1"]
    cheb = max(abs(o.x - sc.robot.x), abs(o.y - sc.robot.y))
    assert (cheb - 1.0) / (0.3 / math.sqrt(2)) < 25.0


def test_lab_vocabulary():
    v = load_scenario(LAB).vocabulary
    assert v.state == ("x", "y", "theta", "d", "z", "beta")
    assert v.position == ("x", "y") and v.heading == "theta"
    assert v.attributes("obj1") == ("x", "y", "z")
    lets = dict(v.lets)
    for k, e in {
        "d_obj": "dist(obj1)",
        "theta_obj": "bearing(obj1)",
        "d_dep": "dist(dep1)",
        "theta_dep": "bearing(dep1)",
        "d_obj2": "dist(obj2)",
        "theta_obj2": "bearing(obj2)",
        "d_dep2": "dist(dep2)",
        "theta_dep2": "bearing(dep2)",
    }.items():
        assert lets[k] == e
    assert v.events == ("pick",)
    assert v.env_size == 3 * 6


def test_lab_far_extends_lab_and_starts_too_far_for_30s():
    far = load_scenario(LAB_FAR)
    lab = load_scenario(LAB)
    assert far.entities == lab.entities and far.spec_text == lab.spec_text
    o = far.entity("obj1")
    cheb = max(abs(o.x - far.robot.x), abs(o.y - far.robot.y))
    t_needed = (cheb - 1.0) / (0.3 / math.sqrt(2))
    assert 30.0 < t_needed < 40.0


def test_mini_loads_and_makes_a_world(tmp_path):
    sc = load_scenario(write(tmp_path, MINI))
    assert sc.arena == (6.0, 4.0) and len(sc.walls) == 1
    assert sc.robot.theta == 0.0 and sc.robot.beta == 6.0  # defaults
    w = sc.world(dt=0.1)
    assert w.substeps == 20 and set(w.entities()) == {"obj1", "dep1"}
    assert sc.entity("obj1").radius == 0.04  # default for objects
    with pytest.raises(dataclasses.FrozenInstanceError):
        sc.name = "x"  # frozen


def test_spec_file_is_relative_to_the_scenario(tmp_path):
    (tmp_path / "specs").mkdir()
    (tmp_path / "specs" / "a.stl").write_text("F[0,5] (x > 1)\n")
    (tmp_path / "sc").mkdir()
    p = write(
        tmp_path / "sc",
        MINI.replace('spec = "G(pick -> F[0,30] (d_obj < 1))"', 'spec_file = "../specs/a.stl"'),
    )
    sc = load_scenario(p)
    assert sc.spec_text == "F[0,5] (x > 1)\n"


def test_with_robot_validates(tmp_path):
    sc = load_scenario(write(tmp_path, MINI))
    assert sc.with_robot(x=4.0).robot.x == 4.0
    with pytest.raises(RetaskError):
        sc.with_robot(x=100.0)
    with pytest.raises(RetaskError, match="robot.q"):
        sc.with_robot(q=1.0)
    with pytest.raises(RetaskError, match="robot.x"):
        sc.with_robot(x="a")


@pytest.mark.parametrize(
    "old,new,key,problem",
    [
        ("x = 1.0\ny = 1.0\nz = 0.4", "y = 1.0\nz = 0.4", "entities.obj1.x", "missing key"),
        ("x = 1.0\ny = 1.0\nz = 0.4", 'x = "one"\ny = 1.0\nz = 0.4', "entities.obj1.x", "expected a number"),
        ("x = 1.0\ny = 1.0\nz = 0.4", "x = nan\ny = 1.0\nz = 0.4", "entities.obj1.x", "finite"),
        ("x = 1.0\ny = 1.0\nz = 0.4", "x = 3.0\ny = 1.0\nz = 0.4", "entities.obj1", "inside walls[0]"),
        ("x = 1.0\ny = 1.0\nz = 0.4", "x = 9.0\ny = 1.0\nz = 0.4", "entities.obj1", "outside the arena"),
        ('kind = "object"', 'kind = "table"', "entities.obj1.kind", "unknown kind"),
        ("width = 6.0", "width = -6.0", "arena.width", "positive"),
        ("width = 6.0", "", "arena.width", "missing key"),
        ("[robot]\nx = 5.0", "[robot]\nx = 5.0\nspeed = 3", "robot.speed", "unknown key"),
        ("[robot]\nx = 5.0", "[robot]\nx = 5.0\nbeta = 40", "robot.beta", "outside its range"),
        ("[robot]\nx = 5.0\ny = 3.0", "[robot]\nx = 3.0\ny = 1.0", "robot", "overlaps walls[0]"),
        ("a = [3.0, 0.0]", "a = [3.0]", "walls[0].a", "expected [x, y]"),
        ('events = ["pick"]', 'events = "pick"', "vocabulary.events", "list of event names"),
        ('d_obj = "dist(obj1)"', "d_obj = 3", "vocabulary.lets.d_obj", "expression as text"),
        ('d_obj = "dist(obj1)"', 'd_obj = "dist(obj9)"', "vocabulary.lets.d_obj", "bad expression"),
        ('d_obj = "dist(obj1)"', 'd_obj = "dist(obj1) +"', "vocabulary.lets.d_obj", "bad expression"),
        ('d_obj = "dist(obj1)"', 'obj1 = "dist(obj1)"', "vocabulary.lets.obj1", "let name"),
        ('name = "mini"', 'name = "mini"\nspec_file = "nope.stl"', "spec", "either spec or spec_file"),
        ('name = "mini"', 'name = "mini"\ncolour = 3', "colour", "unknown key"),
    ],
)
def test_errors_name_file_key_and_problem(tmp_path, old, new, key, problem):
    assert old in MINI
    p = write(tmp_path, MINI.replace(old, new, 1))
    with pytest.raises(RetaskError) as e:
        load_scenario(p)
    msg = e.value.message
    assert str(p) in msg and key in msg and problem in msg, msg


def test_unreadable_files(tmp_path):
    with pytest.raises(RetaskError, match="no such scenario file"):
        load_scenario(tmp_path / "missing.toml")
    with pytest.raises(RetaskError, match="not valid TOML"):
        load_scenario(write(tmp_path, "[arena\nwidth = 1"))
    p = write(tmp_path, MINI.replace('spec = "G(pick -> F[0,30] (d_obj < 1))"', 'spec_file = "gone.stl"'))
    with pytest.raises(RetaskError, match="spec_file: cannot read"):
        load_scenario(p)


def test_extends_cycle_is_refused(tmp_path):
    write(tmp_path, 'extends = "b.toml"\n', "a.toml")
    write(tmp_path, 'extends = "a.toml"\n', "b.toml")
    with pytest.raises(RetaskError, match="extends"):
        load_scenario(tmp_path / "a.toml")


def test_extends_overrides_and_inherits(tmp_path):
    write(tmp_path, MINI, "base.toml")
    p = write(tmp_path, 'extends = "base.toml"\nname = "child"\n[robot]\nx = 4.5\n', "child.toml")
    sc = load_scenario(p)
    assert sc.name == "child" and sc.robot.x == 4.5 and sc.robot.y == 3.0 and len(sc.entities) == 2
    assert sc.spec_text.startswith("G(pick")


def test_a_scalar_where_a_table_belongs_is_named(tmp_path):
    from core.errors import RetaskError
    from sim2d.robot.scenario import load_scenario

    f = tmp_path / "s.toml"
    f.write_text('name = "x"\narena = 6\n[robot]\nx = 1\ny = 1\n')
    with pytest.raises(RetaskError) as ei:
        load_scenario(f)
    assert "arena: expected a table, got int" in str(ei.value)
