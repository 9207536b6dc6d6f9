"""The Warnings folder (each warning with its one-click fix) and the Obligations folder (legend and table)."""

from __future__ import annotations

import html
import re
from typing import Any

from console.gui.links import SceneLinks
from console.gui.text import LEGEND_HTML, T_FMT, _num, _p, _tag, facts, obligation_tag
from console.loop import time_slack


class WarningsPanel:
    def __init__(self, host: Any):
        self.host = host
        self.folder = host.gui.add_folder("Warnings")
        with self.folder:
            self.warn_md = host.gui.add_html(_p("No warnings."))
        self._key: Any = None
        self.buttons: list[Any] = []
        self._seen: set[tuple] = set()

    def update(self, snap: dict) -> None:
        warnings = facts(snap)[2]
        for w in warnings:
            key = (w.get("kind"), w.get("prop"), w.get("t"))
            if key not in self._seen and isinstance(w.get("t"), (int, float)):
                self._seen.add(key)
                self.host.app.timeline.add(w["t"], "warning", f"{w.get('kind')}: {w.get('text')}")
        if not warnings:
            self.warn_md.content = _p("No warnings.")
        else:
            level = {"violation": "red", "solver": "red", "deadline": "orange", "qp-slack": "orange",
                     "grasp-empty": "orange"}
            items = [
                f"<div style='margin:3px 0'>{_tag(str(w.get('kind')), level.get(w.get('kind'), 'yellow'))} "
                f"{html.escape(str(w.get('text')))} <span style='color:#777'>"
                f"(since t = {_num(w.get('t'), self.host.t_fmt)} s)</span></div>"
                for w in warnings
            ]
            self.warn_md.content = "<div style='font-size:0.85em'>" + "".join(items) + "</div>"
        key = tuple((w.get("kind"), w.get("prop"), w.get("suggestion")) for w in warnings if w.get("suggestion"))
        if key == self._key:
            return
        for b in self.buttons:
            b.remove()
        self.buttons = []
        with self.folder:
            for i, (kind, _prop, sugg) in enumerate(key):
                w = next(w for w in warnings if w.get("suggestion") == sugg)
                m = re.search(r"suggest (\[[^\]]*\])", str(w.get("text")))
                what = f"window {m.group(1)}" if m else f"#{i + 1}"
                b = self.host.gui.add_button(
                    f"Fix {kind}: {what}", color="orange", hint="applies the suggested modification"
                )
                b.on_click(self.host.queued(f"Fix {kind}", lambda ev, s=sugg: self.host.apply_text(ev, s, "Fix")))
                self.buttons.append(b)
        self._key = key


class ObligationsPanel:
    def __init__(self, host: Any, links: SceneLinks):
        self.host = host
        self.links = links
        with host.gui.add_folder("Obligations"):
            self.legend = host.gui.add_html(LEGEND_HTML)
            self.props_md = host.gui.add_html("")

    def update(self, snap: dict) -> None:
        active = facts(snap)[3]
        t = snap.get("t") or 0.0
        if not active:
            self.props_md.content = _p("No active obligations.")
        else:
            rows = []
            for p in active:
                sl = time_slack(p)
                rob = p.get("robustness")
                kind = p.get("kind")
                met = p.get("met_at")
                tag = _tag(*obligation_tag(p, t))
                if p.get("violated"):
                    spare = "–"
                elif met is not None:
                    spare = f"met at t = {_num(met, T_FMT)} s"
                elif sl is not None:
                    spare = f"{sl:.1f} s to spare" if sl >= 0 else f"{-sl:.1f} s short (predicted)"
                else:
                    spare = "–"
                dl = p.get("deadline")
                if met is None and isinstance(dl, (int, float)):
                    dl_s = f"t = {_num(dl)} s<br><span style='color:#777'>in {_num(dl - t)} s</span>"
                else:
                    dl_s = "–" if met is not None or not isinstance(dl, (int, float)) else f"t = {_num(dl)} s"
                name = str(p.get("name"))
                sel = name == self.links.shown
                mark = " style='background:#f6e3f6;outline:2px solid #c828c8'" if sel else ""
                rows.append(
                    f"<tr data-retask-ob='{html.escape(name)}' data-selected='{str(sel).lower()}'{mark}>"
                    f"<td>{tag}</td><td><code>{html.escape(str(p.get('text')))}</code> "
                    f"<span style='color:#777'>({html.escape(str(kind))})</span></td><td>{dl_s}</td>"
                    f"<td>{spare}</td><td>{_num(rob, '{:.2f}')}</td></tr>"
                )
            self.props_md.content = (
                f"<table data-testid='retask-obligations' data-select-seq='{self.links.select_seq}' "
                "title='hover or click a row: its ring and entity in the scene' "
                "style='font-size:0.8em;border-collapse:collapse;"
                "width:100%'><tr style='text-align:left'><th></th><th>obligation</th><th>deadline</th>"
                "<th>time</th><th>h(x)</th></tr>" + "".join(rows) + "</table>"
            )
