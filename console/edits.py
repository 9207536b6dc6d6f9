"""Edits that fit real time (issue 21 §3): holding the robot while the operator edits, telling when a
Validate verdict would come too late, and reverting one modification selectively.

- ``EditTiming``: what the console knows about how long a Validate takes here (the recent verdicts' wall
  times) and the hold in force (``Hold``: who, since when, whether Apply or Cancel resumes the robot).
- ``late_edits``: the obligations an edit changes that are due before its verdict can be read and applied.
- ``revert_plan``: how to undo modification #n now, as a new modification through the same findMods /
  Validate path: the spec from before it when nothing came after; else only its bound or predicate changes
  undone, later ones kept (``selective``); for an addition by conjunction, the modification that releases
  it (a bounded ``G[a,b]`` closes its window now; anything else gets the task without it as an
  alternative, ``| …``); for an alternative added by disjunction, a refusal in plain words.
- ``EditOps``: the handlers (``op_hold``, ``op_release_hold``, ``op_revert``) mixed into ``ConsoleApp``.

Pure functions of specs and snapshots here; the only state is ``EditTiming`` (thread-safe).
"""

from __future__ import annotations

import difflib
import math
import threading
from collections import deque
from dataclasses import dataclass
from typing import Any

from console.runops import mode_of
from console.timeline import spec_before, spec_diff
from core import ast as A
from core.errors import RetaskError
from core.parse import parse
from core.printer import format_formula, format_spec
from sim2d.task.jsonable import jsonable

LATE_MARGIN_S = 5.0
"""Seconds an operator needs after a verdict to read it and press Apply: an obligation the edit changes that
is due sooner than the verdict plus this is "too late" for the edit."""
VALIDATE_PRIOR_S = 1.0
"""The Validate time assumed before this console has timed one."""
KEEP_TIMES = 20


@dataclass(frozen=True)
class Hold:
    """The robot paused for an edit: by ``who`` at task time ``t``; ``resumes``: it was running then, so
    Apply or Cancel sets it running again (a robot that was paused stays paused)."""

    who: str
    t: float
    resumes: bool

    def to_dict(self) -> dict:
        return {"who": self.who, "t": self.t, "resumes": self.resumes}


@dataclass(frozen=True)
class LateEdit:
    """An obligation the edit changes, due before a verdict could be read and applied."""

    text: str
    deadline: float
    due_in_s: float
    validate_s: float

    def words(self) -> str:
        return (f"{self.text} is due at t = {self.deadline:.1f} s (in {max(0.0, self.due_in_s):.1f} s); a Validate "
                f"takes about {self.validate_s:.1f} s here and you need a few seconds to read it and Apply")


class EditTiming:
    """Recent Validate wall times and the hold in force (both read by the page and the API)."""

    def __init__(self, margin_s: float = LATE_MARGIN_S):
        self.margin_s = float(margin_s)
        self._lock = threading.Lock()
        self._times: deque[float] = deque(maxlen=KEEP_TIMES)
        self._hold: Hold | None = None

    def record_validate(self, wall_ms: float) -> None:
        if math.isfinite(wall_ms) and wall_ms >= 0:
            with self._lock:
                self._times.append(wall_ms / 1e3)

    def validate_s(self) -> float:
        """What a Validate takes here: the slowest of the recent ones (the prior before the first)."""
        with self._lock:
            return max(self._times) if self._times else VALIDATE_PRIOR_S

    @property
    def hold(self) -> Hold | None:
        return self._hold

    def take_hold(self, hold: Hold) -> Hold:
        """The hold in force afterwards: a second hold keeps the first (its ``resumes`` says what to restore)."""
        with self._lock:
            if self._hold is None:
                self._hold = hold
            return self._hold

    def release(self) -> Hold | None:
        with self._lock:
            h, self._hold = self._hold, None
            return h


# ---------------------------------------------------------------------------------------------- too late


def _lines(text: str, vocab: Any) -> list[str] | None:
    """The spec one top-level operand a line (``& …``, ``| …``), lets first; None if it does not parse."""
    try:
        return format_spec(parse(text, vocab), wrap=0).splitlines()
    except RetaskError:
        return None


def late_edits(snap: dict, running: str, draft: str, vocab: Any, validate_s: float,
               margin_s: float = LATE_MARGIN_S) -> list[LateEdit]:
    """The pending reach obligations of the conjuncts ``draft`` changes (lines of the running spec it does not
    keep) that are due within ``validate_s + margin_s`` of now, while the robot runs. Nothing for a paused
    robot (its clock stands), for ``& …`` / ``| …`` (they change no obligation) or for a draft that does
    not parse (Validate says where)."""
    mode = (snap.get("console") or {}).get("mode") if isinstance(snap.get("console"), dict) else None
    t = snap.get("t")
    if mode != "running" or not isinstance(t, (int, float)) or draft.lstrip()[:1] in ("&", "|"):
        return []
    old, new = _lines(running, vocab), _lines(draft, vocab)
    if old is None or new is None:
        return []
    changed = [line for line in old if line not in new]
    out = []
    for p in snap.get("props") or []:
        if not isinstance(p, dict) or p.get("kind") not in ("F", "U-reach"):
            continue
        dl, text = p.get("deadline"), str(p.get("text") or "")
        if p.get("armed_at") is None or p.get("met_at") is not None or p.get("violated"):
            continue
        if not isinstance(dl, (int, float)) or not math.isfinite(dl) or dl < t:
            continue
        if text and any(text in line for line in changed) and dl - t < validate_s + margin_s:
            out.append(LateEdit(text, float(dl), float(dl - t), validate_s))
    return out


