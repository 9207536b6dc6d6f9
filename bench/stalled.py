"""What a viser client that never reads costs the console, and when it is let go (issue 10 §2).

An in-process console on the lab scenario (URDF Stretch unless ``--no-urdf``, as ``make run`` draws it);
``--clients`` raw sockets complete the viser upgrade, send nothing (or, with ``--hello``, one camera
message, as the page does) and never read a byte. Sampled every 50 ms:

- ``queued_kib_max_per_client``: the most any one stalled client held in the console's send path (frames
  handed to websockets and not drained + the transport's write buffer), KiB;
- ``rss_per_stalled_client_mb``: (peak RSS − RSS before they connected) / clients, MB;
- ``seconds_to_drop_max``: from connecting until the console had closed every one of them (None: not
  within ``--seconds``; counted from the console's side, /proc/net/tcp);
- ``viser_clients_built``: how many of them viser built a client (and so a scene replay) for;
- ``clients_left``: stalled clients still connected at the end; ``rss_after_each_wave_mb``: RSS a few
  seconds after each wave was dropped (the console returns freed pages to the OS after a drop).

``--stall-s S`` sets the disconnect bound (default: the console's, console.guard.STALL_S); ``--stall-s 1e9``
shows what an unbounded console does. Usage: ``python bench/stalled.py [--json] [--clients N]
[--seconds S] [--stall-s S] [--hello] [--waves N] [--no-urdf]``.
"""

from __future__ import annotations

import argparse
import time

from _common import emit, free_port  # _common also puts the repository on sys.path

from console.app import DEFAULT_SCENARIO, ConsoleApp, make_session
from console.guard import STALL_S, TRIM_AFTER_S, viser_connections
from retask_static import resolve
from tests._viser_probe import stalled_socket


def _rss_mb() -> float:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return float("nan")


def _server_side_open(port: int) -> int:
    """ESTABLISHED TCP sockets whose local port is the page port (the console's ends), from /proc."""
    n = 0
    for name in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            lines = open(name).read().splitlines()[1:]
        except OSError:
            continue
        for ln in lines:
            f = ln.split()
            if f[3] == "01" and int(f[1].rsplit(":", 1)[1], 16) == port:
                n += 1
    return n


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--clients", type=int, default=10)
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--stall-s", type=float, default=STALL_S)
    ap.add_argument("--no-urdf", action="store_true")
    ap.add_argument("--hello", action="store_true", help="each client sends one camera message first")
    ap.add_argument("--waves", type=int, default=1, help="connect --clients, wait for the drop, repeat")
    args = ap.parse_args()

    session = make_session(resolve("scenario", DEFAULT_SCENARIO))
    app = ConsoleApp(session, port=free_port(), api_port=free_port(), urdf=not args.no_urdf, paused=False,
                     client_stall_s=args.stall_s)
    app.start()
    try:
        time.sleep(2.0)
        base = _rss_mb()
        known = set(viser_connections(app.server))
        conns: dict = {}
        peak_q, peak_rss, left, drop_s, after = 0, base, args.clients, None, []
        for _wave in range(args.waves):
            t0 = time.monotonic()
            socks = [stalled_socket(app.port, args.hello) for _ in range(args.clients)]
            while time.monotonic() - t0 < args.seconds:
                for cid, c in viser_connections(app.server).items():
                    if cid not in known:
                        conns.setdefault(cid, c)
                peak_q = max([peak_q] + [c.queued_bytes() for c in conns.values()])
                peak_rss = max(peak_rss, _rss_mb())
                left = _server_side_open(app.port) - len(known)
                if left <= 0:
                    drop_s = max(drop_s or 0.0, time.monotonic() - t0)
                    break
                time.sleep(0.05)
            for s in socks:
                s.close()
            time.sleep(TRIM_AFTER_S + 2.0)  # viser's teardown, then the console gives the pages back
            after.append(round(_rss_mb(), 1))
            if left > 0:
                drop_s = None
                break
        figures = {
            "clients": args.clients,
            "hello": args.hello,
            "stall_s": args.stall_s,
            "urdf": not args.no_urdf,
            "viser_clients_built": len(conns),
            "rss_base_mb": round(base, 1),
            "rss_peak_mb": round(peak_rss, 1),
            "rss_per_stalled_client_mb": round((peak_rss - base) / max(1, args.clients), 2),
            "queued_kib_max_per_client": round(peak_q / 1024, 1),
            "seconds_to_drop_max": round(drop_s, 1) if drop_s is not None else None,
            "clients_left": max(0, left),
            "rss_after_each_wave_mb": after,
        }
    finally:
        app.stop()
    emit(figures, title="viser clients that never read")


if __name__ == "__main__":
    main()
