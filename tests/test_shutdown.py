"""Ctrl-C / SIGTERM (issue 21 §1): the console run-stops the robot first, closes its log with that record
and exits, whatever is running — here a running robot with the predictor thread and a Validate in the
API's pool. (It once printed "Server stopped", kept stepping the robot for 2.5 min and exited 13 min later.)"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time

import pytest
from conftest import ROOT, ApiClient, console_process, free_port

from sim2d.task.mcap_log import read_log

MAGIC = b"\x89MCAP0\r\n"
COLLECT = (ROOT / "static" / "specs" / "collect.stl").read_text()


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_a_signal_run_stops_first_closes_the_log_and_ends_the_process(tmp_path, sig):
    port, api_port = free_port(), free_port()
    log_path = tmp_path / "run.mcap"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    args = ["--port", str(port), "--api-port", str(api_port), "--no-urdf", "--log", str(log_path)]
    with console_process(args, cwd=tmp_path, env=env, stop=signal.SIGKILL) as proc:
        c = ApiClient(f"ws://127.0.0.1:{api_port}")
        deadline = time.monotonic() + 90
        while c.ok("state")["t"] < 0.5 and time.monotonic() < deadline:  # the robot is being stepped
            time.sleep(0.1)
        assert c.ok("state")["console"]["mode"] == "running"
        c.send_raw(json.dumps({"id": 99, "op": "modify", "spec": COLLECT + "\n& F[0,80](d_obj2 < 1)",
                               "dry_run": True}))  # a Validate (Spot, the predictor) on its way
        proc.proc.send_signal(sig)
        try:
            rest, _ = proc.proc.communicate(timeout=90)  # generous: the property is that it ends at all
        except subprocess.TimeoutExpired:
            pytest.fail("the console did not end after " + sig.name)
        proc.lines.append(rest or "")
        try:
            c.close()
        except Exception:  # the console closed the socket first: that is fine
            pass
    assert proc.proc.returncode == 0, proc.output
    assert "Traceback" not in proc.output, proc.output
    data = log_path.read_bytes()
    assert data.startswith(MAGIC) and data.endswith(MAGIC), "the log was not closed"  # summary and footer
    got = read_log(log_path)
    stops = [w for w in got["/warning"] if w.get("kind") == "runstop"]
    assert stops and f"console shutting down ({sig.name if sig != signal.SIGINT else 'Ctrl-C'})" in stops[-1]["text"]
    assert stops[-1]["t"] >= got["/state"][-1]["t"] - 0.05 - 1e-9  # the stop is the run's last word
