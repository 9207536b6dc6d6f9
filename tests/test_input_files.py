"""Bad scenario and script files: each error names the file, the key and the problem; fuzzed files load
or are refused with such an error, and loadable scripts with bad actions run on.
"""

from __future__ import annotations

import json
import random
from pathlib import Path

import _corpus as C
import pytest

from core.errors import RetaskError, SpecError
from sim2d.robot.scenario import load_scenario
from sim2d.task.runner import load_script, run
from sim2d.task.session import Session

ROOT = Path(__file__).resolve().parents[1]
LAB_TOML = ROOT / "static" / "scenarios" / "lab.toml"
COLLECT = C.spec_texts()["collect.stl"]


MINI = """
name = "mini"
spec = "G(pick -> F[0,30](d_obj < 1))"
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
[entities.cone1]
kind = "cone"
x = 4.0
y = 1.0
[vocabulary]
events = ["pick"]
[vocabulary.lets]
d_obj = "dist(obj1)"
"""


_NO_WALLS = ("[[walls]]\na = [3.0, 0.0]\nb = [3.0, 2.0]\n", "")


@pytest.mark.parametrize("old,new,key,problem", [
    # (tests/test_scenario.py has entity x missing/str/nan, entity in a wall, unknown kind, ...; these are the rest)
    ("[robot]\nx = 5.0", "[robot]\nx = nan", "robot.x", "finite"),
    ("[robot]\nx = 5.0", "[robot]\nx = inf", "robot.x", "finite"),
    ("[robot]\nx = 5.0", "[robot]\nx = 5.0\ntheta = -inf", "robot.theta", "finite"),
    ("[robot]\nx = 5.0\ny = 3.0", "[robot]\ny = 3.0", "robot.x", "missing key"),
    ("[robot]\nx = 5.0", "[robot]\nx = true", "robot.x", "expected a number"),
    ("[robot]\nx = 5.0", "[robot]\nx = [5.0]", "robot.x", "expected a number"),
    ("a = [3.0, 0.0]", "a = [nan, 0.0]", "walls[0].a", "finite"),
    ("a = [3.0, 0.0]", "a = [3.0, inf]", "walls[0].a", "finite"),
    ("a = [3.0, 0.0]", 'a = ["3", 0.0]', "walls[0].a", "expected [x, y]"),
    ("b = [3.0, 2.0]", "b = [3.0, 2.0]\nthickness = nan", "walls[0].thickness", "finite"),
    ("b = [3.0, 2.0]", "b = [3.0, 2.0]\nthickness = 0", "walls[0].thickness", "positive"),
    ("b = [3.0, 2.0]", "b = [30.0, 2.0]", "walls[0].b", "outside the arena"),
    ((_NO_WALLS, ('name = "mini"', 'name = "mini"\nwalls = 3')), None, "walls", "array of tables"),
    ((_NO_WALLS, ('name = "mini"', 'name = "mini"\nwalls = [1, 2]')), None, "walls[0]", "expected a table"),
    ((("[arena]\nwidth = 6.0\nheight = 4.0\n", ""), ('name = "mini"', 'name = "mini"\narena = 6')), None,
     "arena", "expected a table"),
    ("height = 4.0", "height = nan", "arena.height", "finite"),
    ("height = 4.0", 'height = "4"', "arena.height", "expected a number"),
    ("z = 0.4", "z = nan", "entities.obj1.z", "finite"),
    ("y = 1.0\nz = 0.4", "y = inf\nz = 0.4", "entities.obj1.y", "finite"),
    ("z = 0.4", "z = 0.4\nradius = nan", "entities.obj1.radius", "finite"),
    ("z = 0.4", "z = 0.4\nradius = 0", "entities.obj1.radius", "positive"),
    ("z = 0.4", "z = 0.4\nheight = nan", "entities.obj1.height", "finite"),
    ("z = 0.4", "z = 0.4\ncolour = 'red'", "entities.obj1.colour", "unknown key"),
    ('kind = "object"', "kind = 3", "entities.obj1.kind", "expected a string"),
    ('kind = "object"\nx = 1.0', 'x = 1.0', "entities.obj1.kind", "missing key"),
    ('kind = "object"', 'kind = "Object"', "entities.obj1.kind", "unknown kind"),
    ('kind = "object"', 'kind = "rоbot"', "entities.obj1.kind", "unknown kind"),  # Cyrillic o
    ("x = 1.0\ny = 1.0\nz = 0.4", "x = 2.95\ny = 1.0\nz = 0.4", "entities.obj1", "inside walls[0]"),
    ("x = 4.0\ny = 1.0", "x = 4.9\ny = 2.9", "entities.cone1", "overlaps the robot"),
    ("[entities.obj1]", "[entities.x]", "entities.x", "not a state name"),
    ("[entities.obj1]", '[entities."obj 1"]', "entities.obj 1", "identifiers"),
    ("[entities.obj1]", "[entities.robot]", "entities.robot", "identifiers"),
    ('[entities.obj1]\nkind = "object"\nx = 1.0\ny = 1.0\nz = 0.4', "[entities]\nobj1 = 3",
     "entities.obj1", "expected a table"),
    ('events = ["pick"]', 'events = ["pick", "not an id"]', "vocabulary.events", "list of event names"),
    ('events = ["pick"]', 'events = ["pick", 3]', "vocabulary.events", "list of event names"),
    ('events = ["pick"]', 'events = ["pick"]\nbuttons = 1', "vocabulary.buttons", "unknown key"),
    ('d_obj = "dist(obj1)"', 'd_obj = "a"\na = "d_obj"', "vocabulary.lets", "refers to itself"),
    ('d_obj = "dist(obj1)"', 'd_obj = "dist(оbj1)"', "vocabulary.lets.d_obj", "bad expression"),
    ('d_obj = "dist(obj1)"', 'x = "dist(obj1)"', "vocabulary.lets.x", "let name"),
    ('d_obj = "dist(obj1)"', 'd_obj = "nan"', "vocabulary.lets.d_obj", "bad expression"),
    ('d_obj = "dist(obj1)"', 'd_obj = "  "', "vocabulary.lets.d_obj", "expression as text"),
    ('name = "mini"', "name = 3", "name", "expected a string"),
    ('name = "mini"', 'name = "mini"\nextends = 3', "extends", "file name"),
    ('name = "mini"', 'name = "mini"\nextends = "nope.toml"', "nope.toml", "no such scenario file"),
    ('spec = "G(pick -> F[0,30](d_obj < 1))"', "spec = 3", "spec", "expected a string"),
])
def test_scenario_errors_name_file_key_and_problem(tmp_path, old, new, key, problem):
    text = MINI
    for a, b in old if isinstance(old, tuple) else [(old, new)]:
        assert a in text, a
        text = text.replace(a, b, 1)
    p = tmp_path / "s.toml"
    p.write_text(text, encoding="utf-8")
    with pytest.raises(RetaskError) as e:
        load_scenario(p)
    msg = e.value.message
    assert str(tmp_path) in msg and key in msg and problem in msg, msg


