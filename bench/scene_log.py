"""Cost of the log's Foxglove scene (sim2d/task/foxglove_scene.py): the time of one /tf + /scene write and the
share of the log's bytes it takes, on demo 3 (cones moved, pick, Ψ_avoid: three rings most of the run).
Target: a scene write <= 1 ms median (it runs every other 50 ms step), the scene < 1 kB per message in the
compressed file."""

from __future__ import annotations

import os
import sys
import tempfile
import time

from _common import emit, median, percentile
from mcap.reader import make_reader

from sim2d.task import foxglove_scene
from sim2d.task.runner import run

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def main(argv: list[str]) -> None:
    until = 30.0 if "--quick" in argv else 85.0
    times: list[float] = []
    write = foxglove_scene.FoxgloveScene.write

    def timed(self, *a):
        t0 = time.perf_counter()
        wrote = write(self, *a)
        if wrote:
            times.append((time.perf_counter() - t0) * 1e3)
        return wrote

    foxglove_scene.FoxgloveScene.write = timed
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "run.mcap")
        run(os.path.join(ROOT, "static/scenarios/lab.toml"), script=os.path.join(ROOT, "static/scripts/demo3.toml"),
            until=until, log_path=path)
        size = os.path.getsize(path)
        raw: dict[str, int] = {}
        with open(path, "rb") as f:
            for _s, ch, m in make_reader(f).iter_messages():
                raw[ch.topic] = raw.get(ch.topic, 0) + len(m.data)
    foxglove_scene.FoxgloveScene.write = write
    scene_raw = raw.get("/scene", 0) + raw.get("/tf", 0)
    share = scene_raw / sum(raw.values())
    figures = {
        "sim_s": until,
        "scene_messages": len(times),
        "scene_write_median_ms": median(times),
        "scene_write_p99_ms": percentile(times, 99),
        "log_bytes": size,
        "scene_raw_share": round(share, 3),
        "scene_bytes_per_message_est": round(size * share / max(1, len(times))),
    }
    emit({"rows": [figures], **figures}, argv, title="Foxglove scene in the run log (demo 3, warm)")


if __name__ == "__main__":
    main(sys.argv[1:])
