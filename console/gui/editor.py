"""Change the task: the running spec (shared) and each browser's own draft editor (``Draft``: a draft is not
shared state), with Validate (a dry run) and Apply through the GUI's action queue."""

from __future__ import annotations

import logging
from typing import Any

from console.actions import DONE
from console.gui.text import (
    T_FMT,
    _md_inline,
    _num,
    _spec_html,
    error_note,
    format_error,
    format_modify,
    notify,
    oversize,
    oversize_message,
    result_note,
)
from console.wire import error_dict
from core.errors import RetaskError

log = logging.getLogger("retask.console.gui")

SPEC_LABEL = "Spec"
HOLD_LABEL = "Hold the robot while I edit"
HOLD_HINT = "pause the robot now (never queued); Apply or 'Cancel edit' resumes it"
CANCEL_LABEL = "Cancel edit (resume)"


def _hold_text(r: dict) -> str:
    if not r.get("held"):
        return "no hold to cancel"
    return "hold ended; running again" if r.get("resumed") else f"hold ended; the robot stays {r.get('mode')}"


class EditorPanel:
    """The "Change the task" folder: the running spec, then one ``Draft`` per browser (``add_client``)."""

    def __init__(self, host: Any):
        self.host = host
        self.folder = host.gui.add_folder("Change the task")
        with self.folder:  # each browser's own draft editor is added below these (Draft)
            host.gui.add_markdown("**Running spec**")
            self.spec_md = host.gui.add_html(_spec_html(""))
        self._last_spec: str | None = None
        self.drafts: dict[int, Draft] = {}

    def add_client(self, client: Any) -> None:
        with self.folder:
            spec = str(self.host.app.loop.snapshot().get("spec") or "")
            self.drafts[client.client_id] = Draft(self.host, client, spec)

    def drop_client(self, client: Any) -> None:
        self.drafts.pop(client.client_id, None)

    def update(self, snap: dict) -> None:
        held = self.host.app.edits.hold is not None
        for d in list(self.drafts.values()):
            d.show_hold(held)
        spec = str(snap.get("spec") or "")
        if spec != self._last_spec:
            self.spec_md.content = _spec_html(spec)
            self._last_spec = spec

    def disable_all(self) -> None:
        for d in self.drafts.values():
            for b in d.buttons:
                b.disabled = True

    def apply_text(self, ev: Any, text: str | None, what: str, dry_run: bool = False, view: Any = None) -> str:
        """Validate or apply ``text`` for the browser that clicked (on the action queue's thread); the result
        shows in its own draft (or ``view``: where it clicked, with ``show(md, suggestion)`` and ``buttons``),
        the short form is the acknowledgement. A refusal is re-raised so the acknowledgement says refused."""
        if not self.host.allowed(ev):
            raise RetaskError("locked: enter the operator token first", kind="unauthorized")
        draft = self.drafts.get(getattr(ev, "client_id", None))
        shown = view if view is not None else draft
        show = shown.show if shown is not None else (lambda md, sugg: None)
        if not text or not text.strip():
            show("**Nothing to do:** type a new spec, or `& …` / `| …`, in the box above.", None)
            raise RetaskError("nothing to do: the editor is empty", kind="bad_request")
        if not dry_run and draft is not None and text == draft.infeasible_text:
            draft.infeasible_text = None  # asked once: the next Apply of the same text goes through
            show("**Validate predicted this edit infeasible.** Press Apply again to apply it anyway, or change "
                 "it first.", None)
            raise RetaskError("Validate predicted this edit infeasible: press Apply again to apply it anyway",
                              kind="state")
        if draft is not None and view is None:
            draft.show_late(self.host.app.late_for(text) if dry_run else [])
        show("_Validating…_" if dry_run else "_Applying…_", None)
        busy = shown.buttons if shown is not None else []
        for b in busy:
            b.disabled = True
        try:
            res = self.host.call("modify", spec=text, dry_run=dry_run)
        except RetaskError as e:
            show(format_error(error_dict(e), text), None)
            notify(ev, f"{what}: refused", error_note(error_dict(e)), "red")
            raise
        except Exception as e:
            log.exception("gui: modify failed")
            show(f"**Internal error:** {_md_inline(f'{type(e).__name__}: {e}')}", None)
            raise
        finally:
            for b in busy:
                b.disabled = False
        if draft is not None:
            infeasible = any(f.get("kind") == "infeasible" for f in res.get("feedback") or [])
            draft.infeasible_text = text if dry_run and infeasible else None
        sugg = next((f.get("suggestion") for f in res.get("feedback") or [] if f.get("suggestion")), None)
        show(format_modify(res, dry_run, self.host.t_fmt), sugg)
        notify(ev, *result_note(res, what, dry_run))
        if not dry_run:  # a dry run changed nothing the panels show (why: a whole update held the GIL ~50 ms)
            self.host.update(self.host.app.loop.snapshot())
        kinds = ", ".join(res.get("kinds") or []) or "no change"
        return f"valid ({kinds}); nothing changed yet" if dry_run else f"applied ({kinds})"

    # ------------------------------------------------------------------ light render mode


