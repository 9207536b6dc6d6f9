"""RUN-STOP acknowledgement latency under load. Target (issue 10 §1): p99 <= 100 ms under every load.

The console runs as a separate process (this script with ``--serve``): the lab scenario at real time, the
websocket API, no viser page (the GUI button calls the same ``op_run_stop``, on viser's event loop). The
measuring client sends ``run_stop``, times the reply, waits until the telemetry shows the robot commanded
still (mode run-stopped, u = 0, base v = 0), then ``resume``s for the next trial. Loads:

- ``idle``: nothing else (the robot drives to obj1 after a ``pick``);
- ``mods``: 8 clients keep a modification in flight all the time, each held ``--modify-ms`` in the
  Session's modify (a stand-in for a slow Spot translation, which runs in Spot's helper process: the
  worker waits and the GIL is free); the API's 4 workers and the modification lock are always busy;
- ``batch``: paused, another connection runs ``step`` n = 5000 and the run-stop is sent while it runs;
- ``subs``: 200 subscribers at 60 Hz (a separate process reading every telemetry message);
- ``slow``: every control step costs ``--step-ms`` of CPU (a spec whose step is slow).

Measured per load: ``<load>_median_ms``, ``<load>_p99_ms``, ``<load>_max_ms`` (send to reply, wall clock),
``<load>_sim_after_ack_max_s`` (simulated time the robot advanced after the acknowledgement: at most the
step in progress, during which the world already applies u = 0), and for ``batch`` the steps of the
5000 that ran (``batch_steps_max``).

Usage: ``python bench/runstop.py [--json] [--trials N] [--loads idle,mods,batch,subs,slow]
[--modify-ms MS] [--step-ms MS]``.
"""

from __future__ import annotations

import json
import os
import random
import subprocess
import sys
import time

from _common import _ROOT, emit, free_port, median, percentile  # _common also puts the repository on sys.path

LOADS = ("idle", "mods", "batch", "subs", "slow")
SCENARIO = os.path.join(_ROOT, "static", "scenarios", "lab.toml")


def _spin(ms: float) -> None:
    """Burn CPU in Python for ms (holds the GIL as pure-Python work does, released at switch intervals)."""
    end = time.perf_counter() + ms / 1e3
    while time.perf_counter() < end:
        pass


# ---------------------------------------------------------------------------------------------- console side


def serve(port: int, step_ms: float, modify_ms: float) -> None:
    """The console process: lab scenario, API on ``port``, control steps / modifications made slow."""
    import logging

    logging.basicConfig(level=logging.ERROR)  # not a warning line per run-stop
    from console.app import ConsoleApp
    from console.startup import make_session
    from core.runtime import Executor
    from sim2d.task.session import Session

    if step_ms > 0:
        real_step = Executor.step

        def slow_step(self, *a, **kw):
            _spin(step_ms)
            return real_step(self, *a, **kw)

        Executor.step = slow_step
    if modify_ms > 0:
        real_modify = Session.modify

        def slow_modify(self, *a, **kw):
            time.sleep(modify_ms / 1e3)  # waiting on the Spot helper process
            return real_modify(self, *a, **kw)

        Session.modify = slow_modify
    app = ConsoleApp(make_session(SCENARIO), port=free_port(), api_port=port, viser=False, paused=True)
    app.start()
    print("ready", flush=True)
    sys.stdin.read()  # until the bench closes our stdin
    app.stop()


def subscribers(url: str, n: int, rate_hz: float) -> None:
    """n API clients subscribed at rate_hz, reading every message (one asyncio process)."""
    import asyncio

    from websockets.asyncio.client import connect

    async def one(k: int, ready: asyncio.Event) -> None:
        try:
            async with connect(url, max_size=None, compression=None) as ws:
                await ws.send(json.dumps({"id": k, "op": "subscribe", "rate_hz": rate_hz}))
                ready.set()
                async for _ in ws:
                    pass
        finally:
            ready.set()

    async def main() -> None:
        # in batches: one address may have only so many upgrades in progress (console.guard's cap)
        tasks = []
        for lo in range(0, n, 16):
            batch = [asyncio.Event() for _ in range(lo, min(n, lo + 16))]
            tasks += [asyncio.ensure_future(one(lo + i, ev)) for i, ev in enumerate(batch)]
            await asyncio.wait_for(asyncio.gather(*(ev.wait() for ev in batch)), 120)
        await asyncio.sleep(1.0)
        print("ready", flush=True)
        await asyncio.gather(*tasks, return_exceptions=True)

    asyncio.run(main())