# ---------------------------------------------------------------------------------------------- revert


@dataclass(frozen=True)
class RevertPlan:
    """How modification #n is undone now: ``how`` is ``whole`` (the spec before it), ``selective`` (its
    changes undone, later modifications kept) or ``release`` (an addition let go); ``text`` goes through
    the Apply path; ``words`` says it plainly; ``diff`` the running spec before and after."""

    n: int
    how: str
    text: str
    words: str
    diff: str

    def to_dict(self) -> dict:
        return {"n": self.n, "how": self.how, "words": self.words, "diff": self.diff}


def _refuse(n: int, why: str) -> RetaskError:
    return RetaskError(f"modification #{n} cannot be reverted: {why}", kind="revert")


def _find_block(lines: list[str], block: list[str]) -> int | None:
    """The one place ``block`` stands in ``lines`` (None if nowhere or more than once)."""
    hits = [i for i in range(len(lines) - len(block) + 1) if lines[i:i + len(block)] == block]
    return hits[0] if len(hits) == 1 else None


def revert_plan(mods: list[dict], n: int, start_spec: str, running: str, vocab: Any, t_now: float) -> RevertPlan:
    """The plan for undoing modification #n of ``mods`` (the session's records) on the ``running`` spec."""
    before_raw = spec_before(mods, n, start_spec)  # RetaskError naming what is kept
    rec = next(m for m in mods if isinstance(m, dict) and m.get("n") == n)
    before, after, now = (_lines(text, vocab) or text.splitlines()
                          for text in (before_raw, str(rec.get("spec") or ""), running))
    ops = [op for op in difflib.SequenceMatcher(a=before, b=after, autojunk=False).get_opcodes() if op[0] != "equal"]
    if any(line.startswith("| ") for line in after[len(before):]) or "disjunction" in (rec.get("kinds") or []):
        raise _refuse(n, "it added an alternative (|), and a modification only adds tasks or changes bounds and "
                         "predicates (findMods), so an alternative cannot be taken away again; change the "
                         "alternative's bounds or predicates instead")
    if not ops:
        raise _refuse(n, "it changed no line of the spec")
    if now == after and not any(op[0] == "insert" for op in ops):  # nothing came after it: the spec before
        return RevertPlan(n, "whole", "\n".join(before), _words_changes(n, before, after, ops, later=False),
                          spec_diff("\n".join(now), "\n".join(before)))
    if all(op[0] == "insert" for op in ops):
        return _release(n, rec, [line for _, _, _, j1, j2 in ops for line in after[j1:j2]], now, t_now, vocab)
    return _selective(n, before, after, ops, now)


def _words_changes(n: int, before: list[str], after: list[str], ops: list, later: bool) -> str:
    parts = [f"`{' '.join(after[j1:j2]).lstrip('& ')}` back to `{' '.join(before[i1:i2]).lstrip('& ')}`"
             for _, i1, i2, j1, j2 in ops]
    kept = "; every later modification is kept" if later else ""
    return f"Undo #{n}: " + "; ".join(parts) + kept + "."


def _selective(n: int, before: list[str], after: list[str], ops: list, now: list[str]) -> RevertPlan:
    if any(op[0] != "replace" for op in ops):
        raise _refuse(n, "it both changed and added or dropped lines; revert its parts by editing the spec")
    out = list(now)
    for _, i1, i2, j1, j2 in reversed(ops):
        at = _find_block(out, after[j1:j2])
        if at is None:
            line = " ".join(after[j1:j2]).lstrip("& ")
            raise _refuse(n, f"what it made, `{line}`, is no longer in the running spec: a later modification "
                             "changed it again (revert that one first)")
        out[at:at + (j2 - j1)] = before[i1:i2]
    text = "\n".join(out)
    return RevertPlan(n, "selective", text, _words_changes(n, before, after, ops, later=True),
                      spec_diff("\n".join(now), text))