class Draft:
    """One browser's own spec editor (a draft is not shared state): its text box, Validate / Apply /
    Load running spec, the result of its last action and a one-click suggestion. Built with
    ``client.gui`` inside the shared "Change the task" folder, so only that browser has it."""

    def __init__(self, gui: Any, client: Any, spec: str):
        self.gui = gui
        self.client = client
        self.suggestion: str | None = None
        self.infeasible_text: str | None = None
        """The text Validate last predicted infeasible here: its Apply asks for confirmation once."""
        self._accepted = spec
        g = client.gui
        self.editor = g.add_text(
            SPEC_LABEL,
            spec,
            multiline=True,
            hint="a full new spec, or '& …' to add by conjunction, '| …' to add by disjunction",
        )
        self.b_validate = g.add_button("Validate", hint="dry run: shows what would change; changes nothing")
        self.b_apply = g.add_button("Apply", color="blue", hint="apply the edit to the running task")
        self.b_load = g.add_button("Load running spec", hint="copy the running spec into the editor")
        self.late = g.add_markdown("")  # "this verdict may come too late" (console.edits.late_edits)
        self.b_hold = g.add_button(HOLD_LABEL, color="yellow", hint=HOLD_HINT)
        self.b_cancel = g.add_button(CANCEL_LABEL, visible=False, hint="end the hold: the robot runs again")
        self.result = g.add_markdown("")
        self.b_suggest = g.add_button("Apply suggestion", color="orange", visible=False)
        self.anchor = g.add_html("")  # a new result bumps its data-seq: the page scrolls it into view
        self._shown = 0
        self.buttons = [self.b_validate, self.b_apply, self.b_suggest]
        self.hold_buttons = [self.b_hold, self.b_cancel]
        """Never disabled while a Validate runs (holding is what an operator may want then); off in a replay."""
        self.editor.on_update(self._on_edit)
        # through the GUI's action queue: in click order with every other click, each acknowledged
        self.b_validate.on_click(
            gui.queued("Validate", lambda ev: gui.apply_text(ev, self.editor.value, "Validate", dry_run=True))
        )
        self.b_apply.on_click(gui.queued("Apply", lambda ev: gui.apply_text(ev, self.editor.value, "Apply")))
        self.b_load.on_click(self._on_load)
        self.b_hold.on_click(self._on_hold)
        self.b_cancel.on_click(gui.queued("Cancel edit", lambda ev: _hold_text(gui.call("release_hold"))))
        self.b_suggest.on_click(
            gui.queued("Apply suggestion", lambda ev: gui.apply_text(ev, self.suggestion, "Suggestion"))
        )

    async def _on_edit(self, ev: Any) -> None:
        """Inline on viser's loop (in order with the next edit): a text over the spec limit is refused."""
        text = self.editor.value
        size = oversize(text)
        if size is None:
            self._accepted = text
            return
        self.editor.value = self._accepted
        self.result.content = f"**Refused:** {oversize_message(size)}. The editor keeps its previous text."
        notify(ev, "Text too large", oversize_message(size), "red")

    async def _on_load(self, ev: Any) -> None:
        """Instant: this browser's editor only, straight from the latest snapshot."""
        spec = str(self.gui.app.loop.snapshot().get("spec") or "")
        self._accepted = spec
        self.editor.value = spec

    def _on_hold(self, ev: Any) -> None:
        """Not queued (the pause path, console.commands ``hold``: a safety op): on viser's thread pool, as
        Pause, since it may wait one control period for a step in progress."""
        r = self.gui.run(ev, "Hold", "hold")
        if r is not None:
            h = r.get("hold") or {}
            self.gui.actions.record("Hold", DONE, f"paused for an edit at t = {_num(h.get('t'), T_FMT)} s; Apply "
                                    "or Cancel resumes", getattr(ev, "client_id", None))

    def show_hold(self, held: bool) -> None:
        self.b_cancel.visible = held
        self.b_hold.visible = not held

    def show_late(self, late: list) -> None:
        """Say so when the verdict would come too late for what the edit changes, and offer the hold."""
        if not late:
            self.late.content = ""
            return
        items = "\n".join(f"- {_md_inline(x.words())}" for x in late)
        self.late.content = (f"**This verdict may come too late:**\n{items}\n\nPress **{HOLD_LABEL}** to pause "
                             "the robot now; Apply or Cancel resumes it.")

    def show(self, markdown: str, suggestion: str | None) -> None:
        """The result under this browser's editor; a final one (not "_Validating…_", not cleared) is scrolled
        into view by the page script (page.js) when it ends below the fold."""
        self.result.content = markdown
        if markdown and not markdown.startswith("_"):
            self._shown += 1
            self.anchor.content = f"<div data-testid='retask-result-end' data-seq='{self._shown}'></div>"
        self.suggestion = suggestion
        self.b_suggest.visible = suggestion is not None
        if suggestion is not None:
            conj = suggestion.lstrip().startswith("&")
            self.b_suggest.label = "Apply suggestion (add via conjunction)" if conj else "Apply suggestion"
