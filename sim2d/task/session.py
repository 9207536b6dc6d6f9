"""The product's single owner of a world and an executor: one lock, one control step at a time.

``Session.step`` runs the paper's loop for the Stretch: observe (state, entities, events), one
``Executor.step``, apply u to the robot backend for one control period. Events: ``event(name)`` pulses
(true for exactly the next control step), ``event(name, True/False)`` latches. ``modify`` does the Spot
work (``Executor.prepare``) outside the session lock, then switches it in under the lock, i.e. at a step
boundary; a spec error raises ``SpecError`` and nothing changes. ``reset`` restores the start pose,
entities and the session's starting spec (the scenario's, or the ``spec_text`` given at construction).

Every public method takes the session lock (an RLock), so console callbacks on other threads are safe —
except RUN-STOP: ``session.run_stop`` (a :class:`RunStop` latch) is engaged from any thread without that
lock. The World reads the latch at every physics substep and applies u = 0 while it is set; ``step(n)``
checks it between the steps of a batch and refuses to start a step while it is set. So a run-stop takes
effect at the next control-step boundary (or inside the step being applied) whatever holds the lock.

The base is velocity-controlled, as the paper's control-affine model assumes; ``accel_limit=True`` adds
the Stretch's 0.3 m/s^2 wheel acceleration limit as a disturbance the controller does not model.
"""

from __future__ import annotations

import itertools
import math
import re
import threading
import time
import weakref
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass, replace
from types import MappingProxyType

import numpy as np

from core.ast import Expr, Spec, StateFormula
from core.errors import RetaskError
from core.modify import Feedback
from core.parse import parse, resolved_lets
from core.predict import Forecast, Predictor, PredictorConfig, feasibility
from core.runtime import Executor, ExecutorOptions, StepResult
from sim2d.robot.interface import RobotBackend
from sim2d.robot.scenario import Scenario
from sim2d.robot.stretch import (
    CONTROL_NAMES,
    LIMIT_WORDS,
    STATE_NAMES,
    StretchModel,
    grasp_stepper,
    kinematic_advance,
    state_box,
    tip_position,
)
from sim2d.task.foreground import Foreground
from sim2d.task.foxglove_scene import FoxgloveScene
from sim2d.task.jsonable import jsonable
from sim2d.task.monitor import Trace

_EVENT = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
_STALE_RETRIES = 3
PREDICT_PERIOD_S = 1.0
"""How often (simulated seconds, or wall seconds for the background thread) the forecast is refreshed
besides right after every event, modification, move and reset."""
PREDICT_MODES = ("off", "sync", "thread")
CLOSE_TIMEOUT_S = 5.0
"""``Session.close`` returns within this (plus one rollout step) whatever the predictor is doing: it cancels
the forecast in progress, which stops at its next rollout step (each a control step of a clone, ~1-5 ms)."""


@dataclass(frozen=True)
class TaskView:
    """The running task as a reader outside the session lock needs it (the console's scene draws each
    proposition's level sets from it): the parsed spec, each controlled proposition's state formula and
    every let in force, parsed. Why a published value: the executor's own fields change under the session
    lock at a modification; this is replaced whole (one attribute write) under that lock after each, so
    a reader on another thread sees one task or the next, never half of an edit."""

    spec: Spec
    spec_text: str
    """``spec`` as the executor printed it (once per version)."""
    props: tuple[tuple[str, StateFormula], ...]
    lets: Mapping[str, Expr]
    """Name -> expression: the vocabulary's lets, overridden by the spec's (``core.parse.resolved_lets``)."""


def task_view(ex: Executor) -> TaskView:
    """The TaskView of an executor's current task (call it with the lock that guards ``ex`` held)."""
    props = tuple((name, p.function.formula) for name, p in ex.props.items())
    return TaskView(ex.spec, ex.spec_text, props, MappingProxyType(resolved_lets(ex.spec, ex.vocab)))


@dataclass(frozen=True)
class WorldEvent:
    t: float
    text: str


