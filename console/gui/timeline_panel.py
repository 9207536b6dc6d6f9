"""The Timeline folder (the time-slack plot with the timeline's marks, the marks' list, and each browser's
``ModPicker``: what a modification changed, and revert it), and the Automata / History folders."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from viser import uplot

from console.gui.text import T_FMT, _md_code, _md_inline, _nan, _num, facts, mods_lines
from console.timeline import (
    MARK_KINDS,
    MARK_SCALE,
    lane_axis,
    mark_scale,
    mark_series,
    spec_before,
    spec_diff,
    timeline_html,
    with_marks,
)
from core.errors import RetaskError
from core.parse import parse
from core.printer import format_spec

MAX_PLOT_SERIES = 4
UNUSED = " "
"""The label of a slack series with no obligation (blank: page.js hides blank legend entries)."""
PLOT_TITLE = ("Time slack of active obligations [s] (below 0: at risk) since the run's start; the timeline's "
              "marks on top, each lane named on the right")
PLOT_X_STEP_S = 5.0
"""The timeline plot's x axis ends on whole multiples of this many seconds (see plot_x_range)."""


def _plot_series(names: tuple[str, ...]) -> tuple:
    """The timeline plot's series: t, then always MAX_PLOT_SERIES slack lines (an unused one has no label: the
    page script hides its legend entry, which read "–"), then one point series per timeline mark kind
    (console.timeline.mark_series)."""
    palette = ["#1f77b4", "#d62728", "#2ca02c", "#9467bd"]
    series = [uplot.Series(label="t [s]")]
    for i in range(MAX_PLOT_SERIES):
        label = names[i][:40] if i < len(names) else ("no active obligation" if i == 0 else UNUSED)
        series.append(uplot.Series(label=label, stroke=palette[i % len(palette)], width=2))
    return (*series, *mark_series())


def _plot_scales(lo: float, hi: float, x0: float = 0.0, x1: float = PLOT_X_STEP_S) -> dict:
    """The plot's scales: x over [x0, x1] s set here (why: viser's zoom-keeping rescale of an auto x axis
    fell behind the data, leaving t = 0..6 s drawn on a 0..100 axis), y over [lo, hi] s, the marks' lanes."""
    return {"x": uplot.Scale(time=False, auto=False, range=(x0, x1)), "y": uplot.Scale(auto=False, range=(lo, hi)),
            MARK_SCALE: mark_scale()}


def plot_x_range(t0: float, t1: float) -> tuple[float, float]:
    """The x axis for data over [t0, t1]: whole PLOT_X_STEP_S steps around it (the plot is rebuilt when
    this changes, so it changes every few seconds, not at every update)."""
    q = PLOT_X_STEP_S
    x0 = q * math.floor(t0 / q)
    return x0, max(x0 + q, q * math.ceil(t1 / q))


def _at_times(rows: list, t: np.ndarray) -> np.ndarray:
    """A series' (t, slack, …) rows at the plot's times t: its slack where it has a row at that time (to
    1e-6 s), NaN elsewhere. Vectorised (why: a dict of Python rounds of numpy floats took ~10 ms a GUI
    update)."""
    rt = np.round(np.fromiter((r[0] for r in rows), float, len(rows)), 6)
    rv = np.fromiter((_nan(r[1]) for r in rows), float, len(rows))
    order = np.argsort(rt, kind="stable")
    rt, rv = rt[order], rv[order]
    want = np.round(t, 6)
    i = np.clip(np.searchsorted(rt, want, side="right") - 1, 0, len(rt) - 1)  # the last row at that time
    return np.where(rt[i] == want, rv[i], np.nan)


