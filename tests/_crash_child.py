"""Child process of tests/test_log_durability.py: a Session with an MCAP log, killed at random points.

It imports everything once and warms the translation cache (then stops the Spot helper, so nothing is
shared across a fork), prints ``ready``, and for each ``PATH SEED`` line on stdin forks one worker. The
worker runs a Session logging to PATH: a few control steps, one modification (a timing change of a
conjunct, full Ψ_new text), and only after ``Session.modify`` has returned it writes ``ack K`` to stdout
— the acknowledgement an operator would see. It runs until the test kills it with SIGKILL; this process
then prints ``exit STATUS``.
"""

from __future__ import annotations

import os
import random
import sys
from pathlib import Path

from core import automata
from sim2d.robot.scenario import load_scenario
from sim2d.task.mcap_log import McapLog
from sim2d.task.session import Session

ROOT = Path(__file__).resolve().parents[1]
LAB = ROOT / "static" / "scenarios" / "lab.toml"
COLLECT = (ROOT / "static" / "specs" / "collect.stl").read_text(encoding="utf-8")


def mod_text(k: int) -> str:
    """The k-th modification: Ψ_collect & Ψ_avoid with bound 100 + k (unique per k)."""
    return COLLECT + f"\n& G[0,{100 + k}](dist(cone1) > 0.3 & dist(cone2) > 0.3)"


def _say(line: str) -> None:
    os.write(1, (line + "\n").encode())  # one write per line: whole lines on the pipe


def _worker(sc, path: str, seed: int) -> None:
    rng = random.Random(seed)
    s = Session(sc, log=McapLog(path))
    k = 0
    while True:
        s.step(rng.randint(1, 8))
        k += 1
        s.modify(mod_text(k))
        _say(f"ack {k}")


def main() -> None:
    sc = load_scenario(LAB)
    warm = Session(sc)
    warm.modify(mod_text(0))
    warm.modify(mod_text(1))
    automata.stop_budget_worker()
    _say("ready")
    for line in sys.stdin:
        path, seed = line.split()
        pid = os.fork()
        if pid == 0:
            try:
                _worker(sc, path, int(seed))
            finally:
                os._exit(1)
        _say(f"pid {pid}")
        _, status = os.waitpid(pid, 0)
        _say(f"exit {status}")


if __name__ == "__main__":
    main()