# ---------------------------------------------------------------------------------------------- client side


class Client:
    def __init__(self, url: str):
        from websockets.sync.client import connect

        self.ws = connect(url, max_size=None, compression=None)
        self._id = 0

    def send(self, op: str, **kw) -> int:
        self._id += 1
        self.ws.send(json.dumps({"id": self._id, "op": op, **kw}))
        return self._id

    def wait(self, rid: int, timeout: float = 120.0) -> dict:
        while True:
            m = json.loads(self.ws.recv(timeout=timeout))
            if "type" not in m and m.get("id") == rid:
                if not m["ok"]:
                    raise RuntimeError(f"request {rid}: {m['error']}")
                return m["result"]

    def call(self, op: str, timeout: float = 120.0, **kw) -> dict:
        return self.wait(self.send(op, **kw), timeout)

    def close(self) -> None:
        self.ws.close()


def _still(st: dict) -> bool:
    return (
        st["console"]["mode"] == "run-stopped"
        and st["base"]["v"] == 0
        and st["base"]["w"] == 0
        and not any(st["u"].values())
    )


def _wait_still(c: Client, timeout: float = 60.0) -> dict:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        st = c.call("state")
        if _still(st):
            return st
        time.sleep(0.01)
    raise RuntimeError("the robot was not shown still within 60 s of the run-stop")


def _stop_once(c: Client) -> tuple[float, float]:
    """Send run_stop; (acknowledgement ms, simulated seconds advanced after the acknowledgement)."""
    t0 = time.perf_counter()
    ack = c.call("run_stop", reason="bench")
    ms = (time.perf_counter() - t0) * 1e3
    st = _wait_still(c)
    return ms, max(0.0, st["t"] - ack["t"])


def _running(c: Client) -> None:
    c.call("resume")
    c.call("event", name="pick")


def _trials_running(c: Client, trials: int) -> tuple[list[float], list[float]]:
    acks, after = [], []
    _running(c)
    for _ in range(trials):
        time.sleep(random.uniform(0.05, 0.25))  # a random phase of the control period
        ms, sim = _stop_once(c)
        acks.append(ms)
        after.append(sim)
        _running(c)
    c.call("pause")
    return acks, after


def _trials_batch(c: Client, url: str, trials: int) -> tuple[list[float], list[float], list[int]]:
    other = Client(url)
    acks, after, done = [], [], []
    try:
        for _ in range(trials):
            c.call("reset")
            c.call("event", name="pick")
            rid = other.send("step", n=5000)
            t_start = c.call("state")["t"]
            while c.call("state")["t"] < t_start + 0.5:  # the batch is running (snapshots while it runs)
                time.sleep(0.005)
            ms, sim = _stop_once(c)
            res = other.wait(rid)
            acks.append(ms)
            after.append(sim)
            done.append(int(res["steps"]))
            c.call("resume")
            c.call("pause")
    finally:
        other.close()
    return acks, after, done


def _start(cmd: list[str]) -> subprocess.Popen:
    p = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, cwd=_ROOT)
    line = p.stdout.readline()
    if line.strip() != "ready":
        p.kill()
        raise RuntimeError(f"{cmd[2:]} did not start: {line!r}")
    return p


def _stop(p: subprocess.Popen) -> None:
    try:
        p.stdin.close()
        p.wait(20)
    except Exception:
        p.kill()
        p.wait()


