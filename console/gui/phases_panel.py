"""The Phases folder: the task as lanes of phases (console.phases), the Highlight dropdown, and the phase
changes it marks on the timeline."""

from __future__ import annotations

import logging
from dataclasses import replace
from typing import Any

from console.gui.links import SceneLinks
from console.gui.text import _p, obligation_tag
from console.phases import Lane, Node, build_lanes, lanes_html, node_state
from core.parse import parse

log = logging.getLogger("retask.console.gui")

DECIDED = ("met", "LATE", "VIOLATED")


class PhasesPanel:
    def __init__(self, host: Any, links: SceneLinks):
        self.host = host
        self.links = links
        g = host.gui
        with g.add_folder("Phases"):
            self.phases_html = g.add_html("")
            self.highlight = g.add_dropdown(
                "Highlight", ("none",), initial_value="none",
                hint="show this obligation's ring and entity in the scene (or click its row, or click it there)",
            )
        self.highlight.on_update(self._on_highlight)
        self._phase_spec: tuple[str, Any] | None = None
        self._followed: int | None = None
        self._switched_at: float | None = None
        self._opts: tuple[str, ...] = ("none",)
        self._names: dict[str, str] = {}
        self._label_of: dict[str, str] = {}  # proposition name -> its Highlight option
        self._seen: dict[tuple, str] = {}
        self._decided: dict[str, str] = {}
        """Proposition name -> its text when its outcome was decided (met, late, violated): a later predicate
        or bound change (modifyProp, in place, same name) does not rewrite what was met or missed."""
        self._names_at: dict[tuple[int, int], tuple[str, ...]] = {}  # (lane, node) -> its propositions
        links.on_select = self._show_selected

    def _show_selected(self, name: str | None) -> None:
        label = self._label_of.get(name, "none") if name else "none"
        if label in self._opts and self.highlight.value != label:
            self.highlight.value = label

    async def _on_highlight(self, ev: Any) -> None:
        """The highlight is shared (every viewer's scene shows it), so choosing it takes the same right as the
        buttons; a locked browser's choice is put back."""
        name = self._names.get(self.highlight.value)
        sel = self.links.selected
        if ev.client is not None and not self.host.allowed(ev):
            self.highlight.value = self._label_of.get(sel, "none") if sel else "none"
            return
        if ev.client is not None or name != sel:  # not the echo of our own select()
            self.links.select(name)

    def _parsed(self, spec: str) -> Any:
        """The running spec's AST (parsed once per spec text; None if it does not parse here)."""
        if self._phase_spec is None or self._phase_spec[0] != spec:
            try:
                tree = parse(spec, self.host.app.session.scenario.vocabulary).formula
            except Exception:  # the phase view is a reading aid: a failure leaves it empty, never the panel
                log.exception("phase view: cannot parse the running spec")
                tree = None
            self._phase_spec = (spec, tree)
        return self._phase_spec[1]

    def update(self, snap: dict) -> None:
        tree = self._parsed(str(snap.get("spec") or ""))
        if tree is None:
            self.phases_html.content = _p("–")
            return
        props = [p for p in snap.get("props") or [] if isinstance(p, dict)]
        t = float(snap.get("t") or 0.0)
        lanes = self._as_decided(build_lanes(tree, props, t, obligation_tag), props, t)
        if self.host.app.replay is None:  # Why: a replay's seeks back and forth marked each phase change again
            self._marks(lanes, t, props)
        scores = {i: v for i, v in enumerate(snap.get("run_scores") or []) if isinstance(v, (int, float))}
        followed = snap.get("followed")
        if len(scores) > 1 and followed != self._followed and self._followed is not None:
            self.host.app.timeline.add(t, "phase", f"now following alternative {followed + 1}")
            self._switched_at = t
        if len(scores) < 2 or t == 0.0:
            self._switched_at = None
        self._followed = followed
        self.phases_html.content = lanes_html(lanes, followed, scores, self.links.shown, self._switched_at)
        opts = {"none": None}
        label_of: dict[str, str] = {}
        for lane in lanes:
            for n in lane.nodes:
                if n.names:
                    opts.setdefault(n.text[:60], n.names[-1])
                    for m in n.names:
                        label_of.setdefault(m, n.text[:60])
        self._label_of = label_of
        if tuple(opts) != self._opts:
            self._names = {k: v for k, v in opts.items() if v is not None}
            self._opts = tuple(opts)
            self.highlight.options = self._opts

    def _as_decided(self, lanes: list[Lane], props: list[dict], t: float) -> list[Lane]:
        """Each decided node with the text it was decided under (issue 21 §2: after d_obj → d_obj2 Phases read
        "met F[0,30](d_obj2 < 1)" though the robot never went to obj2)."""
        if t == 0.0:
            self._decided.clear()
        for p in props:
            name = str(p.get("name"))
            if p.get("met_at") is not None or p.get("violated"):
                self._decided.setdefault(name, str(p.get("text")))
            else:
                self._decided.pop(name, None)  # armed again (a trigger rose): a new outcome to come
        if t == 0.0:
            self._names_at.clear()
        by_name = {str(p.get("name")): p for p in props}
        out = []
        for i, lane in enumerate(lanes):
            nodes = []
            for j, n in enumerate(lane.nodes):
                before = self._names_at.get((i, j), ())
                if not n.names and before and all(m in by_name for m in before):
                    # the spec's text moved on (a predicate or bound change) but the core kept this obligation
                    # as it was decided (or as it runs): the node is that proposition, under its own text
                    ps = [by_name[m] for m in before]
                    state, dl, detail = node_state(ps, t, obligation_tag)
                    main = next((p for p in ps if p.get("kind") == "U-reach"), ps[0])
                    n = Node(str(main.get("text")), before, state, dl, detail)
                    n = replace(n, detail=f"{detail} · the spec now reads {lane.nodes[j].text}")
                was = self._decided.get(n.names[-1]) if n.names else None
                if was is not None and was != n.text and n.state in DECIDED:
                    n = replace(n, text=was, detail=f"{n.detail} · since changed to {n.text}")
                self._names_at[(i, j)] = n.names
                nodes.append(n)
            out.append(replace(lane, nodes=tuple(nodes)))
        return out

    def _marks(self, lanes: list, t: float, props: list[dict]) -> None:
        """Phase changes on the timeline: an obligation armed, met, at risk, late or violated. Armed and met
        are marked when they happened (the propositions' armed_at / met_at), not when this update saw them."""
        if t == 0.0:
            self._seen.clear()
        by_name = {p.get("name"): p for p in props}
        for i, lane in enumerate(lanes):
            for n in lane.nodes:
                key = (i, n.names[-1]) if n.names else (i, n.text)  # a proposition keeps its name
                coarse = "armed" if n.state in ("ok", "tight") else n.state
                if self._seen.get(key, "waiting") != coarse and coarse != "waiting":
                    p = by_name.get(n.names[-1]) if n.names else None
                    at = (p or {}).get({"armed": "armed_at", "met": "met_at"}.get(coarse, ""))
                    at = at if isinstance(at, (int, float)) and at <= t else t
                    self.host.app.timeline.add(at, "phase", f"{n.text}: {coarse}")
                self._seen[key] = coarse
