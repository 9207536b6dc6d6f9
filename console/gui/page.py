"""The page script (console/gui/page.js): installed once per page, its selectors named there.

viser renders a panel's HTML with innerHTML, so a ``<script>`` would not run: the script is the onerror
handler of an image that cannot load (``data:,``), HTML-escaped into the attribute. Its configuration (the
ids of the widgets it works with) is one JSON object passed to the script's function.
"""

from __future__ import annotations

import html
import json
from functools import cache
from importlib.resources import files

LIGHT_LABEL = "Light render mode"
LIGHT_FRAME_MS = 30
"""In light mode the page draws at most one frame in this many ms (a sooner one is skipped, never delayed:
the cap of 60 ms, waited after each frame, made light mode slower than full mode on software WebGL)."""
SOFT_TOAST_MS = 8000
"""viser's "Software WebGL rendering detected" toast is closed this long after light mode was chosen for it."""
VIEW_LABEL = "retask-view"
"""Each browser's hidden box through which the page tells the console the panel's scale (console/gui/view.py)."""
BASE_WIDTH_PX = 1440
"""Up to this window width the panel keeps viser's size; wider, it and its text grow with the window."""
MAX_SCALE = 1.6
PANEL_PX = 384
"""The panel's width at scale 1: viser's control_width="large" (24 em of 16 px)."""
STALE_MS = 3000
"""No heartbeat from the console for this long and the page says it has lost the console (a closed websocket
says so at once). Why not 1 s: at load 10+ a live console's panel update can be a second late."""
PICK_LABEL = "retask-link"
"""The hidden text box through which the page tells the console which obligation row is hovered or clicked."""


@cache
def page_script() -> str:
    """The asset's text (a function expression taking the configuration), without its comment lines."""
    text = files("console.gui").joinpath("page.js").read_text(encoding="utf-8")
    return "\n".join(ln for ln in text.splitlines() if ln.strip() and not ln.strip().startswith("//"))


def page_html(stop_uuid: str, pick_uuid: str) -> str:
    """The HTML that installs the page script with the RUN-STOP button's and the link box's ids."""
    cfg = {"stop": stop_uuid, "pick": pick_uuid, "lightLabel": LIGHT_LABEL, "lightFrameMs": LIGHT_FRAME_MS,
           "softToastMs": SOFT_TOAST_MS, "staleMs": STALE_MS, "viewLabel": VIEW_LABEL, "baseWidth": BASE_WIDTH_PX,
           "maxScale": MAX_SCALE, "panelPx": PANEL_PX}
    js = f"({page_script().strip().rstrip(';')})({json.dumps(cfg)});"
    return f"<img alt='' src='data:,' style='display:none' onerror=\"{html.escape(js, quote=True)}\">"
