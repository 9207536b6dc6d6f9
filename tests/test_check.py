"""``retask check``: exit codes, located errors with a caret, --json, scenario vocabulary."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from sim2d.task.checkcli import main

LAB = "static/scenarios/lab.toml"


def test_collect_against_the_lab_scenario(capsys):
    assert main(["static/specs/collect.stl", "--scenario", LAB, "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["ok"] and out["events"] == ["pick"]
    kinds = sorted(p["kind"] for p in out["propositions"])
    assert kinds.count("F") == 6 and kinds.count("U-hold") == 1 and kinds.count("observed") == 5
    assert [a["states"] for a in out["automata"]] == [2, 2, 5, 2, 5]
    assert "G(e_pick -> (F p" in out["ltl"]
    pick = next(p for p in out["propositions"] if p["text"].startswith("F[0,30]"))
    assert pick["trigger"] == "pick" and pick["bound"] == [0.0, 30.0]


def test_collect_needs_the_scenario_names(capsys, tmp_path):
    # the shipped file names its scenario in a leading comment, so it checks as it is
    assert main(["static/specs/collect.stl", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["events"] == ["pick"]
    # without that comment it is checked against the point robot, which has no d_obj
    bare = tmp_path / "collect.stl"
    bare.write_text("\n".join(ln for ln in open("static/specs/collect.stl").read().splitlines()
                              if not ln.startswith("# scenario:")))
    assert main([str(bare), "--json"]) == 2
    err = json.loads(capsys.readouterr().out)["error"]
    assert err["line"] == 6 and "d_obj" in err["message"]


def test_bad_spec_prints_file_line_col_caret_and_expected(tmp_path, capsys):
    f = tmp_path / "bad.stl"
    f.write_text("# a comment\nG(alarm -> F[0,7](dist(3,4) < ))\n")
    assert main([str(f)]) == 2
    err = capsys.readouterr().err.splitlines()
    assert err[0] == f"{f}:2:31: unexpected ')'"
    assert err[2].index("^") - 4 == 30  # caret under column 31 of the echoed line
    assert err[3].startswith("  expected an expression")


@pytest.mark.parametrize("text, line, col, word", [
    ("", 1, 1, "empty"),
    ("F[5,2](x > 1)", 1, 3, "bound"),
    ("G(alarm -> F[0,7](alarm < 1))", 1, 19, "event"),
])
def test_validation_errors_are_located(tmp_path, capsys, text, line, col, word):
    f = tmp_path / "s.stl"
    f.write_text(text)
    assert main([str(f), "--json"]) == 2
    err = json.loads(capsys.readouterr().out)["error"]
    assert (err["line"], err["column"]) == (line, col) and word in err["message"].lower()


def test_stdin_and_the_console_script():
    out = subprocess.run([sys.executable, "-m", "console.cli", "check", "-"], input="F[0,5](x > 1)",
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and "automata (1 components" in out.stdout
