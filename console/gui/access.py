"""Operator access: per-browser rights on a viser page (the single-robot console and the fleet page).

With a token, each browser gets an "Operator access" box and must unlock itself before any of its inputs
change anything; without one every browser may act.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Any

from console.gui.text import notify
from console.wire import MAX_TOKEN_CHARS

log = logging.getLogger("retask.console.gui")


class OperatorAccess:
    """Per-browser rights on a viser page (the single-robot console and the fleet page share it): with a
    token, each browser gets an "Operator access" box and must unlock itself before any of its inputs
    change anything; without one every browser may act. Callbacks ask ``allowed(ev)`` first."""

    def __init__(self, required: bool, check_token: Callable[[Any], bool]):
        self.required = bool(required)
        self.check_token = check_token
        self.unlocked: set[int] = set()
        self.boxes: dict[int, tuple[Any, Any]] = {}  # client id -> (token box, Unlock button)

    def on_connect(self, client: Any) -> None:
        if self.required:
            self._add_token_box(client)

    def on_disconnect(self, client: Any) -> None:
        self.unlocked.discard(client.client_id)
        self.boxes.pop(client.client_id, None)

    def _add_token_box(self, client: Any) -> None:
        with client.gui.add_folder("Operator access", order=-100):
            client.gui.add_markdown("This console needs the operator token before it accepts changes.")
            box = client.gui.add_text("Token", "", hint="the operator token you were given")
            btn = client.gui.add_button("Unlock")
            status = client.gui.add_markdown("Locked: you can watch, not change.")
        self.boxes[client.client_id] = (box, btn)

        @box.on_update
        async def _(ev: Any) -> None:  # inline on viser's loop: in order with the next update
            if len(box.value) > MAX_TOKEN_CHARS:
                box.value = ""
                status.content = f"**Too long** for a token (at most {MAX_TOKEN_CHARS} characters). Still locked."

        @btn.on_click
        async def _(ev: Any) -> None:  # inline too: checks the text typed before the click, not after
            if self.check_token(box.value):
                self.unlocked.add(client.client_id)
                status.content = "**Unlocked** for this browser."
                box.value = ""
            else:
                status.content = "**Wrong token.** Still locked."
                log.warning("gui: wrong token from client %s", client.client_id)

    def can_edit_client(self, client: Any) -> bool:
        return not self.required or getattr(client, "client_id", None) in self.unlocked

    def allowed(self, ev: Any) -> bool:
        """May the browser behind ``ev`` act? If not, it is told so (a notification) and nothing runs."""
        if not self.required or getattr(ev, "client_id", None) in self.unlocked:
            return True
        notify(ev, "Locked", "Enter the operator token under 'Operator access' first.", "red")
        return False

