"""What durability costs: a Session stepping with an MCAP log (the per-step /state, /control and
/obligations records, chunked) and the modifications it acknowledges only once they are fsynced.

Rows: the control step with and without a log, and ``Session.modify`` (a timing change, full Ψ_new) with
and without a log, the difference being the ended chunk, its write and the fsync. Run in the working
directory's file system (``--dir`` to choose one): fsync cost is the disk's. ``--quick``: fewer samples.
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

from _common import emit, median, percentile, timed

from sim2d.robot.scenario import load_scenario
from sim2d.task.mcap_log import McapLog
from sim2d.task.session import Session

COLLECT = Path("static/specs/collect.stl").read_text(encoding="utf-8")


def _mod(k: int) -> str:
    return COLLECT + f"\n& G[0,{100 + k}](dist(cone1) > 0.3 & dist(cone2) > 0.3)"


def measure(log_dir: str | None, n_steps: int, n_mods: int) -> dict:
    sc = load_scenario("static/scenarios/lab.toml")
    log = McapLog(Path(log_dir) / "bench.mcap") if log_dir is not None else None
    s = Session(sc, log=log)
    s.modify(_mod(0))  # warm: translation cached, helper started
    s.modify(_mod(1))
    step = timed(s.step, n_steps)
    k = [1]

    def one_mod() -> None:
        k[0] += 1
        s.modify(_mod(k[0]))
        s.step()  # a record in the chunk, so each sync has a chunk to end

    mods = timed(one_mod, n_mods)
    if log is not None:
        log.close()
    return {"step": step, "modify": mods}


def main(argv: list[str]) -> None:
    quick = "--quick" in argv
    base = argv[argv.index("--dir") + 1] if "--dir" in argv else "."
    n_steps, n_mods = (400, 40) if quick else (2000, 200)
    with tempfile.TemporaryDirectory(dir=base) as d:
        logged = measure(d, n_steps, n_mods)
    bare = measure(None, n_steps, n_mods)
    rows = []
    for name, r in (("no log", bare), ("mcap log", logged)):
        rows.append({"session": name, "step_median_ms": median(r["step"]), "step_p99_ms": percentile(r["step"], 99),
                     "modify_median_ms": median(r["modify"]), "modify_p99_ms": percentile(r["modify"], 99)})
    figures = {
        "step_median_ms_no_log": rows[0]["step_median_ms"],
        "step_median_ms_log": rows[1]["step_median_ms"],
        "modify_median_ms_no_log": rows[0]["modify_median_ms"],
        "modify_median_ms_durable": rows[1]["modify_median_ms"],
        "modify_p99_ms_durable": rows[1]["modify_p99_ms"],
        "steps": n_steps,
        "modifications": n_mods,
    }
    title = f"durable log (fsync on {Path(base).resolve()}; modify includes one step)"
    emit({"rows": rows, **figures}, argv, title=title)


if __name__ == "__main__":
    main(sys.argv[1:])
