"""Issue 7: the MCAP log of a ``retask sim`` killed with SIGKILL mid-run is readable up to the last flushed
chunk and holds every accepted modification logged before the kill.

The runner goes ~100x faster than real time and writes /state, /control and /obligations every step, so
its 32 KiB zstd chunks fill every few simulated seconds (sim2d/task/mcap_log.py: each chunk reaches the OS as
soon as it is written). The script is demo3 (cones moved, pick, the Ψ_avoid conjunction) plus a timing
modification every 2 simulated seconds, with ``--until`` far beyond what the test waits for; the process
is killed once its log, read back as it grows, holds ``KILL_AFTER_STATES`` control steps (a condition on
the file, not on wall time: a loaded machine logs fewer steps a second, never fewer before the kill).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from sim2d.task.mcap_log import read_log
from sim2d.task.runner import load_script

ROOT = Path(__file__).resolve().parents[1]
LAB = ROOT / "static" / "scenarios" / "lab.toml"
DEMO3 = ROOT / "static" / "scripts" / "demo3.toml"
COLLECT = (ROOT / "static" / "specs" / "collect.stl").read_text(encoding="utf-8")
AVOID = "G[0,{b}](dist(cone1) > 0.3 & dist(cone2) > 0.3)"
MAGIC = b"\x89MCAP0\r\n"
KILL_AFTER_STATES = 720
"""/state records (36 s simulated: 18 modifications) readable in the file before the SIGKILL."""
WAIT_S = 600.0
"""How long the runner may take to log them (at load 30 it logged 460 in 180 s): ends when they are there."""


def _script(tmp_path: Path, until: float, every: float = 2.0) -> tuple[Path, list[tuple[float, str]]]:
    """demo3 plus a timing change of Ψ_avoid's bound every ``every`` s; returns the file and the mods."""
    demo = DEMO3.read_text(encoding="utf-8").replace("until = 85.0", f"until = {until:g}")
    assert f"until = {until:g}" in demo
    mods = [(1.5, "& G[0,100](dist(cone1) > 0.3 & dist(cone2) > 0.3)")]  # demo3's own conjunction
    lines = [demo]
    k = 0
    t = 3.0
    while t < until:
        k += 1
        text = COLLECT + "\n& " + AVOID.format(b=100 + k)  # the full Ψ_new: a timing change
        lines.append(f"[[action]]\nt = {t:g}\nmodify = {json.dumps(text)}\n")
        mods.append((t, text))
        t += every
    p = tmp_path / "long_demo3.toml"
    p.write_text("\n".join(lines), encoding="utf-8")
    sc = load_script(p)
    assert [(a.t, a.text) for a in sc.actions if a.kind == "modify"] == mods
    return p, mods


def test_sigkill_mid_run_leaves_a_readable_log_with_every_accepted_modification(tmp_path):
    until = 20000.0
    script, mods = _script(tmp_path, until)
    log = tmp_path / "run.mcap"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen(
        [sys.executable, "-m", "console.cli", "sim", str(LAB), "--script", str(script), "--log", str(log)],
        cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
    )
    started = time.monotonic()
    peek = tmp_path / "peek.mcap"

    def logged_states() -> int:  # what a reader gets from the file now (a copy: the runner keeps writing)
        # ~750 bytes a state: below 400 kB there are far fewer (not worth reading: the CPU is shared)
        if not log.exists() or log.stat().st_size < 400_000:
            return 0
        peek.write_bytes(log.read_bytes())
        return len(read_log(peek)["/state"])

    try:
        deadline = time.monotonic() + WAIT_S
        while (n_before := logged_states()) < KILL_AFTER_STATES:
            assert proc.poll() is None, proc.stderr.read().decode(errors="replace")
            assert time.monotonic() < deadline, f"only {n_before} states logged in {WAIT_S:g} s"
            time.sleep(0.5)
        assert proc.poll() is None, "the runner finished before it could be killed"
        wall = time.monotonic() - started
        size_at_kill = log.stat().st_size
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        proc.stderr.close()
    assert proc.returncode == -signal.SIGKILL
    data = log.read_bytes()
    assert data.startswith(MAGIC) and not data.endswith(MAGIC)  # killed before the summary and footer
    assert len(data) >= size_at_kill > 100_000, (len(data), size_at_kill)  # several chunks had been flushed

    msgs = read_log(log)
    states = msgs["/state"]
    assert len(states) >= n_before >= KILL_AFTER_STATES, (len(states), n_before)
    ts = np.array([m["t"] for m in states])
    # every control step from t = 0 up to the last flushed one, none missing, none repeated
    assert ts[0] == 0.0 and np.allclose(np.diff(ts), 0.05, atol=1e-6), ts[:5]
    t_last = ts[-1]
    assert t_last < until
    assert len(msgs["/control"]) >= len(states) - 1 and len(msgs["/obligations"]) >= len(states) - 1
    # demo3's actions are there: the cones moved at 0.5, pick at 1.0, the conjunction at 1.5
    assert [(m["entity"], m["x"], m["y"]) for m in msgs["/move"]] == [("cone1", 9.0, 5.0), ("cone2", 4.0, 1.2)]
    assert [m["name"] for m in msgs["/event"]] == ["pick"] and abs(msgs["/event"][0]["t"] - 1.0) < 1e-6
    # every modification applied before the last flushed step is in the file, in order, accepted
    logged = msgs["/modification"]
    expected = [text for t, text in mods if t <= t_last + 1e-9]
    assert len(expected) > 15, (len(expected), t_last)
    assert [m["text"] for m in logged[: len(expected)]] == expected
    assert len(logged) <= len(expected) + 1  # at most the one whose step did not make it to disk
    assert all(m["ok"] for m in logged)
    assert logged[0]["kinds"] == ["conjunction"] and all(m["kinds"] == ["timing"] for m in logged[1:])
    for m, (t, _text) in zip(logged, mods):
        assert abs(m["t"] - t) < 0.05 + 1e-9
    assert f"G[0,{100 + len(expected) - 1}]" in logged[len(expected) - 1]["spec"]
    # the mcap package itself reads the same records from the truncated file
    from mcap.reader import NonSeekingReader

    n = 0
    with open(log, "rb") as f:
        try:
            for _schema, channel, _msg in NonSeekingReader(f).iter_messages(log_time_order=False):
                n += channel.message_encoding == "json"  # read_log leaves out Foxglove's protobuf scene
        except Exception:  # the cut tail
            pass
    assert n == sum(len(v) for v in msgs.values())
    sim_rate = t_last / wall
    print(f"\ncrash log: killed {wall:.2f} s after the start, {t_last:.1f} s simulated ({sim_rate:.0f}x), "
          f"{len(data)} bytes, {n} records, {len(logged)} modifications")
