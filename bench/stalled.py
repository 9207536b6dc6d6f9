"""What a viser client that never reads costs the console, and when it is let go (issue 10 §2).

An in-process console on the lab scenario (URDF Stretch unless ``--no-urdf``, as ``make run`` draws it);
``--clients`` raw sockets complete the viser upgrade, send nothing (or, with ``--hello``, one camera
message, as the page does) and never read a byte. Sampled every 50 ms:

- ``queued_kib_max_per_client``: the most any one stalled client held in the console's send path (frames
  handed to websockets and not drained + the transport's write buffer), KiB;
- ``send_path_kib_per_stalled_client``: (peak − base) of what tracemalloc sees allocated on the outgoing
  path (viser's serialized window copies, websockets, the transport buffer: console.guard.SEND_PATH_FILES)
  / clients, KiB; ``send_path_kib_after_drop``: the same, total, once the wave was dropped (0: all freed);
- ``rss_per_stalled_client_mb``: (peak RSS − RSS before they connected) / clients, MB;
- ``seconds_to_drop_max``: from connecting until the console had closed every one of them (None: not
  within ``--seconds``; counted from the console's side, /proc/net/tcp);
- ``viser_clients_built``: how many of them viser built a client (and so a scene replay) for;
- ``clients_left``: stalled clients still connected at the end; ``rss_after_each_wave_mb``: RSS a few
  seconds after each wave was dropped (the console returns freed pages to the OS after a drop).

``--stall-s S`` sets the disconnect bound (default: the console's, console.guard.STALL_S); ``--stall-s 1e9``
shows what an unbounded console does. The light URDF scene (1.3 MB) fits in a stalled socket's kernel
buffers, so such a client holds next to nothing and is let go by websockets' keepalive (~40 s);
``--bulk-mb M`` adds M MB of point clouds (40 messages) to the scene first, more than those buffers take,
so the clients stall inside the console. Usage: ``python bench/stalled.py [--json] [--clients N]
[--seconds S] [--stall-s S] [--hello] [--waves N] [--no-urdf] [--bulk-mb M]``.
"""

from __future__ import annotations

import argparse
import time
import tracemalloc

from _common import emit, free_port  # _common also puts the repository on sys.path

from console.app import ConsoleApp
from console.guard import STALL_S, TRIM_AFTER_S, traced_send_path_bytes, viser_connections
from console.startup import DEFAULT_SCENARIO, make_session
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


def _bulk(server, mb: float) -> None:
    """``mb`` MB more for every client: 40 point clouds (float32 points, one colour)."""
    if mb <= 0:
        return
    import numpy as np

    rng = np.random.default_rng(0)
    n = max(1, int(mb * 1e6 / 40 / 12))
    for i in range(40):
        server.scene.add_point_cloud(f"/bulk/{i}", points=rng.random((n, 3), dtype=np.float32),
                                     colors=(200, 0, 0), point_size=0.01)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--clients", type=int, default=10)
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--bulk-mb", type=float, default=0.0, help="extra scene bytes the clients are sent")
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
        _bulk(app.server, args.bulk_mb)
        time.sleep(2.0)
        tracemalloc.start()
        base, base_sent = _rss_mb(), traced_send_path_bytes()
        known = set(viser_connections(app.server))
        conns: dict = {}
        built = 0
        peak_q, peak_rss, peak_sent, left, drop_s, after, sent_after = 0, base, base_sent, args.clients, None, [], 0
        for _wave in range(args.waves):
            t0 = next_trace = time.monotonic()
            socks = [stalled_socket(app.port, args.hello) for _ in range(args.clients)]
            while time.monotonic() - t0 < args.seconds:
                for cid, c in viser_connections(app.server).items():
                    if cid not in known:
                        conns.setdefault(cid, c)
                peak_q = max([peak_q] + [c.queued_bytes() for c in conns.values()])
                peak_rss = max(peak_rss, _rss_mb())
                if time.monotonic() >= next_trace:  # a snapshot costs ~0.1 s: twice a second
                    peak_sent, next_trace = max(peak_sent, traced_send_path_bytes()), time.monotonic() + 0.5
                left = _server_side_open(app.port) - len(known)
                if left <= 0:
                    drop_s = max(drop_s or 0.0, time.monotonic() - t0)
                    break
                time.sleep(0.05)
            for s in socks:
                s.close()
            built += len(conns)
            conns.clear()  # this script's references must not keep the connections alive
            time.sleep(TRIM_AFTER_S + 2.0)  # viser's teardown, then the console gives the pages back
            after.append(round(_rss_mb(), 1))
            sent_after = traced_send_path_bytes() - base_sent
            if left > 0:
                drop_s = None
                break
        tracemalloc.stop()
        figures = {
            "clients": args.clients,
            "hello": args.hello,
            "stall_s": args.stall_s,
            "urdf": not args.no_urdf,
            "viser_clients_built": built,
            "rss_base_mb": round(base, 1),
            "rss_peak_mb": round(peak_rss, 1),
            "rss_per_stalled_client_mb": round((peak_rss - base) / max(1, args.clients), 2),
            "bulk_mb": args.bulk_mb,
            "queued_kib_max_per_client": round(peak_q / 1024, 1),
            "send_path_kib_per_stalled_client": round((peak_sent - base_sent) / 1024 / max(1, args.clients), 1),
            "send_path_kib_after_drop": round(max(0, sent_after) / 1024, 1),
            "seconds_to_drop_max": round(drop_s, 1) if drop_s is not None else None,
            "clients_left": max(0, left),
            "rss_after_each_wave_mb": after,
        }
    finally:
        app.stop()
    emit(figures, title="viser clients that never read")


if __name__ == "__main__":
    main()
