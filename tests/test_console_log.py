"""Issue 10 §4: the console keeps a run log by default (runs/, rotated by size); a log that cannot be
written is a located error at start and a warning mid-run, never a traceback or a stopped run."""

from __future__ import annotations

import json
import logging
import os
import socket
from pathlib import Path

import pytest
from conftest import ApiClient, console_process, free_port

from console.runlog import open_run_log
from console.startup import build_parser, main
from core.errors import RetaskError
from sim2d.robot.scenario import load_scenario
from sim2d.task.mcap_log import McapLog, part_path, read_log
from sim2d.task.session import Session

ROOT = Path(__file__).resolve().parents[1]
LAB = ROOT / "static" / "scenarios" / "lab.toml"
COLLECT = (ROOT / "static" / "specs" / "collect.stl").read_text(encoding="utf-8")
AVOID = "\n& G[0,100](dist(cone1) > 0.3 & dist(cone2) > 0.3)"
MAGIC = b"\x89MCAP0\r\n"


def test_console_with_defaults_writes_a_log_under_runs(tmp_path):
    """The real CLI in an empty working directory, no log option: a new file under runs/ that holds an
    accepted modification while the console still runs, and is finished (summary) after Ctrl-C."""
    port, api_port = free_port(), free_port()
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    with console_process(["--port", str(port), "--api-port", str(api_port), "--no-urdf", "--paused"], cwd=tmp_path,
                         env=env) as proc:
        logs = sorted((tmp_path / "runs").glob("retask-*.mcap"))
        assert len(logs) == 1, list((tmp_path / "runs").iterdir())
        assert any(f"run log runs/{logs[0].name}" in ln for ln in proc.lines), proc.output
        c = ApiClient(f"ws://127.0.0.1:{api_port}")
        c.ok("step", n=3)
        res = c.ok("modify", spec=COLLECT + AVOID)
        assert res["ok"] is True
        assert [m["text"] for m in read_log(logs[0])["/modification"]] == [COLLECT + AVOID]  # on disk now
        assert c.ok("state")["log"]["path"] == f"runs/{logs[0].name}"
        c.close()
    out = proc.output
    assert proc.proc.returncode == 0, out
    assert "Traceback" not in out, out
    data = logs[0].read_bytes()
    assert data.startswith(MAGIC) and data.endswith(MAGIC)  # finished: summary and footer written
    got = read_log(logs[0])
    assert [m["t"] for m in got["/state"]][:3] == pytest.approx([0.0, 0.05, 0.1])


def test_default_log_path_is_new_per_run_and_no_log_keeps_none(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    a = open_run_log(build_parser().parse_args([]))
    b = open_run_log(build_parser().parse_args([]))  # same second: a different file, nothing overwritten
    try:
        assert Path(a.path).parent == Path("runs") and Path(b.path).parent == Path("runs")
        assert a.path != b.path and Path(a.path).name.startswith("retask-") and a.path.endswith(".mcap")
        assert a.max_bytes == 256_000_000
    finally:
        a.close()
        b.close()
    assert open_run_log(build_parser().parse_args(["--no-log"])) is None
    with pytest.raises(SystemExit):
        build_parser().parse_args(["--no-log", "--log", "x.mcap"])


def test_a_console_that_cannot_start_leaves_no_log(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["--scenario", str(tmp_path / "missing.toml"), "--no-urdf", "--no-token"]) == 2
    assert "missing.toml" in capsys.readouterr().err
    assert list((tmp_path / "runs").glob("*")) == []


def test_a_console_that_cannot_bind_leaves_no_log(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        api_port = taken.getsockname()[1]
        assert main(["--port", str(free_port()), "--api-port", str(api_port), "--no-urdf", "--no-token"]) == 1
    assert "cannot bind" in capsys.readouterr().err
    assert list((tmp_path / "runs").glob("*")) == []


def test_log_rotates_at_the_size_limit(tmp_path):
    """--log-max-mb 0.05: each file is finished near 50 kB and the run goes on in run.1.mcap, run.2.mcap…;
    every file is a complete MCAP, and together they hold every step once, in order."""
    log = open_run_log(build_parser().parse_args(["--log", str(tmp_path / "run.mcap"), "--log-max-mb", "0.05"]))
    s = Session(load_scenario(LAB), log=log)
    s.step(400)
    s.modify(COLLECT + AVOID)
    s.step(400)
    log.close()
    paths = log.paths
    assert len(paths) >= 3, paths
    assert paths == [part_path(tmp_path / "run.mcap", n) for n in range(len(paths))]
    assert paths[1] == str(tmp_path / "run.1.mcap")
    ts = []
    mods = []
    for p in paths:
        data = Path(p).read_bytes()
        assert data.startswith(MAGIC) and data.endswith(MAGIC), p
        got = read_log(p)
        ts += [m["t"] for m in got["/state"]]
        mods += [m["text"] for m in got["/modification"]]
    for p in paths[:-1]:
        assert 50_000 <= Path(p).stat().st_size <= 50_000 + 64 * 1024, (p, Path(p).stat().st_size)
    assert ts == pytest.approx([0.05 * k for k in range(800)])
    assert mods == [COLLECT + AVOID]


def test_log_that_cannot_be_written_is_a_located_error_not_a_traceback(capsys):
    assert main(["--log", "/dev/full", "--no-urdf", "--no-token"]) == 2
    err = capsys.readouterr().err
    assert "--log /dev/full: cannot write the log: No space left on device" in err
    assert "Traceback" not in err
    with pytest.raises(RetaskError, match="--log-max-mb must be between"):
        open_run_log(build_parser().parse_args(["--log-max-mb", "nan"]))


def test_log_write_error_mid_run_warns_once_and_the_run_goes_on(tmp_path, caplog):
    """The log's file descriptor starts failing (ENOSPC: /dev/full dup'ed over it): steps, events and an
    accepted modification go on, the error is logged once naming the file, and telemetry reports it."""
    p = tmp_path / "run.mcap"
    log = McapLog(p, chunk_size=4096)
    s = Session(load_scenario(LAB), log=log)
    s.step(5)
    s.modify(COLLECT + AVOID)
    full = os.open("/dev/full", os.O_WRONLY)
    try:
        os.dup2(full, log._f.fileno())
    finally:
        os.close(full)
    with caplog.at_level(logging.WARNING, logger="retask.log"):
        s.step(200)
        res = s.modify(COLLECT + AVOID.replace("100", "101"))
        s.event("pick")
        s.step(50)
    assert res.ok
    assert s.t == pytest.approx(0.05 * 255)
    errors = [r for r in caplog.records if r.name == "retask.log"]
    assert len(errors) == 1 and errors[0].levelno == logging.ERROR, [r.getMessage() for r in errors]
    assert str(p) in errors[0].getMessage() and "No space left on device" in errors[0].getMessage()
    st = s.telemetry()["log"]
    assert st["error"] == log.error and str(p) in st["error"] and st["dropped"] > 0
    log.close()  # closing a failed log is quiet
    got = read_log(p)  # what reached the file before the failure is still readable
    assert [m["text"] for m in got["/modification"]] == [COLLECT + AVOID]
    assert json.dumps(st)  # telemetry stays JSON
