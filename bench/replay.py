"""Opening a large log from a live console (issue 19 §3): what it costs the live robot and the console.

Builds a console-like log of ``--steps`` control steps (/state, /control, /obligations each padded with
``--pad`` small JSON objects, as a real log's many small fields: what costs a reader Python objects), starts a live
console in this process (lab scenario, real time, no page) and calls ``op_open_replay`` on the log, while a
listener notes every control step. Measured: ``open_s`` (the call), ``live_gap_max_ms`` (the longest wait
between two live control steps during the call; the period is 50 ms), ``live_steps_during_open``,
``live_rss_growth_mb`` (this process's resident memory after the call minus before), ``child_rss_peak_mb``
(the replay process's peak RSS, when the replay is a process: 0 otherwise), and ``json_mb`` / ``file_mb``.

Usage: ``python bench/replay.py [--json] [--steps N] [--pad BYTES] [--code DIR]`` (``--code``: import the
project from DIR, e.g. another checkout, for a before/after).
"""

from __future__ import annotations

import json
import os
import sys
import tempfile
import threading
import time

from _common import emit

if "--code" in sys.argv:
    sys.path.insert(0, os.path.abspath(sys.argv[sys.argv.index("--code") + 1]))


def _opt(argv: list[str], name: str, default: str) -> str:
    return argv[argv.index(name) + 1] if name in argv else default


def _rss_mb(pid: int | str = "self", key: str = "VmRSS") -> float:
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith(key + ":"):
                    return int(line.split()[1]) / 1024
    except OSError:
        pass
    return 0.0


def build_log(path: str, steps: int, npad: int) -> float:
    from sim2d.robot.scenario import load_scenario
    from sim2d.task.mcap_log import McapLog

    sc = load_scenario(os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                                    "static", "scenarios", "lab.toml"))
    lg = McapLog(path)
    lg.write("/run", 0.0, {"scenario": sc.name, "path": sc.path, "spec": sc.spec_text,
                           "vocabulary": sc.vocabulary.to_dict(), "dt": 0.05})
    size = 0
    pad = [{"k": i, "v": 0.5 * i, "ok": True} for i in range(npad)]
    for k in range(steps):
        t = k * 0.05
        for topic, payload in (
            ("/state", {"state": {"x": 0.001 * k, "y": 0.0, "theta": 0.0, "d": 0.3, "z": 0.8, "beta": 1.0},
                        "tip": {}, "entities": {"obj1": [1.0, 1.0, 0.8]}, "held": None, "pad": pad}),
            ("/control", {"u": {"v": 0.1}, "v": 0.1, "w": 0.0, "qp_status": "solved", "pad": pad}),
            ("/obligations", {"active": [{"name": "p0", "text": "F[0,30](d_obj < 1)", "robustness": -1.0}],
                              "pad": pad}),
        ):
            lg.write(topic, t, payload)
            size += len(json.dumps(payload))
    lg.close()
    return size / 1e6


def main(argv: list[str]) -> int:
    steps = int(_opt(argv, "--steps", "15000"))
    pad = int(_opt(argv, "--pad", "60"))
    from console.app import ConsoleApp
    from console.startup import make_session

    tmp = tempfile.mkdtemp(prefix="retask-bench-replay-")
    path = os.path.join(tmp, "big.mcap")
    json_mb = build_log(path, steps, pad)
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    app = ConsoleApp(make_session(os.path.join(root, "static", "scenarios", "lab.toml")), viser=False,
                     port=_free(), api_port=_free(), paused=False, urdf=False)
    app.start()
    stamps: list[float] = []
    app.loop.add_listener(lambda: stamps.append(time.monotonic()))
    time.sleep(2.0)
    rss0 = _rss_mb()
    out: dict = {}
    t0 = time.monotonic()
    th = threading.Thread(target=lambda: out.update(r=app.op_open_replay(path)))
    th.start()
    th.join()
    t1 = time.monotonic()
    during = [s for s in stamps if t0 <= s <= t1]
    gaps = [b - a for a, b in zip([t0, *during], [*during, t1], strict=True)]
    child = app.replay_app
    pid = getattr(getattr(child, "proc", None), "pid", None)
    figures = {
        "open_s": t1 - t0,
        "live_gap_max_ms": 1e3 * max(gaps),
        "live_steps_during_open": len(during),
        "live_rss_growth_mb": _rss_mb() - rss0,
        "child_rss_peak_mb": _rss_mb(pid, "VmHWM") if pid else 0.0,
        "json_mb": json_mb,
        "file_mb": os.path.getsize(path) / 1e6,
        "steps_in_log": steps,
        "load_avg_1min": os.getloadavg()[0],
        "cpus": os.cpu_count(),
    }
    app.stop()
    os.unlink(path)
    os.rmdir(tmp)
    emit(figures, argv, title="open_replay of a large log from a live console; bench/replay.py")
    return 0


def _free() -> int:
    from _common import free_port

    return free_port()


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