def _release(n: int, rec: dict, added: list[str], now: list[str], t_now: float, vocab: Any) -> RevertPlan:
    """An addition by conjunction is let go: a bounded ``G[a,b]`` closes its window now (a change of bound);
    anything else, the running task without it as an alternative (``| …``: the robot may then follow the
    task without it, findMods' disjunction)."""
    running = "\n".join(now)
    if any(line.startswith("| ") for line in now):
        raise _refuse(n, "the running spec has alternatives (|) since; an addition inside them cannot be let go")
    if _find_block(now, added) is None:
        raise _refuse(n, "what it added is no longer in the running spec as it was (a later modification "
                         "changed it)")
    if len(added) == 1:
        t_added = float(rec.get("t") or 0.0)
        closed = _closed_now(added[0], t_added, t_now, vocab)
        if closed is not None:
            line, end = closed
            text = "\n".join(line if old == added[0] else old for old in now)
            words = (f"Release #{n}: its `{added[0].lstrip('& ')}` ends now — its window closes at t = "
                     f"{t_added + end:.1f} s (a change of bound: `{line.lstrip('& ')}`); every other part of the "
                     "task stays.")
            return RevertPlan(n, "release", text, words, spec_diff(running, text))
    rest = [line for line in now if line not in added]
    if not rest:
        raise _refuse(n, "nothing of the task would be left without it")
    rest[0] = rest[0].removeprefix("& ")
    text = "| " + "\n".join(rest)
    shown = "; ".join(line.lstrip("& ") for line in added)
    words = (f"Release #{n}: a conjunct cannot be dropped (a modification only adds or changes), so the task "
             f"without `{shown}` becomes an alternative (|): the robot may follow the task without it; every "
             "other part stays.")
    return RevertPlan(n, "release", text, words, spec_diff(running, f"{running}\n{text}"))


def _closed_now(line: str, t_added: float, t_now: float, vocab: Any) -> tuple[str, float] | None:
    """``& G[a,b](…)`` added at ``t_added`` with its window [t_added + a, t_added + b] still open at
    ``t_now``: (the same line with the window ending now, that end relative to ``t_added``); None for
    anything else."""
    body = line.removeprefix("& ")
    try:
        spec = parse(body, vocab)
    except RetaskError:
        return None
    f = spec.formula
    if not isinstance(f, A.Always) or not math.isfinite(f.bound.hi):
        return None
    end = math.ceil((t_now - t_added) * 10.0) / 10.0
    if not f.bound.lo <= end < f.bound.hi:
        return None
    new = format_formula(A.with_bound(f, A.Bound(f.bound.lo, end)))
    return ("& " if line.startswith("& ") else "") + new, end


# ---------------------------------------------------------------------------------------------- handlers


class EditOps:
    """``op_hold``, ``op_release_hold``, ``op_revert`` (mixed into ConsoleApp, which owns ``edits``)."""

    edits: EditTiming
    session: Any
    loop: Any
    who: str

    def op_hold(self) -> dict:
        """Pause now for an edit (the pause path: never waits behind other work); Apply or Cancel resumes."""
        self._refuse_in_replay("hold")
        running = self.loop.mode == "running"
        self.loop.pause()
        self.edits.take_hold(Hold(self.who, float(self.session.t), running))
        return {**mode_of(self.loop), "hold": self.hold_status()}

    def op_release_hold(self) -> dict:
        """Cancel the edit: the hold ends and a robot that was running when held runs again (a run-stop
        stays engaged: only its own release ends it)."""
        self._refuse_in_replay("release hold")
        return {**self._end_hold(), **mode_of(self.loop)}

    def _end_hold(self) -> dict:
        h = self.edits.release()
        resumed = bool(h is not None and h.resumes and self.loop.resume_paused())
        return {"held": h is not None, "resumed": resumed}

    def hold_status(self) -> dict | None:
        """The hold in force, or None; a hold whose robot runs again (Resume pressed meanwhile, e.g. to
        release a run-stop) is over."""
        h = self.edits.hold
        if h is not None and self.loop.mode == "running":
            self.edits.release()
            return None
        return None if h is None else h.to_dict()

    def _after_modify(self, res: Any, dry_run: bool, wall_ms: float) -> None:
        """A Validate's time is remembered (the next "too late" estimate); an applied edit ends the hold."""
        if dry_run:
            self.edits.record_validate(wall_ms)
        elif isinstance(res, dict) and self.edits.hold is not None:
            res["hold"] = self._end_hold()

    def late_for(self, text: str) -> list[LateEdit]:
        """The obligations ``text`` changes whose verdict would come too late (``late_edits``)."""
        snap = self.loop.snapshot()
        return late_edits(snap, str(snap.get("spec") or ""), text, self.session.scenario.vocabulary,
                          self.edits.validate_s(), self.edits.margin_s)

    def revert_plan(self, n: Any) -> RevertPlan:
        self._refuse_in_replay("revert")
        if isinstance(n, bool) or not isinstance(n, int):
            raise RetaskError("index must be an integer: a modification's number n (history)", kind="bad_request")
        s = self.session
        return revert_plan(list(s.modifications), n, s.scenario.spec_text, s.executor.spec_text,
                           s.scenario.vocabulary, float(s.t))

    def revert_spec(self, n: Any) -> str:
        """The spec reverting modification #n applies now (``revert_plan``)."""
        return self.revert_plan(n).text

    def op_revert(self, index: int, dry_run: bool = False) -> dict:
        """Undo modification #index (``revert_plan``): a new modification through op_modify (the same
        findMods, feedback, log and timeline)."""
        plan = self.revert_plan(index)
        res = self.op_modify(plan.text, dry_run)
        return {**res, "reverted": index, "revert": jsonable(plan.to_dict())}