class Session:
    """A running scenario: ``step``, ``event``, ``modify``, ``move``, ``reset``, ``telemetry``."""

    def __init__(
        self,
        scenario: Scenario,
        spec_text: str | None = None,
        dt: float = 0.05,
        *,
        options: ExecutorOptions | None = None,
        log=None,
        accel_limit: bool = False,
        record: bool = False,
        predict: str = "off",
        predictor_config: PredictorConfig | None = None,
        predict_period_s: float = PREDICT_PERIOD_S,
        backend: str | None = None,
    ):
        scenario = scenario.with_backend(backend)  # None: the scenario's (pymunk unless it names another)
        if spec_text is not None:
            scenario = scenario.with_spec(spec_text)
        if scenario.spec_text is None:
            raise RetaskError(f"{scenario.path}: the scenario has no spec; pass one (spec_text / --spec)")
        if not (isinstance(dt, (int, float)) and math.isfinite(dt) and 0 < dt <= 1.0):
            raise RetaskError(f"dt must be in (0, 1] seconds, got {dt!r}")
        self.scenario = scenario
        self.dt = float(dt)
        self.options = options or ExecutorOptions()
        self.model = StretchModel(scenario.limits)
        self.log = log
        if log is not None:  # each rotated file starts with a /run of its own (sim2d.task.mcap_log, issue 19 §3)
            log.part_records = self._part_records
        self._scene: FoxgloveScene | None = None  # the log's 3-D scene for Foxglove, made with the log
        self.accel_limit = accel_limit
        self.record = record
        if predict not in PREDICT_MODES:
            raise RetaskError(f"predict must be one of {', '.join(PREDICT_MODES)}, got {predict!r}")
        self.predict_mode = predict
        self.predict_period_s = float(predict_period_s)
        self._predictor_config = predictor_config
        self._lock = threading.RLock()
        self.run_stop = RunStop()  # outlives reset(): an engaged run-stop stays engaged until released
        self._run_stop_logged = 0
        self._pred_wake = threading.Event()
        self._pred_lock = threading.Lock()  # one background/in-line forecast at a time
        self._pred_cancels: set[threading.Event] = set()  # one per forecast in progress (refresh or Validate)
        self._pred_guard = threading.Lock()  # guards only that set, for a few instructions
        self._start()
        self._pred_thread: threading.Thread | None = None
        self.foreground = Foreground()
        """Latency-critical work (the API's telemetry push) marks itself busy here; the background predictor
        pauses between rollout steps meanwhile (sim2d.task.foreground: why)."""
        if predict == "thread":
            self._pred_thread = threading.Thread(target=_predict_loop, args=(weakref.ref(self), self._pred_wake),
                                                 name="retask-predictor", daemon=True)
            self._pred_thread.start()

    # ------------------------------------------------------------ set-up

    def _start(self) -> None:
        sc = self.scenario
        vocab = sc.vocabulary
        spec = parse(sc.spec_text, vocab, source=sc.spec_path or f"{sc.path}:spec")
        world = sc.world(self.dt, accel_limit=self.accel_limit, halt=self.run_stop.event)
        ex = Executor(spec, vocab, self.model, self.options, t0=0.0)
        layout = [None] * vocab.env_size
        for ent, attrs in vocab.entities:
            for a in attrs:
                layout[vocab.env_index(ent, a)] = (ent, a)
        self.world: RobotBackend = world
        """The thing that moves (sim2d.robot.interface): every call above goes through its protocol."""
        self.executor = ex
        self.task = task_view(ex)
        """The running task for readers without the lock (see TaskView); replaced at every modification."""
        self._env = np.zeros(vocab.env_size)
        self._fill = world.env_filler(layout)
        self._latched: set[str] = set()
        self._pulses: set[str] = set()
        # bounded: a console runs for days; the MCAP log keeps everything
        self.event_log: list[dict] = BoundedList(LOG_LIMIT)
        self.moves: list[dict] = BoundedList(LOG_LIMIT)
        self.world_events: list[WorldEvent] = BoundedList(LOG_LIMIT)
        self.world_warnings: list[dict] = BoundedList(LOG_LIMIT)
        """Warnings about the world's outcome (``grasp-empty``), beside the executor's."""
        self.modifications: list[dict] = BoundedList(LOG_LIMIT)
        self._mod_n = 0  # modifications applied since the start (the records' "n": a trimmed list keeps them)
        self.feedback: list[dict] = BoundedList(LOG_LIMIT)
        self.last: StepResult | None = None
        self.last_u = np.zeros(6)
        self.stopped: str | None = None
        self.steps = 0
        self._step_ms: deque[float] = deque(maxlen=200_000)
        self._exec_ms: deque[float] = deque(maxlen=200_000)
        self._warn_keys: set[tuple] = set()
        self._rec_t: list[float] = []
        self._rec_x: list[np.ndarray] = []
        self._rec_env: list[np.ndarray] = []
        self._rec_events: list[frozenset[str]] = []
        self._run_record = {
            "scenario": sc.name, "path": sc.path, "spec": sc.spec_text, "spec_source": sc.spec_path,
            "vocabulary": vocab.to_dict(), "dt": self.dt, "backend": world.name,
        }
        self._log("/run", world.t, self._run_record)
        box = state_box(self.model.limits, world.arena)
        ex.set_state_box(box)  # safety first (core.invariants) over the robot's limits and the arena
        self.predictor = Predictor(box, kinematic_advance(self.model.limits, box), self._predictor_config,
                                   LIMIT_WORDS, self._grasp_model)
        self.forecast_: Forecast | None = None
        self._pred_t = -math.inf
        self._pred_steps = -1
        self._pred_dirty = True
        self._pred_wake.set()

    # ------------------------------------------------------------ properties

    @property
    def t(self) -> float:
        return self.world.t

    @property
    def lock(self) -> threading.RLock:
        return self._lock

    # ------------------------------------------------------------ the loop

    def step(self, n: int = 1) -> StepResult:
        """Advance n control steps (controller + physics). Returns the last StepResult.

        An engaged run-stop ends the batch at the next step boundary (the result is the last step done);
        with no step done it is a ``state`` error.
        """
        if not isinstance(n, int) or isinstance(n, bool) or n < 1:
            raise RetaskError(f"step count must be a positive integer, got {n!r}")
        with self._lock:
            r = None
            for _ in range(n):
                if self.run_stop.engaged:
                    break
                r = self._step_once()
            self._note_run_stop()
            if r is None:
                raise RetaskError(f"run-stop engaged ({self.run_stop.reason}); release it first", kind="state")
            return r

    def _step_once(self) -> StepResult:
        if self.stopped is not None:
            raise RetaskError(f"run-stopped: {self.stopped} (reset the session)", kind="runstop")
        w = self.world
        if self.predict_mode == "sync" and (self._pred_dirty or w.t - self._pred_t >= self.predict_period_s - 1e-9):
            try:  # before the step: its warnings already reflect the latest event, edit or move
                self.refresh_forecast()
            except Exception as e:  # noqa: BLE001 - a failed look-ahead must not stop the robot's loop
                self._predictor_failed(e)
        t0 = time.perf_counter()
        t = w.t
        x = w.state()
        env = self._fill(self._env)
        events = self._latched | self._pulses if self._pulses else self._latched
        try:
            r = self.executor.step(t, x, env, events)
            t1 = time.perf_counter()
            # the logged sample is what the executor saw at t: robot state and world before the step
            sample = self._sample(x, events) if self.log is not None else None
            w.step(r.u)
        except RetaskError as e:
            if e.kind == "runstop":
                self.stopped = e.message
                self._log("/warning", t, {"kind": "runstop", "prop": None, "text": e.message, "suggestion": None})
                self._sync_log()
            raise
        t2 = time.perf_counter()
        if self.record:
            self._rec_t.append(t)
            self._rec_x.append(x)
            self._rec_env.append(env.copy())
            self._rec_events.append(frozenset(events))
        self._pulses.clear()
        self.steps += 1
        self.last = r
        self.last_u = r.u
        self._exec_ms.append((t1 - t0) * 1e3)
        self._step_ms.append((t2 - t0) * 1e3)
        if w.last_event is not None:
            self.world_events.append(WorldEvent(w.t, w.last_event))
            self._log("/world", w.t, {"text": w.last_event})
            if w.last_event.startswith("grasp-empty"):
                wr = {"t": w.t, "kind": "grasp-empty", "prop": None, "text": w.last_event, "suggestion": None,
                      "raised_at": w.t}
                self.world_warnings.append(wr)
                self._log("/warning", w.t, wr)
        if self.log is not None:
            self._log_step(t, sample, r)
        return r

    def _sample(self, x: np.ndarray, events) -> dict:
        """The ``/state`` payload at one instant: the state x the executor stepped on and the world then."""
        ents = self.world.entities_
        tip = tip_position(x)
        return {
            "state": {n: float(v) for n, v in zip(STATE_NAMES, x, strict=True)},
            "tip": {"x": tip[0], "y": tip[1], "z": tip[2]},
            "entities": {n: [e.x, e.y, e.z] for n, e in ents.items()},
            "events": sorted(events),
            "held": self.world.held,
            "placed_on": {n: e.placed_on for n, e in ents.items() if e.placed_on is not None},
            "contacts": dict(self.world.contacts),
        }

    def _log_step(self, t: float, sample: dict, r: StepResult) -> None:
        log = self.log
        log.write("/state", t, sample)
        v, om = self.world.unicycle()
        log.write(
            "/control",
            t,
            {
                "u": {n: float(val) for n, val in zip(CONTROL_NAMES, self.world.commanded(), strict=True)},
                "v": v,
                "w": om,
                "followed": r.followed,
                "qp_status": r.qp_status,
                "step_ms": r.step_ms,
                "satisfied_so_far": r.satisfied_so_far,
            },
        )
        # Why "inactive" too: a replay's Phases need every proposition's state (waiting, armed, met), and
        # the active ones alone left every phase "waiting · not armed" at any replayed time (issue 21 §4)
        log.write("/obligations", t, {"active": [jsonable(p.to_dict()) for p in r.active],
                                      "inactive": [jsonable(p.to_dict()) for p in r.props if not p.active]})
        keys = set()
        for wn in r.warnings:
            key = (wn.kind, wn.prop, wn.t)
            keys.add(key)
            if key not in self._warn_keys:
                log.write("/warning", wn.t, warning_record(wn, t))
        self._warn_keys = keys
        if not getattr(log, "writes_scene", True):
            return
        if self._scene is None or self._scene.log is not log:
            self._scene = FoxgloveScene(log, self.scenario)
        self._scene.write(self.world, r, self.executor.spec)

    def _note_run_stop(self) -> None:
        """Log an engaged run-stop once, at the first step boundary after it (the latch itself takes no lock)."""
        rs = self.run_stop
        gen = rs.generation
        if rs.engaged and gen != self._run_stop_logged:
            self._run_stop_logged = gen
            text = rs.reason or "run-stop"
            self._log("/warning", self.world.t, {"kind": "runstop", "prop": None, "text": text, "suggestion": None})

    def _part_records(self) -> list[tuple[str, float, dict]]:
        """A rotated log file's first record: this run's /run with the spec running now, so that the file
        judges (sim2d.task.monitor) and replays alone, from its start. Called by the log while it writes."""
        return [("/run", self.world.t, jsonable(dict(self._run_record, spec=self.executor.spec_text)))]

    def _log(self, topic: str, t: float, payload: dict) -> None:
        if self.log is not None:
            self.log.write(topic, t, jsonable(payload))

    def _sync_log(self) -> None:
        """Records so far on disk (fsync) before anyone hears of them: called under the session lock, so
        neither the caller's return nor the next control step's telemetry can announce them earlier."""
        if self.log is not None:
            self.log.sync()

    # ------------------------------------------------------------ operator actions

    def event(self, name: str, value: bool | None = None) -> None:
        """``value=None``: pulse (true for exactly the next control step); True/False: latch on/off."""
        if not isinstance(name, str) or not _EVENT.match(name):
            raise RetaskError(f"event names are identifiers, got {name!r}")
        if value is not None and not isinstance(value, bool):
            raise RetaskError(f"event value must be true, false or absent (pulse), got {value!r}")
        with self._lock:
            known = set(self.scenario.events) | set(self.executor.events)
            if name not in known:
                raise RetaskError(
                    f"unknown event {name!r} (the scenario and the running spec know: "
                    f"{', '.join(sorted(known)) or 'none'})"
                )
            if value is None:
                self._pulses.add(name)
            elif value:
                self._latched.add(name)
            else:
                self._latched.discard(name)
                self._pulses.discard(name)
            rec = {"t": self.world.t, "name": name, "value": value}
            self._mark_dirty()
            self.event_log.append(rec)
            self._log("/event", self.world.t, rec)

    def modify(self, text: str, dry_run: bool = False, *, replace_spec: bool = False, author: str | None = None,
               give_way: tuple[str, ...] | list[str] = ()):
        """Change the running spec (full Ψ_new, or ``& Ψ'`` / ``| Ψ'``). Spot runs outside the lock.

        Raises SpecError (bad text) or RetaskError; then nothing changes. Returns the ModifyResult. The
        record of an applied one (``modifications``, the log's ``/modification``) carries its number ``n``
        in this run (1 = the first since the start or a reset), ``author`` (who sent it, if told) and
        findMods' ``mods``. ``give_way``: proposition names (or texts) of invariants the operator lets give
        way where the modification makes holding invariants clash (core.invariants); without it such a
        modification is refused (kind ``conflict``). Neither waits behind a prediction in progress: that is
        cancelled (the last forecast stays in force until the next).
        """
        if not isinstance(text, str):
            raise RetaskError("a modification must be spec text")
        if isinstance(give_way, str) or not all(isinstance(g, str) for g in give_way):
            raise RetaskError("give_way must be a list of proposition names or texts", kind="bad_request")
        give_way = tuple(give_way)
        self._cancel_predictions()
        for _ in range(_STALE_RETRIES):
            with self._lock:
                ex = self.executor
            if dry_run:
                pm = ex.prepare(text, replace_spec=replace_spec)  # once: the dry run and the look-ahead share it
                res = ex.dry_run(pm, give_way=give_way)
                return replace(res, feedback=res.feedback + (self._feasibility(ex, pm, give_way),))
            pm = ex.prepare(text, replace_spec=replace_spec)
            with self._lock:
                if self.executor is not ex:
                    raise RetaskError("the session was reset while the modification was prepared; submit it again")
                try:
                    res = ex.apply(pm, self.world.t, give_way)
                except RetaskError as e:
                    if e.kind == "stale":
                        continue
                    raise
                self.task = task_view(ex)
                self._record_mod(text, res, author)
                self._mark_dirty()
                return res
        raise RetaskError("the running spec kept changing while this modification was prepared", kind="stale")

    def _record_mod(self, text: str, res, author: str | None) -> None:
        t = self.world.t
        d = jsonable(res.to_dict())
        self._mod_n += 1
        rec = {
            "t": t,
            "n": self._mod_n,
            "text": text,
            "ok": res.ok,
            "kinds": list(res.kinds),
            "ms": d["ms"],
            "feedback": d["feedback"],
            "mods": d.get("mods"),
            "author": author,
            "spec": res.spec_text,
        }
        self.modifications.append(rec)
        self._log("/modification", t, rec)
        for fb in d["feedback"]:
            f = {"t": t, **fb}
            self.feedback.append(f)
            self._log("/feedback", t, f)
        self._sync_log()  # an accepted modification is on disk before modify() returns

    # ------------------------------------------------------------ the predictor (core.predict)

    def close(self, timeout_s: float = CLOSE_TIMEOUT_S) -> None:
        """Stop the background predictor: its forecast in progress is cancelled (it ends at its next rollout
        step) and waited for, at most ``timeout_s`` (a thread still inside OSQP while the interpreter exits
        aborts the process)."""
        self.predict_mode = "off"
        self._cancel_predictions()
        self._pred_wake.set()
        th, self._pred_thread = self._pred_thread, None
        if th is not None and th is not threading.current_thread():
            th.join(timeout_s)

    def _cancel_predictions(self) -> None:
        """End every forecast in progress at its next rollout step (a modification, a Validate, close)."""
        with self._pred_guard:
            for ev in self._pred_cancels:
                ev.set()

    def _forecast(self, c, t, x, env, events, edited: bool = False):
        """One forecast on clone ``c`` (``edited``: Validate's feasibility on an edited clone), cancellable.
        On the background predictor's thread it yields to foreground work (``self.foreground``) between its
        steps; anywhere else (Validate, ``sync`` mode on the control loop) someone waits on it: no pauses."""
        ev = threading.Event()
        with self._pred_guard:
            self._pred_cancels.add(ev)
        try:
            if edited:
                return feasibility(self.predictor, c, t, x, env, events, ev)
            background = self._pred_thread is not None and threading.current_thread() is self._pred_thread
            return self.predictor.forecast(c, t, x, env, events, ev, pace=self.foreground.pause if background
                                           else None)
        finally:
            with self._pred_guard:
                self._pred_cancels.discard(ev)

    def _mark_dirty(self) -> None:
        self._pred_dirty = True
        self._pred_wake.set()

    def _grasp_model(self):
        """The world's grasp rules over the env vector, from who holds what now (for one rollout)."""
        vocab = self.scenario.vocabulary
        idx = {n: tuple(vocab.env_index(n, a) for a in ("x", "y", "z")) for n, attrs in vocab.entities
               if {"x", "y", "z"} <= set(attrs)}
        ents = self.world.entities_
        objects = {n: i for n, i in idx.items() if n in ents and ents[n].kind == "object"}
        depots = {n: (*i, ents[n].radius) for n, i in idx.items() if n in ents and ents[n].kind == "depot"}
        held = self.world.held if self.world.held in objects else None
        return grasp_stepper(self.model.limits, objects, depots, held)

    def _predict_inputs(self, ex: Executor | None = None) -> tuple:
        """(executor, clone, t, x, env, events) taken together under the lock: what the next step would see."""
        with self._lock:
            ex = self.executor if ex is None else ex
            return (ex, ex.clone(), self.world.t, self.world.state(), self._fill(self._env).copy(),
                    frozenset(self._latched | self._pulses))

    def refresh_forecast(self) -> Forecast | None:
        """Roll the closed loop forward from now and hand the forecast to the executor. The rollout runs
        outside the session lock (in ``thread`` mode the control loop keeps stepping); the result is
        dropped if the spec changed meanwhile."""
        with self._pred_lock:
            ex, c, t, x, env, events = self._predict_inputs()
            self._pred_dirty = False
            self._pred_t, self._pred_steps = t, self.steps
            fc = self._forecast(c, t, x, env, events)
            with self._lock:
                if self.executor is not ex or ex.version != fc.version:
                    self._pred_dirty = True
                    return None
                ex.adopt_forecast(fc)  # the executor owns what it gives up
                self.forecast_ = fc  # its warnings reach the log through /warning, like every warning
            return fc

    def _predictor_failed(self, e: Exception) -> None:
        self._pred_dirty = False
        t = self.world.t
        self._log("/warning", t, {"kind": "predictor", "prop": None, "suggestion": None, "t": t, "raised_at": t,
                                  "text": f"prediction failed: {type(e).__name__}: {e}"})

    def _feasibility(self, ex: Executor, pm, give_way: tuple[str, ...] = ()) -> Feedback:
        """Validate's look-ahead: the predictor on a copy of the task with the prepared edit applied. It waits
        for no background forecast (that one is cancelled) and is bounded by the predictor's work budget."""
        _, c, t, x, env, events = self._predict_inputs(ex)
        try:
            c.apply(pm, t, give_way)
            ok, msg, fix = self._forecast(c, t, x, env, events, edited=True)
        except RetaskError as e:  # e.g. the copy was modified meanwhile, or its state left the model
            return Feedback("feasibility", f"feasibility not checked: {e.message}")
        return Feedback("feasible" if ok else "infeasible", msg, fix)

    def move(self, entity: str, x: float, y: float) -> None:
        with self._lock:
            self.world.move(entity, x, y)
            self.executor.recheck()  # what gives way to an invariant may change with where things are
            rec = {"t": self.world.t, "entity": entity, "x": float(x), "y": float(y)}
            self._mark_dirty()
            self.moves.append(rec)
            self._log("/move", self.world.t, rec)

    def set_speed(self, scale: float) -> float:
        """The operator's speed limit: a fraction (0.1–1) of the velocity bounds the QP may use. Kept in the
        session's options, so a reset keeps it (a lowered limit is a safety choice, not task state)."""
        with self._lock:
            self.executor.set_speed_scale(scale)  # validates
            self.options = replace(self.options, speed_scale=self.executor.speed_scale)
            rec = {"t": self.world.t, "speed_scale": self.options.speed_scale}
            self._log("/speed", self.world.t, rec)
            return self.options.speed_scale

    def reset(self) -> None:
        """Back to the scenario's start and the session's starting spec; events, history cleared."""
        with self._lock:
            self._start()

    # ------------------------------------------------------------ reporting

    def trace(self):
        """The recorded run (``record=True``) as a ``sim2d.task.monitor.Trace``: what the executor observed."""
        with self._lock:
            if not self.record:
                raise RetaskError("this session does not record its trace (Session(..., record=True))")
            if not self._rec_t:
                raise RetaskError("nothing recorded yet")
            vocab = self.scenario.vocabulary
            env = np.array(self._rec_env)
            ents = {name: {a: env[:, vocab.env_index(name, a)] for a in attrs} for name, attrs in vocab.entities}
            names = sorted({e for ev in self._rec_events for e in ev})
            events = {e: np.fromiter((e in ev for ev in self._rec_events), bool, len(self._rec_events)) for e in names}
            return Trace(np.array(self._rec_t), np.array(self._rec_x), STATE_NAMES, ents, events)

    def step_stats(self) -> dict:
        with self._lock:
            return {"step": _stats(self._step_ms), "executor": _stats(self._exec_ms)}

    def telemetry(self) -> dict:
        """Everything a console needs, JSON-able."""
        with self._lock:
            self._note_run_stop()
            w = self.world
            ex = self.executor
            x = w.state()
            tip = w.tip()
            r = self.last
            v, om = w.unicycle()
            snap = ex.snapshot()
            placed = {n: e.placed_on for n, e in w.entities_.items() if e.placed_on is not None}
            out = {
                "t": w.t,
                "dt": self.dt,
                "steps": self.steps,
                "scenario": self.scenario.name,
                "state": {n: float(val) for n, val in zip(STATE_NAMES, x, strict=True)},
                "tip": {"x": tip[0], "y": tip[1], "z": tip[2]},
                "u": {n: float(val) for n, val in zip(CONTROL_NAMES, w.commanded(), strict=True)},
                "base": {"v": v, "w": om, "wheels": list(w.wheel_speeds())},
                "entities": w.entities(),
                "arena": list(w.arena),
                "spec": ex.spec_text,
                "events": {
                    "declared": sorted(set(self.scenario.events) | set(ex.events)),
                    "latched": sorted(self._latched),
                    "pending": sorted(self._pulses),
                },
                "active": [p.to_dict() for p in r.active] if r else [],
                "props": [p.to_dict() for p in r.props] if r else [],
                "warnings": ([wn.to_dict() for wn in r.warnings] if r else [])
                + [wr for wr in self.world_warnings[-5:] if w.t - wr["t"] <= WORLD_WARNING_S],
                "outcome": outcome(w),
                "barriers": [b.to_dict() for b in getattr(r, "barriers", ())] if r else [],
                "followed": r.followed if r else 0,
                "qp_status": r.qp_status if r else None,
                "satisfied_so_far": r.satisfied_so_far if r else True,
                "feedback": self.feedback[-10:],
                "last_modification": self.modifications[-1] if self.modifications else None,
                "history": self.modifications[-50:],
                "automata": snap.get("automata", []),
                "run_scores": snap.get("run_scores", []),
                # a recent window: telemetry runs at 20 Hz under the lock, and all of a long run is 200 000
                # samples (step_stats() has those for the runner's summary)
                "step_ms": _stats(_recent(self._step_ms)),
                "executor_ms": _stats(_recent(self._exec_ms)),
                "held": w.held,
                "placed_on": placed,
                "contacts": dict(w.contacts),
                "world_events": [{"t": e.t, "text": e.text} for e in self.world_events[-20:]],
                "forecast": self.forecast_.to_dict() if self.forecast_ is not None else None,
                "stopped": self.stopped,
                "speed_scale": self.options.speed_scale,
                "log": self.log.status() if self.log is not None else None,
                "run_stop": self.run_stop.reason if self.run_stop.engaged else None,
            }
            return jsonable(out)


