"""Prep time of the paper's Psi_collect: parse + abstract + translate, each run in a fresh process with a cold
cache (imports excluded, as the paper's prep time excludes starting Python). Target: median <= 20 ms.
The authors' toolbox measured 17.6 s on this machine kind; the paper reports 3.74 s."""

from __future__ import annotations

import json
import os
import subprocess
import sys

from _common import emit, median, percentile

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CHILD = r"""
import json, sys, time
sys.path.insert(0, sys.argv[1])
from core.check import check_text
import core.automata, core.parse, core.predicates, core.prep, core.printer  # imports are not prep
from sim2d.robot.scenario import load_scenario
voc = load_scenario(sys.argv[1] + "/static/scenarios/lab.toml").vocabulary
text = open(sys.argv[1] + "/static/specs/collect.stl").read()
t0 = time.perf_counter()
out = check_text(text, voc)
ms = (time.perf_counter() - t0) * 1e3
print(json.dumps({"ms": ms, "components": len(out["automata"]),
                  "states": [a["states"] for a in out["automata"]]}))
"""


def main(argv: list[str]) -> None:
    runs = 7 if "--quick" not in argv else 3
    times, info = [], None
    for _ in range(runs):
        out = subprocess.run([sys.executable, "-c", CHILD, ROOT], capture_output=True, text=True, check=True)
        info = json.loads(out.stdout.strip().splitlines()[-1])
        times.append(info["ms"])
    emit({"rows": [{"spec": "collect", "components": info["components"], "states": str(info["states"]),
                    "prep_median_ms": median(times), "prep_max_ms": max(times)}],
          "prep_median_ms": median(times), "prep_p90_ms": percentile(times, 90), "runs": runs}, argv,
         title="prep (fresh process, cold cache): parse + abstract + translate Psi_collect")


if __name__ == "__main__":
    main(sys.argv[1:])
