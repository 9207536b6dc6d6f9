"""Light render mode: each browser's own "Light render mode" box. The page script (page.js) ticks it itself
when WebGL reports a software renderer; the scene draws light while any browser has it ticked. Rendering
only, no task state: not gated by the token."""

from __future__ import annotations

from typing import Any

from console.gui.page import LIGHT_LABEL


class LightMode:
    def __init__(self, host: Any):
        self.host = host
        self.clients: set[int] = set()

    def add_client(self, client: Any) -> None:
        box = client.gui.add_checkbox(
            LIGHT_LABEL, False, hint="for browsers without a GPU: simple robot, no shadows, fewer frames"
        )

        @box.on_update
        async def _(ev: Any) -> None:
            (self.clients.add if box.value else self.clients.discard)(client.client_id)
            self._apply()

    def drop_client(self, client: Any) -> None:
        self.clients.discard(client.client_id)
        self._apply()

    def _apply(self) -> None:
        scene = getattr(self.host.app, "scene", None)
        if scene is not None:
            scene.set_light(bool(self.clients))