def warning_record(wn, t_step: float) -> dict:
    """A warning as the log and the run summary carry it: ``t`` is when its condition began (the console's
    "since t = ..."), ``raised_at`` the control step that first reported it."""
    return jsonable(wn.to_dict() | {"t": wn.t, "raised_at": t_step})


WORLD_WARNING_S = 10.0
"""How long telemetry shows a world warning (the run summary and the log keep all of them)."""


def outcome(world) -> dict:
    """The world's outcome beside the STL verdict: what is held, what was placed where, in words."""
    placed = {n: e.placed_on for n, e in world.entities_.items() if e.placed_on is not None}
    parts = [f"{n} on {p}" for n, p in sorted(placed.items())]
    if world.held:
        parts.insert(0, f"holding {world.held}")
    return {"held": world.held, "placed_on": placed, "text": ", ".join(parts) or "nothing grasped or placed"}


class RunStop:
    """The run-stop latch: engaged from any thread at once, released only by an explicit ``release``.

    Why its own object and lock: RUN-STOP must never wait behind a control step, a modification, the
    session lock or a worker pool. ``engage`` sets a ``threading.Event`` that the World polls at every
    physics substep (u = 0 while set) and that ``Session.step`` checks between steps; ``_guard`` only
    protects the reason and the generation counter for a few instructions and is never held while waiting.
    """

    def __init__(self) -> None:
        self.event = threading.Event()
        self._guard = threading.Lock()
        self.reason: str | None = None
        self.generation = 0  # engagements so far
        self.engaged_at: float | None = None  # time.monotonic() of the current engagement

    @property
    def engaged(self) -> bool:
        return self.event.is_set()

    def engage(self, reason: str) -> bool:
        """Stop now; True if this call engaged it (the first reason of an engagement is kept)."""
        with self._guard:
            if self.event.is_set():
                return False
            self.reason = str(reason)
            self.generation += 1
            self.engaged_at = time.monotonic()
            self.event.set()
            return True

    def release(self) -> bool:
        """The operator's explicit decision to move again; True if it was engaged."""
        with self._guard:
            was = self.event.is_set()
            self.event.clear()
            self.reason = None
            self.engaged_at = None
            return was