def measure(load: str, trials: int, modify_ms: float, step_ms: float) -> dict:
    port = free_port()
    url = f"ws://127.0.0.1:{port}"
    me = [sys.executable, os.path.abspath(__file__)]
    slow = step_ms if load == "slow" else 0.0
    mod = modify_ms if load == "mods" else 0.0
    console = _start(me + ["--serve", str(port), "--step-ms", str(slow), "--modify-ms", str(mod)])
    extra: list = []
    row: dict = {"load": load}
    try:
        if load == "subs":
            extra.append(_start(me + ["--subscribers", url, "200", "60"]))
        c = Client(url)
        editors = []
        if load == "mods":
            editors = [Client(url) for _ in range(8)]
            for e in editors:  # each keeps one modification in flight (a reply is read, the next is sent)
                e.send("modify", spec="& F[0,90](d_dep2 < 1)", dry_run=True)
            time.sleep(0.5)
        if load == "batch":
            acks, after, done = _trials_batch(c, url, trials)
            row["steps_max"] = max(done)
        elif load == "mods":
            import threading

            stop = threading.Event()

            def keep(e: Client) -> None:
                while not stop.is_set():
                    try:
                        msg = json.loads(e.ws.recv(timeout=0.5))
                    except TimeoutError:
                        continue
                    except Exception:
                        return
                    if "type" not in msg and not stop.is_set():
                        e.send("modify", spec="& F[0,90](d_dep2 < 1)", dry_run=True)

            threads = [threading.Thread(target=keep, args=(e,), daemon=True) for e in editors]
            for t in threads:
                t.start()
            try:
                acks, after = _trials_running(c, trials)
            finally:
                stop.set()
                for t in threads:
                    t.join(5)
        else:
            acks, after = _trials_running(c, trials)
        c.close()
        for e in editors:
            e.close()
    finally:
        for p in extra:
            p.kill()
            p.wait()
        _stop(console)
    row.update(
        {
            "median_ms": median(acks),
            "p99_ms": percentile(acks, 99),
            "max_ms": max(acks),
            "sim_after_ack_max_s": max(after),
            "trials": len(acks),
        }
    )
    return row


def main(argv: list[str]) -> int:
    if argv[:1] == ["--serve"]:
        serve(int(argv[1]), float(_opt(argv, "--step-ms", 0)), float(_opt(argv, "--modify-ms", 0)))
        return 0
    if argv[:1] == ["--subscribers"]:
        subscribers(argv[1], int(argv[2]), float(argv[3]))
        return 0
    trials = int(_opt(argv, "--trials", 20))
    loads = str(_opt(argv, "--loads", ",".join(LOADS))).split(",")
    bad = [ld for ld in loads if ld not in LOADS]
    if bad:
        print(f"unknown load(s) {bad}; known: {', '.join(LOADS)}", file=sys.stderr)
        return 2
    modify_ms = float(_opt(argv, "--modify-ms", 2000))
    step_ms = float(_opt(argv, "--step-ms", 500))
    load0 = os.getloadavg()[0]
    rows = [measure(ld, trials, modify_ms, step_ms) for ld in loads]
    figures: dict = {"rows": rows} if "--json" not in argv else {}
    for r in rows:
        for k, v in r.items():
            if k not in ("load", "trials"):
                figures[f"{r['load']}_{k}"] = v
    figures["trials_per_load"] = trials
    figures["slow_step_ms"] = step_ms
    figures["slow_modify_ms"] = modify_ms
    figures["p99_target_ms"] = 100.0
    figures["load_avg_1min_start"] = load0  # other work on the machine: latency here is mostly scheduling
    figures["load_avg_1min_end"] = os.getloadavg()[0]
    figures["cpus"] = os.cpu_count()
    emit(figures, argv, title="RUN-STOP acknowledgement (send to reply, wall ms); bench/runstop.py")
    return 0


def _opt(argv: list[str], name: str, default):
    if name in argv:
        i = argv.index(name)
        if i + 1 < len(argv):
            return argv[i + 1]
    return default


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
