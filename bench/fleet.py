"""A fleet on one machine: N = 1, 3, 10 ``retask robot`` processes at 20 Hz and one fleet console, on Zenoh.

Targets (issue 12), at N = 10: every robot keeps its 20 Hz, state -> console p99 <= 50 ms, run-stop to
all <= 100 ms (p99).

Each robot is its own process on loopback Zenoh (explicit tls/ or tcp/127.0.0.1 endpoints, multicast off), running
``G(alarm -> F[0,25](dist(x, y) < 1)) & G[0,3600](dist(<peer>) > 0.5)`` with the alarm latched, so it
drives and its barriers use a peer's position from Zenoh. A real ``retask console --fleet`` process
renders them (no browser attached); this script is a second console-side client (``FleetClient``) that
measures. Measured over ``--seconds`` (warm: after every robot has been heard and has stepped 2 s):

- ``step_hz_min``: the slowest robot's control steps per second (its sim time advance / dt / wall time);
- ``state_hz_min`` / ``state_hz_median``: state messages per second received per robot (one per step);
- ``step_ms_median_max`` / ``step_ms_p99_max``: the worst robot's own control-step time (its status);
- ``overruns_total``: control periods the robots' loops fell behind by more than 5 steps;
- ``latency_ms_median`` / ``latency_ms_p99``: a state message's wall stamp to its arrival here;
- ``modify_ms_first`` / ``modify_ms_median``: an applied conjunction's round trip to robot r0, the first
  (cold: Spot translates in the robot's helper process) and the median of the rest (warm: same LTL shape);
- ``run_stop_all_ms_median`` / ``run_stop_all_ms_p99``: one query on retask/<fleet>/*/stop until every
  robot's confirmation (then everyone resumes; ``--stops`` trials);
- ``console_cpu_percent``: the console process's CPU over the window, % of one core.

Each size runs once per ``--transports`` (default ``tls,tcp``): ``tls`` is the default fleet (TLS with mutual
authentication under a fleet CA made for the run, Zenoh access control on every session); ``tcp`` is
``--insecure``. The row's ``transport`` says which.

Usage: ``python bench/fleet.py [--json] [--sizes 1,3,10] [--transports tls,tcp] [--seconds S] [--stops K]``.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _common import (  # _common also puts the repository on sys.path
    _ROOT,
    cpu_seconds,
    emit,
    free_port,
    median,
    percentile,
)

from console import fleetcerts
from console.fleetlink import FleetClient


def _scenario(n: int, path: Path) -> list[str]:
    names = [f"r{i}" for i in range(n)]
    lines = ['name = "bench"', "[arena]", "width = 24.0", "height = 12.0",
             "[entities.cone1]", 'kind = "cone"', "x = 23.0", "y = 11.0", "[vocabulary]", 'events = ["alarm"]']
    for i, name in enumerate(names):
        x, y = 2.0 + 4.0 * (i % 5), 2.0 + 6.0 * (i // 5)
        peer = names[(i + 1) % n]
        keep = f" & G[0,3600](dist({peer}) > 0.5)" if n > 1 else ""
        lines += ["[[robot]]", f'name = "{name}"', f"x = {x}", f"y = {y}",
                  f'spec = "G(alarm -> F[0,25](dist({x + 1.5}, {y + 2.0}) < 1)){keep}"']
    path.write_text("\n".join(lines) + "\n")
    return names


def run(n: int, seconds: float, stops: int, tmp: Path, transport: str = "tls") -> dict:
    scen = tmp / f"fleet{n}.toml"
    names = _scenario(n, scen)
    fleet = f"bench{n}{transport}"
    ports = [free_port() for _ in names]
    eps = [f"{transport}/127.0.0.1:{p}" for p in ports]
    if transport == "tls":
        certs = fleetcerts.make_fleet(tmp / f"certs-{fleet}", names, ["page", "meter"])
        robot_sec, page_sec = ["--certs", str(certs)], ["--certs", str(certs), "--name", "page"]
        security = fleetcerts.load(certs, "meter", fleet, role="console")
    else:
        robot_sec = page_sec = ["--insecure"]
        security = None
    procs = []
    for i, name in enumerate(names):
        cmd = [sys.executable, "-m", "console.cli", "robot", "--scenario", str(scen), "--robot", name,
               "--fleet", fleet, "--listen", eps[i], *robot_sec] + [a for j in range(i) for a in ("--connect", eps[j])]
        procs.append(subprocess.Popen(cmd, cwd=_ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
    con = subprocess.Popen([sys.executable, "-m", "console.cli", "console", "--fleet", fleet, "--connect",
                            eps[0], "--port", str(free_port()), *page_sec], cwd=_ROOT,
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    c = FleetClient(fleet, connect=[eps[0]], security=security)
    try:
        t_up = time.monotonic()
        def up(c) -> bool:
            dead = [names[i] for i, p in enumerate(procs) if p.poll() is not None]
            if dead:
                raise SystemExit(f"N={n}: robot process {dead[0]} exited (try it by hand: {scen})")
            return all(c.condition(x) == "live" for x in names)

        if not c.wait_for(up, 180):
            raise SystemExit(f"N={n}: not every robot came up: {[r['robot'] for r in c.overview()]}")
        up_s = time.monotonic() - t_up
        for name in names:
            c.request(name, "event", name="alarm", value=True)
        c.wait_for(lambda c: all((c.view(x).state or {}).get("t", 0) > 2.0 for x in names), 60)
        for v in (c.view(x) for x in names):
            v.latency_ms.clear()
        seq0 = {x: c.view(x).state["seq"] for x in names}
        t0s = {x: c.view(x).state["t"] for x in names}
        cpu0, w0 = cpu_seconds(con.pid), time.monotonic()
        time.sleep(seconds)
        cpu1, w1 = cpu_seconds(con.pid), time.monotonic()
        hz = [(c.view(x).state["seq"] - seq0[x]) / (w1 - w0) for x in names]
        dt = 0.05
        step_hz = [(c.view(x).state["t"] - t0s[x]) / dt / (w1 - w0) for x in names]
        lat = c.latency_ms()
        status = [c.view(x).status or {} for x in names]
        mods = []
        for k in range(5):
            t0 = time.perf_counter()
            r = c.request(names[0], "modify", spec=f"& G[0,{100 + k}](dist(cone1) > 0.{k + 1})")
            mods.append((time.perf_counter() - t0) * 1e3)
            assert r.ok and r.result["ok"], r.body
        rs = []
        for _ in range(stops):
            t0 = time.perf_counter()
            out = c.run_stop_all("bench", timeout=10.0)
            rs.append((time.perf_counter() - t0) * 1e3)
            assert not out["missing"], out
            c.request_all("resume")
            time.sleep(0.1)
        return {
            "transport": transport,
            "robots": n,
            "startup_s": up_s,
            "step_hz_min": min(step_hz),
            "state_hz_min": min(hz),
            "state_hz_median": median(hz),
            "step_ms_median_max": max(s.get("step_ms_median") or float("nan") for s in status),
            "step_ms_p99_max": max(s.get("step_ms_p99") or float("nan") for s in status),
            "overruns_total": sum(s.get("overruns") or 0 for s in status),
            "latency_ms_median": median(lat),
            "latency_ms_p99": percentile(lat, 99),
            "modify_ms_first": mods[0],
            "modify_ms_median": median(mods[1:]),
            "run_stop_all_ms_median": median(rs),
            "run_stop_all_ms_p99": percentile(rs, 99),
            "console_cpu_percent": 100.0 * (cpu1 - cpu0) / (w1 - w0),
        }
    finally:
        c.close()
        for p in (*procs, con):
            p.send_signal(signal.SIGTERM)
        for p in (*procs, con):
            try:
                p.wait(20)
            except subprocess.TimeoutExpired:
                p.kill()


def main(argv: list[str]) -> None:
    def opt(name: str, default: str) -> str:
        return argv[argv.index(name) + 1] if name in argv else default

    sizes = [int(x) for x in opt("--sizes", "1,3,10").split(",")]
    transports = [x for x in opt("--transports", "tls,tcp").split(",") if x]
    if set(transports) - {"tls", "tcp"}:
        raise SystemExit(f"--transports: tls and/or tcp, got {transports}")
    seconds, stops = float(opt("--seconds", "8")), int(opt("--stops", "20"))
    with tempfile.TemporaryDirectory() as d:
        rows = [run(n, seconds, stops, Path(d), tr) for n in sizes for tr in transports]
    emit({"rows": rows, "seconds": seconds, "cores": os.cpu_count()}, argv,
         title="fleet on one machine (warm; loopback Zenoh: tls = mTLS + access control, tcp = --insecure)")


if __name__ == "__main__":
    main(sys.argv[1:])
