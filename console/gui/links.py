"""Scene links (issue 14 §1): the obligation selected or hovered, shared by the scene, the rows, the phase
nodes and the Highlight dropdown.

viser's GUI runs on the server: HTML in the panel sends nothing back. So the page script (page.js) writes
"hover:NAME#n" / "click:NAME#n" into one hidden viser text box when the pointer enters or clicks an element
carrying ``data-retask-ob``; the box's on_update here highlights that obligation's ring and entity. A click
in the scene (a ring, an entity) comes from console.scene's ``on_pick``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from console.gui.page import PICK_LABEL

MAX_PICK_CHARS = 200


class SceneLinks:
    """Owns the hidden link box and the selection. ``on_select(label)`` is told the dropdown label to show."""

    def __init__(self, host: Any):
        self.host = host
        self.selected: str | None = None
        """The proposition selected (a row clicked, the dropdown, or its ring or entity clicked in the scene)."""
        self.hovered: str | None = None
        self.select_seq = 0  # bumped by a scene click: the page scrolls the selected row into view
        self.on_select: Callable[[str | None], None] = lambda name: None
        # top level, so it is mounted whichever folders are collapsed; hidden by the page script's CSS
        self.pick_box = host.gui.add_text(PICK_LABEL, "", hint="set by the page: the obligation row hovered or clicked")
        self.pick_box.on_update(self._on_pick_box)
        scene = getattr(host.app, "scene", None)
        if scene is not None:
            scene.on_pick = self.on_scene_pick

    @property
    def shown(self) -> str | None:
        """The obligation marked in the rows and phase nodes (hover first)."""
        return self.hovered or self.selected

    def _known(self, name: str) -> bool:
        return name in self.host.app.loop.prop_text  # a proposition the task has had (no lock taken)

    async def _on_pick_box(self, ev: Any) -> None:
        """The page's "hover:NAME#n" / "click:NAME#n". Anything else, or a name that is not a proposition of
        the running task, is ignored: the box is hidden and only the page script writes it."""
        raw = str(self.pick_box.value)[:MAX_PICK_CHARS]
        what, _, rest = raw.partition(":")
        name = rest.rsplit("#", 1)[0]
        if what not in ("hover", "click") or (name and not self._known(name)):
            return
        # Why: the highlight is every viewer's; a locked browser must not mark an obligation for the others
        # (a hover is ignored quietly: a pointer passing over the rows is no request to be told off for)
        if what == "hover" and not self.host.can_edit_client(ev.client):
            return
        if what == "click" and not self.host.allowed(ev):
            return
        if what == "hover":
            self.hovered = name or None
            self._show()
        elif name:
            self.select(None if name == self.selected else name)  # a second click on the row deselects

    def on_scene_pick(self, entity: str | None, prop: str | None, client: Any) -> None:
        """A click on a ring (its obligation) or on an entity (the obligations whose rings are drawn around it,
        the next one on each click) selects the obligation: its row and phase node are marked, the
        dropdown shows it, the page scrolls its row into view and the browser that clicked is told."""
        if not self.host.can_edit_client(client):  # the highlight is shared: the same right as the buttons
            if client is not None:
                client.add_notification("Locked", "Enter the operator token under 'Operator access' first.",
                                        auto_close_seconds=4.0, color="red")
            return
        scene = self.host.app.scene
        names = [prop] if prop else scene.props_at(entity) if entity else []
        if not names:
            if client is not None:
                client.add_notification(f"{entity}", "No active obligation has a ring around it.",
                                        auto_close_seconds=4.0, color="gray")
            return
        nxt = names[(names.index(self.selected) + 1) % len(names)] if self.selected in names else names[0]
        self.select_seq += 1
        self.select(nxt)
        if client is not None:
            text = self.host.app.loop.prop_text.get(nxt, nxt)
            where = f" (around {entity}; click again for the next of {len(names)})" if len(names) > 1 else ""
            client.add_notification("Selected obligation", f"{text}{where}", auto_close_seconds=4.0,
                                    color="grape")

    def select(self, name: str | None) -> None:
        """Select an obligation (None: none) everywhere it is shown: scene, dropdown, rows and phase nodes."""
        self.selected = name
        self.on_select(name)
        self._show()

    def _show(self) -> None:
        """The scene draws it at its next frame, the rows and phase nodes at the next panel update. Why not
        redraw them here: this runs on viser's event loop, where RUN-STOP must never wait behind a render."""
        scene = getattr(self.host.app, "scene", None)
        if scene is not None:
            scene.highlight = self.shown
