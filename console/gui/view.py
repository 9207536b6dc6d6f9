"""The panel's size with the window (issue 21 §6: at 1920×1080 it stayed 384 px wide with ~11 px text).

The page script (page.js) scales the page's text itself and writes the scale ("1.33#n") into this browser's
hidden view box; viser docks the panel at a width in px that only the server sets, so the box's on_update
sets this browser's panel width. Layout only, no task state: not gated by the token.
"""

from __future__ import annotations

import math
from typing import Any

from console.gui.page import MAX_SCALE, PANEL_PX, VIEW_LABEL


def panel_width(raw: str) -> int | None:
    """The panel width for the page's "SCALE#n" (clamped to [1, MAX_SCALE]); None for anything else."""
    try:
        s = float(str(raw)[:40].partition("#")[0])
    except ValueError:
        return None
    if not math.isfinite(s):
        return None
    return round(PANEL_PX * min(MAX_SCALE, max(1.0, s)))


class ViewScale:
    def __init__(self) -> None:
        self.widths: dict[int, int] = {}
        """Each browser's panel width set (px)."""

    def add_client(self, client: Any) -> None:
        box = client.gui.add_text(VIEW_LABEL, "", hint="set by the page: the panel's scale with the window")

        @box.on_update
        async def _(ev: Any) -> None:
            w = panel_width(box.value)
            if w is not None:  # every time: the page sends again when the panel did not take its width
                self.widths[client.client_id] = w
                client.gui.main_panel.set_width(w)

    def drop_client(self, client: Any) -> None:
        self.widths.pop(client.client_id, None)
