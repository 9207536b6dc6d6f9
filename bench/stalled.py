"""What a viser client that never reads costs the console, and when it is let go (issue 10 §2).

An in-process console on the lab scenario (URDF Stretch unless ``--no-urdf``, as ``make run`` draws it);
``--clients`` raw sockets complete the viser upgrade and then never read a byte. Sampled every 50 ms:

- ``queued_kib_max_per_client``: the most any one stalled client held in the console's send path (frames
  handed to websockets and not drained + the transport's write buffer), KiB;
- ``rss_per_stalled_client_mb``: (peak RSS − RSS before they connected) / clients, MB;
- ``seconds_to_drop_max``: from connecting to being disconnected, the slowest client (None: never);
- ``clients_left``: stalled clients still connected at the end; ``rss_after_drop_mb``: RSS then (the
  allocator keeps freed pages for reuse, so this does not fall back to the base).

``--stall-s S`` sets the disconnect bound (default: the console's, console.guard.STALL_S); ``--stall-s 1e9``
shows what an unbounded console does. Usage: ``python bench/stalled.py [--json] [--clients N]
[--seconds S] [--stall-s S] [--no-urdf]``.
"""

from __future__ import annotations

import argparse
import base64
import os
import socket
import time

from _common import emit  # _common also puts the repository on sys.path

from console.guard import STALL_S, viser_connections


def _rss_mb() -> float:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return float("nan")


def _stalled(port: int, version: str) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    s.connect(("127.0.0.1", port))
    key = base64.b64encode(os.urandom(16)).decode()
    s.sendall((f"GET / HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
               f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n"
               f"Sec-WebSocket-Protocol: viser-v{version}\r\n\r\n").encode())
    return s


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--clients", type=int, default=10)
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--stall-s", type=float, default=STALL_S)
    ap.add_argument("--no-urdf", action="store_true")
    args = ap.parse_args()

    import viser

    from console.app import DEFAULT_SCENARIO, ConsoleApp, make_session

    def free() -> int:
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            return s.getsockname()[1]

    app = ConsoleApp(make_session(str(DEFAULT_SCENARIO)), port=free(), api_port=free(), urdf=not args.no_urdf,
                     paused=False, client_stall_s=args.stall_s)
    app.start()
    try:
        time.sleep(2.0)
        base = _rss_mb()
        known = set(viser_connections(app.server))
        t0 = time.monotonic()
        socks = [_stalled(app.port, viser.__version__) for _ in range(args.clients)]
        seen: dict[int, float] = {}
        gone: dict[int, float] = {}
        peak_q, peak_rss = 0, base
        conns: dict = {}
        while time.monotonic() - t0 < args.seconds:
            now = time.monotonic() - t0
            live = viser_connections(app.server)
            for cid, c in live.items():
                if cid not in known and cid not in seen:
                    seen[cid], conns[cid] = now, c
            for cid in seen:
                if cid not in live and cid not in gone:
                    gone[cid] = now
            peak_q = max([peak_q] + [c.queued_bytes() for cid, c in conns.items() if cid not in gone])
            peak_rss = max(peak_rss, _rss_mb())
            if len(seen) == args.clients and len(gone) == args.clients:
                break
            time.sleep(0.05)
        drops = [gone[c] - seen[c] for c in gone]
        figures = {
            "clients": args.clients,
            "stall_s": args.stall_s,
            "urdf": not args.no_urdf,
            "rss_base_mb": round(base, 1),
            "rss_peak_mb": round(peak_rss, 1),
            "rss_per_stalled_client_mb": round((peak_rss - base) / max(1, args.clients), 2),
            "queued_kib_max_per_client": round(peak_q / 1024, 1),
            "seconds_to_drop_max": round(max(drops), 1) if len(drops) == args.clients else None,
            "clients_left": args.clients - len(gone),
            "rss_after_drop_mb": round(_rss_mb(), 1),
        }
        for s in socks:
            s.close()
    finally:
        app.stop()
    emit(figures, title="viser clients that never read")


if __name__ == "__main__":
    main()
