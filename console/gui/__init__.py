"""The console's page as panels (issue 20 §2): ``ConsoleGui`` composes them (console/gui/consolegui.py).

Each panel owns its widgets and renders a telemetry snapshot in ``update(snap)``: ``BannerPanel`` (banner,
RUN-STOP, acknowledgements, suggested fix), ``RobotPanel`` / ``EntitiesPanel`` / ``EventsPanel``,
``PhasesPanel``, ``EditorPanel`` (the running spec and each browser's ``Draft``), ``WarningsPanel``,
``ObligationsPanel``, ``TimelinePanel`` (with each browser's ``ModPicker``), ``HistoryPanel``,
``ReplayPanel`` / ``OpenLogPanel``, ``SceneLinks`` (the selected obligation), ``LightMode`` and
``OperatorAccess`` (per-browser rights, shared with the fleet page). What they print is in
console/gui/text.py; the page script is the asset console/gui/page.js (installed by console/gui/page.py).
"""

from console.gui.access import OperatorAccess
from console.gui.consolegui import ConsoleGui
from console.gui.editor import SPEC_LABEL, Draft
from console.gui.text import (
    RELEASE_LABEL,
    T_FMT,
    TIGHT_SLACK_S,
    _md_inline,
    _num,
    _pending,
    _verdict,
    banner_html,
    error_note,
    event_names,
    format_error,
    format_modify,
    mods_lines,
    notify,
    obligation_tag,
    oversize,
    oversize_message,
    result_note,
    t_format,
)
from console.gui.timeline_panel import ModPicker, _at_times, plot_x_range

__all__ = [
    "RELEASE_LABEL", "SPEC_LABEL", "T_FMT", "TIGHT_SLACK_S", "ConsoleGui", "Draft", "ModPicker", "OperatorAccess",
    "_at_times",
    "_md_inline", "_num", "_pending", "_verdict", "banner_html", "error_note", "event_names", "format_error",
    "format_modify", "mods_lines", "notify", "obligation_tag", "oversize", "oversize_message", "plot_x_range",
    "result_note", "t_format",
]
