"""Replay (issue 14 §3): a recorded run played back in the console's own scene, panels and timeline.

Why a source with the loop's face: the scene, the GUI and the API read the console through
``app.loop`` (``snapshot()``, ``mode``, ``plot_t``/``plot_props``, listeners). ``ReplaySource`` turns an
MCAP run log (``sim2d.task.mcap_log``, written by ``retask sim --log`` or by the console) into the same snapshot
dicts the live ControlLoop publishes, indexed by the logged control steps; ``ReplayLoop`` plays them at
``speed`` x real time with play / pause / seek. Nothing reaches a Session: there is no stepping, and the
console refuses every mutating op while it replays (``ConsoleApp.replay``).

One run of a log is played at a time: the first with control steps, or the one asked for
(``ReplaySource(path, run=k)``; the API's ``seek`` with ``run``, the Replay folder's Run dropdown). A
console's Reset starts a new ``/run`` record; all are counted in ``ReplaySource.runs`` (their steps in
``run_steps``), the one played is ``ReplaySource.shown``.

The package: ``source`` (ReplaySource: the log's index and chunk cache), ``playback`` (ReplayLoop: play /
pause / seek; ReplayTask: the rings of the spec running at the replayed time) and ``process``
(ReplayProcess: a replay console in a process of its own).
"""

from console.replay.playback import SPEEDS, ReplayLoop, ReplayTask
from console.replay.process import PARENT_PIPE_ENV, ReplayProcess, watch_parent_pipe
from console.replay.source import ReplaySource

__all__ = ["PARENT_PIPE_ENV", "SPEEDS", "ReplayLoop", "ReplayProcess", "ReplaySource", "ReplayTask",
           "watch_parent_pipe"]