def test_scenario_files_that_are_not_text(tmp_path):
    for name, data in [("bin.toml", bytes(range(256))), ("empty.toml", b""), ("nul.toml", b"\x00" * 64),
                       ("bom.toml", b"\xef\xbb\xbf" + MINI.encode()), ("latin1.toml", MINI.encode() + b"#\xe9\n")]:
        p = tmp_path / name
        p.write_bytes(data)
        with pytest.raises(RetaskError) as e:
            load_scenario(p)
        assert str(p) in e.value.message, e.value.message
    with pytest.raises(RetaskError, match="cannot read|no such"):
        load_scenario(tmp_path)  # a directory


def test_scenario_with_a_bad_spec_is_a_located_spec_error(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text(MINI.replace("d_obj < 1", "d_obj < nan"), encoding="utf-8")
    sc = load_scenario(p)  # the spec is parsed by the Session, with the scenario named as its source
    with pytest.raises(SpecError) as e:
        Session(sc)
    assert e.value.line == 1 and e.value.column is not None and str(p) in e.value.source


def test_scenario_mutation_fuzz(tmp_path):
    """Random edits of lab.toml: load_scenario and a Session on the result raise only RetaskError."""
    rng = random.Random(13)
    base = LAB_TOML.read_text(encoding="utf-8").replace('spec_file = "../specs/collect.stl"',
                                                         f"spec = {json.dumps(COLLECT)}")
    lines = base.splitlines()
    loaded = refused = 0
    for i in range(250):
        ls = list(lines)
        for _ in range(1 + rng.randrange(3)):
            k = rng.randrange(len(ls))
            op = rng.randrange(5)
            if op == 0:
                del ls[k]
            elif op == 1:
                ls[k] = ls[k].replace("=", "= nan #", 1) if "=" in ls[k] else ls[k] + " = 1"
            elif op == 2:
                ls[k] = C.mutate(ls[k], rng)
            elif op == 3:
                ls.insert(k, ls[rng.randrange(len(ls))])
            else:
                ls[k] = ls[k].replace("0", rng.choice(("-1", "99", "1e9", "inf", '"0"')), 1)
        p = tmp_path / f"m{i}.toml"
        p.write_text("\n".join(ls), encoding="utf-8", errors="surrogatepass")
        try:
            sc = load_scenario(p)
            s = Session(sc)
            s.step(3)
            loaded += 1
        except (RetaskError, SpecError) as e:
            refused += 1
            assert str(p) in e.message or isinstance(e, SpecError) or e.kind in ("runstop",), e.message
        except Exception as e:
            pytest.fail(f"{type(e).__name__}: {e}\n---\n" + "\n".join(ls))
    assert loaded > 20 and refused > 50, (loaded, refused)
    print(f"\nscenario fuzz: {loaded} loaded and ran, {refused} refused")


@pytest.mark.parametrize("text,where", [
    # (tests/test_runner.py has t missing/negative, two kinds, bad value, bad move, until, unknown keys)
    ("action = 3", "action: expected [[action]]"),
    ("[[action]]\nt = nan\nevent = 'pick'", "action[0].t: expected a finite number"),
    ("[[action]]\nt = inf\nevent = 'pick'", "action[0].t: expected a finite number"),
    ("[[action]]\nt = '1'\nevent = 'pick'", "action[0].t: expected a number, got str '1'"),
    ("[[action]]\nt = 1\nevent = 3", "action[0].event: expected"),
    ("[[action]]\nt = 1\nevent = {name = 'pick', colour = 1}", "action[0].event: expected"),
    ("[[action]]\nt = 1\nmodify = 3", "action[0].modify: expected spec text"),
    ("[[action]]\nt = 1\nmodify = '   '", "action[0].modify: expected spec text"),
    ("[[action]]\nt = 1\nmove = {entity = 'dep2', x = nan, y = 1}", "action[0].move.x: expected a finite"),
    ("[[action]]\nt = 1\nmove = {entity = 3, x = 1, y = 1}", "action[0].move: expected"),
    ("[[action]]\nt = 1\nmove = 'dep2'", "action[0].move: expected"),
    ("[[action]]\nt = 1", "action[0]: expected exactly one of event, modify, move"),
    ("[[action]]\nt = 1\nevent = 'pick'\n[[action]]\nt = 2\nteleport = 'robot'", "action[1].teleport"),
    ("until = nan", "until: expected a finite number"),
    ("until = 1e9", "until: expected 0 < until"),
    ("robot = 3", "robot: expected a table"),
    ("robot = {x = nan}", "robot.x: expected a finite number"),
    ("robot = {x = 'a'}", "robot.x: expected a number, got str 'a'"),
    ("action = [1, 2]", "action[0]: expected a table"),
])
def test_script_errors_name_file_and_key(tmp_path, text, where):
    p = tmp_path / "s.toml"
    p.write_text(text, encoding="utf-8")
    with pytest.raises(RetaskError) as e:
        load_script(p)
    assert str(p) in e.value.message and where in e.value.message, e.value.message


def test_script_with_bad_actions_runs_on_and_names_each(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text("\n".join([
        "until = 2.0",
        "[[action]]\nt = 0.2\nevent = 'nope'",
        "[[action]]\nt = 0.3\nmodify = 'G(pick -> F[0,30](d_obj < ))'",
        "[[action]]\nt = 0.4\nmove = {entity = 'obj9', x = 1.0, y = 1.0}",
        "[[action]]\nt = 0.5\nmove = {entity = 'robot', x = 1.0, y = 1.0}",
        "[[action]]\nt = 0.6\nmodify = 'F[0,9](x > 2)'",
        "[[action]]\nt = 0.7\nevent = 'pick'",
        "[[action]]\nt = 0.8\nmodify = '& G[0,100](dist(cone1) > 0.3)'",
    ]), encoding="utf-8")
    sm = run(str(LAB_TOML), script=p)
    errs = {e["action"]: e for e in sm["action_errors"]}
    assert sorted(errs) == [0, 1, 2, 3, 4], errs
    assert "unknown event" in errs[0]["error"]
    assert errs[1]["kind"] == "spec" and ":1:" in errs[1]["error"]
    assert "obj9" in errs[2]["error"] and "robot" in errs[3]["error"]
    assert errs[4]["kind"] == "mismatch"
    assert [m["text"] for m in sm["modifications"]] == ["& G[0,100](dist(cone1) > 0.3)"]
    assert sm["final"]["t"] == pytest.approx(2.05) and sm["runstop"] is None


def test_script_mutation_fuzz(tmp_path):
    rng = random.Random(17)
    base = (ROOT / "static" / "scripts" / "demo3.toml").read_text(encoding="utf-8")
    ok = bad = ran = 0
    for i in range(300):
        p = tmp_path / f"m{i}.toml"
        p.write_text(C.mutate(base, rng, 1 + rng.randrange(3)), encoding="utf-8", errors="surrogatepass")
        try:
            sc = load_script(p)
            ok += 1
        except RetaskError as e:
            bad += 1
            assert str(p) in e.message, e.message
            continue
        except Exception as e:
            pytest.fail(f"{type(e).__name__}: {e}\n---\n{p.read_text(errors='replace')}")
        if ran < 8:  # a few of the loadable ones really run (bad actions become action errors)
            ran += 1
            try:
                run(str(LAB_TOML), script=sc, until=1.0)
            except RetaskError as e:  # e.g. a robot start the scenario refuses
                assert e.message
    assert ok > 50 and bad > 20, (ok, bad)
    print(f"\nscript fuzz: {ok} loaded ({ran} ran), {bad} refused")
