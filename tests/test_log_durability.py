"""Issue 10 §4: no accepted modification is lost. Its record is on disk (flushed and fsynced) before
``Session.modify`` returns, so before the API, the GUI or a script hears of it; a crash at any moment
leaves a log the mcap reader reads, holding every acknowledged modification."""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mcap.reader import NonSeekingReader

from sim2d.robot.scenario import load_scenario
from sim2d.task.mcap_log import McapLog, read_log
from sim2d.task.session import Session

ROOT = Path(__file__).resolve().parents[1]
LAB = ROOT / "static" / "scenarios" / "lab.toml"
COLLECT = (ROOT / "static" / "specs" / "collect.stl").read_text(encoding="utf-8")
MAGIC = b"\x89MCAP0\r\n"


def _mod(k: int) -> str:
    return COLLECT + f"\n& G[0,{100 + k}](dist(cone1) > 0.3 & dist(cone2) > 0.3)"


def _on_disk(path: Path) -> dict[str, list[dict]]:
    """What another process would read from the file right now (the writer is still open)."""
    return read_log(path)


def test_an_accepted_modification_is_in_the_file_when_modify_returns(tmp_path):
    p = tmp_path / "run.mcap"
    log = McapLog(p)  # 32 KiB chunks: a few steps and a modification do not fill one
    s = Session(load_scenario(LAB), log=log)
    try:
        s.step(3)
        s.modify(_mod(1))
        got = _on_disk(p)
        assert [m["text"] for m in got["/modification"]] == [_mod(1)]
        assert [m["t"] for m in got["/state"]] == pytest.approx([0.0, 0.05, 0.1])  # and all before it
        s.step(2)
        s.modify(_mod(2))
        assert [m["text"] for m in _on_disk(p)["/modification"]] == [_mod(1), _mod(2)]
        # high-rate records stay chunked: two more steps are not forced out
        s.step(2)
        assert len(_on_disk(p)["/state"]) == 5
    finally:
        log.close()
    assert len(read_log(p)["/state"]) == 7


def test_write_durable_and_sync_put_records_on_disk(tmp_path):
    p = tmp_path / "d.mcap"
    with McapLog(p) as log:
        log.write("/event", 0.5, {"name": "pick", "value": None})
        assert _on_disk(p)["/event"] == []  # chunked
        assert log.write_durable("/move", 1.0, {"entity": "cone1", "x": 1.0, "y": 2.0}) is True
        got = _on_disk(p)
        assert [m["name"] for m in got["/event"]] == ["pick"]
        assert got["/move"] == [{"entity": "cone1", "x": 1.0, "y": 2.0, "t": 1.0}]


def _read_until(proc: subprocess.Popen, prefix: str, lines: list[str], deadline: float) -> str:
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            raise AssertionError("crash child ended early:\n" + "".join(lines) + proc.stderr.read())
        lines.append(line)
        if line.startswith(prefix):
            return line.strip()
    raise AssertionError(f"no {prefix!r} from the crash child in time:\n" + "".join(lines))


def test_sigkill_at_random_points_loses_no_acknowledged_modification(tmp_path):
    """10 trials: a worker acknowledges modifications as fast as it can and is SIGKILLed after a random
    number of them plus a random delay (mid-step, mid-modification, mid-write or mid-fsync). Every
    acknowledged modification is in its log, which the mcap reader reads (no summary: cut mid-run)."""
    rng = random.Random(20261215)
    env = dict(os.environ, PYTHONPATH=str(ROOT), OPENBLAS_NUM_THREADS="1", PYTHONUNBUFFERED="1")
    proc = subprocess.Popen(
        [sys.executable, str(ROOT / "tests" / "_crash_child.py")], cwd=ROOT, env=env, text=True,
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
    )
    acked_total = lost_total = 0
    try:
        lines: list[str] = []
        _read_until(proc, "ready", lines, time.monotonic() + 60)
        for trial in range(10):
            path = tmp_path / f"trial{trial}.mcap"
            proc.stdin.write(f"{path} {rng.randrange(1 << 30)}\n")
            proc.stdin.flush()
            deadline = time.monotonic() + 60
            pid = int(_read_until(proc, "pid ", lines, deadline).split()[1])
            target = rng.randint(1, 30)
            acks: list[int] = []
            while len(acks) < target:
                acks.append(int(_read_until(proc, "ack ", lines, deadline).split()[1]))
            time.sleep(rng.uniform(0.0, 0.01))  # a random point in the worker's loop, not a wait
            os.kill(pid, signal.SIGKILL)
            while True:  # acknowledgements written before the kill are still in the pipe
                line = _read_until(proc, "", lines, deadline).strip()
                if line.startswith("exit "):
                    status = int(line.split()[1])
                    break
                assert line.startswith("ack "), line
                acks.append(int(line.split()[1]))
            assert os.WIFSIGNALED(status) and os.WTERMSIG(status) == signal.SIGKILL, status
            assert acks == list(range(1, len(acks) + 1))

            data = path.read_bytes()
            assert data.startswith(MAGIC) and not data.endswith(MAGIC)  # killed: no summary, no footer
            logged = [m["text"] for m in read_log(path)["/modification"]]
            missing = [k for k in acks if _mod(k) not in logged]
            acked_total += len(acks)
            lost_total += len(missing)
            assert not missing, f"trial {trial}: acknowledged but not in the log: {missing} of {len(acks)}"
            assert logged[: len(acks)] == [_mod(k) for k in acks]
            assert len(logged) <= len(acks) + 1  # at most the one killed between fsync and its ack
            n = 0  # the mcap package reads the same records from the cut file
            with open(path, "rb") as f:
                try:
                    for _schema, channel, _msg in NonSeekingReader(f).iter_messages(log_time_order=False):
                        n += channel.message_encoding == "json"  # read_log leaves out the Foxglove scene
                except Exception:  # the cut tail
                    pass
            assert n == sum(len(v) for v in read_log(path).values())
    finally:
        proc.stdin.close()
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        proc.stdout.close()
        proc.stderr.close()
    assert acked_total >= 10 and lost_total == 0
    print(f"\ndurability: {acked_total} acknowledged modifications in 10 SIGKILLed runs, {lost_total} lost")