class TimelinePanel:
    def __init__(self, host: Any):
        self.host = host
        self.app = host.app
        self.folder = host.gui.add_folder("Timeline")
        with self.folder:
            self.plot = self._make_plot(())
            self.timeline_html = host.gui.add_html("")
        self._plot_names: tuple[str, ...] = ()
        self._plot_range: tuple[float, ...] | None = None
        self._shown = ""
        self.mod_opts: tuple[str, ...] = ("none",)
        self.pickers: dict[int, ModPicker] = {}

    def add_client(self, client: Any) -> None:
        with self.folder:
            self.pickers[client.client_id] = ModPicker(self, client, self.mod_opts)

    def drop_client(self, client: Any) -> None:
        self.pickers.pop(client.client_id, None)

    def disable_all(self) -> None:
        for p in self.pickers.values():
            for b in p.buttons:
                b.disabled = True

    def _make_plot(self, names: tuple[str, ...]) -> Any:
        data = (np.array([0.0, 1.0]), *(np.full(2, np.nan) for _ in range(MAX_PLOT_SERIES + len(MARK_KINDS))))
        return self.host.gui.add_uplot(
            data,
            _plot_series(names),
            scales=_plot_scales(-5.0, 30.0),
            axes=(uplot.Axis(scale="x"), uplot.Axis(scale="y"), lane_axis()),
            title=PLOT_TITLE,
            aspect=1.3,
            legend=uplot.Legend(show=True),
        )

    # ------------------------------------------------------------------ callbacks

    def _update_plot(self) -> None:
        """Time slack of the (up to 4) most recent obligations that had one (gaps where it is not a time),
        and the timeline's marks on the same x axis."""
        loop = self.app.loop
        props = {n: list(dq) for n, dq in list(loop.plot_props.items())}
        ts = list(loop.plot_t)
        if len(ts) < 2:
            return
        timed = [n for n, rows in props.items() if rows and any(sl is not None for _, sl, _ in rows)]
        names = tuple(sorted(timed, key=lambda n: props[n][-1][0], reverse=True)[:MAX_PLOT_SERIES])
        labels = tuple(loop.prop_text.get(n, n) for n in names)
        if labels != self._plot_names:
            # relabel in place: a removed-and-rebuilt plot still received a buffered update ("Tried to
            # update non-existent component" in the browser console); the column count never changes
            self.plot.series = _plot_series(labels)
            self._plot_names = labels
        step = max(1, len(ts) // 300)  # at most ~300 points per series
        t_arr = np.array(ts[::step], float)
        cols = [t_arr]
        for n in names:
            cols.append(_at_times(props[n], t_arr))
        while len(cols) < MAX_PLOT_SERIES + 1:
            cols.append(np.full(len(t_arr), np.nan))
        finite = np.concatenate([c[np.isfinite(c)] for c in cols[1:]])
        lo, hi = -5.0, 30.0
        if finite.size:  # uPlot cannot auto-range series with gaps (NaN): set the range ourselves
            lo = min(-1.0, 5.0 * math.floor(float(finite.min()) / 5.0))
            hi = max(5.0, 5.0 * math.ceil(float(finite.max()) / 5.0))
        data = with_marks(t_arr, cols[1:], self._marks(ts[-1]))
        rng = (lo, hi, *plot_x_range(float(data[0][0]), float(data[0][-1])))
        if rng != self._plot_range:
            self.plot.scales = _plot_scales(*rng)
            self._plot_range = rng
        self.plot.data = data


    def _marks(self, t: Any) -> list:
        """The timeline's marks; in a replay those up to the replayed time ``t`` (issue 21 §4: the page shows
        the log as it was then, not what happens later)."""
        marks = self.app.timeline.marks()
        if self.app.replay is None or not isinstance(t, (int, float)):
            return marks
        return [m for m in marks if m.t <= float(t) + 1e-9]

    def _history(self, snap: dict) -> list[dict]:
        """The modifications shown, each with its number ``n`` (a log written before records carried it
        holds the whole first run: its position)."""
        hist = [h for h in snap.get("history") or [] if isinstance(h, dict)]
        return [h if isinstance(h.get("n"), int) else {**h, "n": i + 1} for i, h in enumerate(hist)]

    def update(self, snap: dict) -> None:
        self._update_plot()
        shown = timeline_html(self._marks(snap.get("t")))
        if shown != self._shown:
            self.timeline_html.content = shown
            self._shown = shown
        opts = ("none", *(self._mod_label(h) for h in self._history(snap)))
        if opts != self.mod_opts:
            self.mod_opts = opts
            for p in list(self.pickers.values()):
                p.pick.options = opts

    @staticmethod
    def _mod_label(h: dict) -> str:
        who = f" ({h['author']})" if h.get("author") else ""
        return f"#{h['n']} t = {_num(h.get('t'), T_FMT)} s: {', '.join(h.get('kinds') or [])}{who}"

    def start_spec(self) -> str:
        """The spec the shown run started with (a replay: the log's)."""
        if self.app.replay is not None:
            return str((self.app.replay.run or {}).get("spec") or "")
        return str(self.app.session.scenario.spec_text)

    def formatted(self, text: str) -> str:
        """A spec as the running spec is printed (a scenario's spec file has comments and its own line
        breaks: a diff against it would mark every line); the text itself if it does not parse here."""
        try:
            return format_spec(parse(text, self.app.session.scenario.vocabulary))
        except RetaskError:
            return text

    def modification(self, label: str) -> tuple[dict, str | None] | None:
        """(record, spec before it or None when no longer kept) of the modification ``label`` names."""
        hist = self._history(self.app.loop.snapshot())
        for h in hist:
            if self._mod_label(h) == label:
                try:
                    return h, spec_before(hist, h["n"], self.start_spec())
                except RetaskError:
                    return h, None
        return None

    # ------------------------------------------------------------------ open a log (live console)


class ModPicker:
    """One browser's choice among the timeline's modifications (like its draft, not shared state): what the
    chosen one changed (findMods' additions and π changes, the spec before and after), and Validate revert
    / Revert: a new modification back to the spec before it, through the GUI's Apply path and action
    queue, its result shown here. The number is taken at the click (a later pick does not retarget it)."""

    def __init__(self, panel: TimelinePanel, client: Any, options: tuple[str, ...]):
        self.panel = panel
        g = client.gui
        self.n: int | None = None
        self.pick = g.add_dropdown("Modification", options, initial_value="none",
                                   hint="a modification on the timeline: what it changed, and revert it")
        self.diff = g.add_markdown("")
        self.b_check = g.add_button("Validate revert", visible=False, hint="dry run of the revert: changes nothing")
        self.b_revert = g.add_button(
            "Revert this modification", color="orange", visible=False,
            hint="apply the spec from before it, through the same Apply path (a new modification)",
        )
        self.result = g.add_markdown("")
        self.buttons = [self.b_check, self.b_revert]
        self.pick.on_update(self._on_pick)
        self.b_check.on_click(self._on_revert(dry_run=True))
        self.b_revert.on_click(self._on_revert(dry_run=False))

    async def _on_pick(self, ev: Any) -> None:
        found = self.panel.modification(str(self.pick.value))
        self.result.content = ""
        if found is None:
            self.n = None
            self.diff.content = ""
            for b in self.buttons:
                b.visible = False
            return
        h, before = found
        self.n = int(h["n"])
        who = f" by {h['author']}" if h.get("author") else ""
        lines = [f"**#{self.n}** at t = {_num(h.get('t'), T_FMT)} s{who}: {', '.join(h.get('kinds') or [])}"]
        lines += mods_lines(h.get("mods")) or ["- (findMods' details are not in this record)"]
        if before is None:
            lines.append("\nThe spec before it is no longer kept: it cannot be reverted here.")
        else:
            diff = spec_diff(self.panel.formatted(before), str(h.get("spec")))
            lines.append("\nThe running spec (- before, + after):\n\n" + _md_code(diff))
        ok = before is not None
        if ok:
            try:  # what reverting it now would do (console.edits.revert_plan), in plain words
                plan = self.panel.app.revert_plan(self.n)
                lines.append(f"\n**Reverting it now** ({plan.how}): {_md_inline(plan.words)}\n\n"
                             + _md_code(plan.diff))
            except RetaskError as e:
                ok = False
                lines.append(f"\n**Not revertible:** {_md_inline(e.message)}")
        self.diff.content = "\n".join(lines)
        for b in self.buttons:
            b.visible = ok

    def _on_revert(self, dry_run: bool) -> Any:
        async def cb(ev: Any) -> None:
            n = self.n
            label = f"{'Validate revert' if dry_run else 'Revert'} #{n}"
            self.panel.host.submit(ev, label, lambda: self._revert(ev, n, dry_run))

        return cb

    def _revert(self, ev: Any, n: int | None, dry_run: bool) -> str:
        if n is None:
            raise RetaskError("choose a modification first", kind="bad_request")
        try:
            text = self.panel.app.revert_spec(n)
        except RetaskError as e:
            self.show(f"**Refused:** {_md_inline(e.message)}", None)
            raise
        return self.panel.host.apply_text(ev, text, "Revert", dry_run=dry_run, view=self)

    def show(self, markdown: str, suggestion: str | None) -> None:
        self.result.content = markdown


class HistoryPanel:
    """The collapsed "Automata and timing" and "History" folders."""

    def __init__(self, host: Any):
        self.host = host
        g = host.gui
        with g.add_folder("Automata and timing", expand_by_default=False):
            self.automata_md = g.add_markdown("")
        with g.add_folder("History", expand_by_default=False):
            self.history_md = g.add_markdown("No modifications yet.")

    def update(self, snap: dict) -> None:
        self._update_automata(snap, facts(snap)[0])
        self._update_history(snap)

    def _update_automata(self, snap: dict, con: dict) -> None:
        lines = []
        for i, a in enumerate(snap.get("automata") or []):
            if not isinstance(a, dict):
                continue
            comps = a.get("components") or []
            cur = " ".join(str(c.get("current")) for c in comps)
            size = " × ".join(str(c.get("states")) for c in comps)
            mark = " ← followed" if i == snap.get("followed") else ""
            lines.append(f"- Büchi {i} {_md_inline(a.get('label', ''))}: states {size}; current {cur}{mark}")
        hist = [h for h in snap.get("history") or [] if isinstance(h, dict)]
        if hist:
            ms = hist[-1].get("ms") or {}
            lines.append(f"- last modification: {_num(ms.get('total'))} ms")
        lines.append(
            f"- control loop: {con.get('steps', 0)} steps, {con.get('overruns', 0)} overruns, "
            f"{con.get('errors', 0)} errors"
        )

    def _update_history(self, snap: dict) -> None:
        hist = [h for h in snap.get("history") or [] if isinstance(h, dict)]
        if not hist:
            self.history_md.content = "No modifications yet."
            return
        rows = ["| t [s] | kinds | ms | spec |", "|---|---|---|---|"]
        for h in hist[-15:][::-1]:
            ms = h.get("ms") or {}
            text = str(h.get("text") or h.get("spec") or "")
            rows.append(
                f"| {_num(h.get('t'), self.host.t_fmt)} | {', '.join(h.get('kinds') or [])} | "
                f"{_num(ms.get('total'))} | "
                f"{_md_inline(text[:80] + ('…' if len(text) > 80 else ''), table=True)} |"
            )
        self.history_md.content = "\n".join(rows)

