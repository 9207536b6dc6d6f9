"""The task as phases (issue 14 §1): each trigger with its obligations, as the operator reads the spec.

Why: the obligations table lists propositions flat, in the order the core made them; an operator thinks
"pick → align → reach/grasp → carry → deposit". The running spec's AST gives that structure — one lane per
top-level conjunct, a trigger's condition at its head, its F/G/U obligations in spec order — and each node
takes its state from the telemetry's propositions, matched by their printed text (``Proposition.text`` is
``format_formula`` of the node, so the two agree). In a disjunction the alternative followed is marked,
with its robustness.
"""

from __future__ import annotations

import html
import math
from dataclasses import dataclass
from typing import Any

from core import ast as A
from core.printer import format_formula

STATE_COLOURS = {
    "waiting": "#616161",
    "armed": "#1565c0",
    "ok": "#2e7d32",
    "tight": "#f9a825",
    "met": "#2e7d32",
    "holds": "#2e7d32",
    "AT RISK": "#ef6c00",
    "LATE": "#c62828",
    "VIOLATED": "#c62828",
    "not holding": "#c62828",
}


@dataclass(frozen=True)
class Node:
    """One obligation of a lane: its text, the proposition names it stands for, its state and deadline."""

    text: str
    names: tuple[str, ...]
    state: str
    deadline: float | None
    detail: str


@dataclass(frozen=True)
class Lane:
    """A top-level conjunct: "when <cond>" (None: from the start) and its obligations; ``alt`` numbers the
    alternative of a top-level disjunction it belongs to (None: no disjunction)."""

    when: str | None
    armed: bool
    nodes: tuple[Node, ...]
    alt: int | None = None


def _obligations(spec: Any) -> list[Any]:
    """The F/G/U nodes of a spec in reading order (a trigger's body included, nested triggers flattened):
    ``core.ast.skeleton``'s pre-order walk, not a second copy of it."""
    return [n for n in A.skeleton(spec) if isinstance(n, (A.Eventually, A.Always, A.Until))]


def _conjuncts(spec: Any) -> list[Any]:
    return list(spec.args) if isinstance(spec, A.SpecAnd) else [spec]


def node_state(props: list[dict], t: float, tag: Any) -> tuple[str, float | None, str]:
    """The state of one obligation from its propositions (an Until has a hold and a reach part)."""
    if not props:
        return "waiting", None, "not armed"
    main = next((p for p in props if p.get("kind") == "U-reach"), props[0])
    if main.get("armed_at") is None:
        return "waiting", None, "not armed yet"
    label, _colour = tag(main, t)
    if any(p.get("violated") for p in props) and label not in ("LATE", "VIOLATED"):
        label = "VIOLATED"
    dl = main.get("deadline")
    sl = main.get("slack")
    if label == "met":
        detail = f"met at t = {main.get('met_at'):.2f} s"
    elif isinstance(sl, (int, float)) and main.get("met_at") is None and label not in ("LATE", "VIOLATED"):
        detail = f"{sl:.1f} s to spare" if sl >= 0 else f"predicted {-sl:.1f} s late"
    else:
        detail = f"h = {main.get('robustness'):.2f}" if isinstance(main.get("robustness"), (int, float)) else ""
    later = [q[1] for q in main.get("queued") or () if isinstance(q, (list, tuple)) and len(q) == 2
             and isinstance(q[1], (int, float))]
    if later:  # a trigger that fired again: the deadline shown (the earliest open one) binds, these follow
        due = ", ".join(f"{d:.2f}" for d in later)
        detail = (detail + " · " if detail else "") + f"then {len(later)} more armed (due t = {due} s)"
    return label, dl if isinstance(dl, (int, float)) and math.isfinite(dl) else None, detail


def build_lanes(spec: Any, props: list[dict], t: float, tag: Any) -> list[Lane]:
    """Lanes of the running spec (an ``A.Spec``'s formula) with each node's state from ``props``."""
    by_text: dict[str, list[dict]] = {}
    for p in props:
        by_text.setdefault(str(p.get("text")), []).append(p)
    alts = list(spec.args) if isinstance(spec, A.SpecOr) else [spec]
    lanes: list[Lane] = []
    for ai, alt in enumerate(alts):
        for conj in _conjuncts(alt):
            nodes = []
            for ob in _obligations(conj):
                text = format_formula(ob)
                ps = by_text.get(text, [])
                state, dl, detail = node_state(ps, t, tag)
                nodes.append(Node(text, tuple(str(p.get("name")) for p in ps), state, dl, detail))
            when = format_formula(conj.cond) if isinstance(conj, A.Trigger) else None
            armed = any(n.state != "waiting" for n in nodes)
            lanes.append(Lane(when, armed, tuple(nodes), ai if len(alts) > 1 else None))
    return lanes


def lanes_html(lanes: list[Lane], followed: int | None = None, robustness: dict | None = None,
               highlight: str | None = None, switched_at: float | None = None) -> str:
    """The phase view as HTML: one row per lane, its obligations as small boxes in spec order; a disjunction's
    followed alternative says since when (``switched_at``: the last switch, None: followed from the start)."""
    rows = []
    last_alt = None
    for i, lane in enumerate(lanes):
        if lane.alt is not None and lane.alt != last_alt:
            mark = "not followed"
            if lane.alt == followed:
                mark = "followed" + (f" since t = {switched_at:.2f} s (switched)" if switched_at is not None
                                     else " (no switch so far)")
            rob = (robustness or {}).get(lane.alt)
            rob_s = f", robustness {rob:.2f}" if isinstance(rob, (int, float)) else ""
            rows.append(
                f"<div data-testid='retask-alt' data-followed='{str(lane.alt == followed).lower()}' "
                f"style='font-weight:bold;margin:4px 0 2px'>alternative {lane.alt + 1}: {mark}{rob_s}</div>"
            )
            last_alt = lane.alt
        head = "from the start" if lane.when is None else f"when {html.escape(lane.when)}"
        head_colour = "#1565c0" if lane.armed else "#777"
        boxes = []
        for n in lane.nodes:
            colour = STATE_COLOURS.get(n.state, "#616161")
            dl = f" · due t = {n.deadline:.2f} s" if n.deadline is not None and n.state != "met" else ""
            hl = highlight is not None and highlight in n.names
            border = "3px solid #c828c8" if hl else f"1px solid {colour}"
            ob = f"data-retask-ob='{html.escape(n.names[-1])}' " if n.names else ""  # linked to its ring
            boxes.append(
                f"<span data-testid='retask-phase-node' {ob}data-state='{html.escape(n.state)}' "
                f"data-names='{html.escape(' '.join(n.names))}' style='display:inline-block;margin:2px;"
                f"padding:1px 4px;border:{border};border-radius:4px;font-size:0.95em'>"
                f"<span style='color:{colour};font-weight:bold'>{html.escape(n.state)}</span> "
                f"<code>{html.escape(n.text)}</code><span style='color:#555'>{dl}"
                f"{(' · ' + html.escape(n.detail)) if n.detail else ''}</span></span>"
            )
        arrow = " <span style='color:#999'>→</span> ".join(boxes) or "<i>no obligation</i>"
        rows.append(
            f"<div data-testid='retask-lane' data-armed='{str(lane.armed).lower()}' style='margin:3px 0;"
            f"padding:2px 4px;border-left:4px solid {head_colour}'><div style='color:{head_colour}'>"
            f"<b>{i + 1}.</b> {head}</div>{arrow}</div>"
        )
    return "<div data-testid='retask-phases' style='font-size:0.78em'>" + "".join(rows) + "</div>"