LOG_LIMIT = 10_000
"""Most recent entries the Session keeps of each of its event/move/modification/feedback lists."""


def _predict_loop(ref: weakref.ref, wake: threading.Event) -> None:
    """The background predictor: refresh about once a second while the session steps, and right after
    every event, modification, move and reset; ends with the session (a weak reference)."""
    while True:
        s = ref()
        period = PREDICT_PERIOD_S if s is None else s.predict_period_s
        del s
        wake.wait(period)
        wake.clear()
        s = ref()
        if s is None or s.predict_mode != "thread":
            return
        try:
            if s._pred_dirty or s.steps != s._pred_steps:
                s.refresh_forecast()
        except Exception as e:  # noqa: BLE001 - a failed forecast must not end the predictor
            s._predictor_failed(e)
        del s


class BoundedList(list):
    """A list that forgets its oldest entries beyond ``cap`` (trimmed in chunks, so append stays O(1))."""

    def __init__(self, cap: int):
        super().__init__()
        self.cap = cap

    def append(self, item) -> None:  # type: ignore[override]
        super().append(item)
        if len(self) > self.cap + self.cap // 4:
            del self[: len(self) - self.cap]


TELEMETRY_WINDOW = 2000
"""Control steps (100 s at 20 Hz) that telemetry's step-time statistics cover."""


def _recent(values: deque) -> list[float]:
    return list(itertools.islice(reversed(values), TELEMETRY_WINDOW))[::-1]  # O(window), not O(len)


def _stats(values) -> dict:
    n = len(values)
    if n == 0:
        return {"n": 0, "last": None, "mean": None, "median": None, "p99": None, "max": None}
    a = np.fromiter(values, float, n)
    return {
        "n": n,
        "last": float(a[-1]),
        "mean": float(a.mean()),
        "median": float(np.median(a)),
        "p99": float(np.percentile(a, 99)),
        "max": float(a.max()),
    }
