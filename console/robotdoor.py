"""The fleet robot's front door on Zenoh: the queries on ``retask/<fleet>/<robot>/cmd`` and ``.../stop``.

Every request is decoded by the command layer (``console.commands``, door ``ZENOH``) and run by its handler
on the robot (``RobotNode.op_*``) on the lane its declaration's ``via`` names (``commands.submit``, this
door's ``LANES``: everything on the query's own thread but ``Via.SLOW``, a modification — Spot can take
seconds — which goes to the modification worker, one thread in arrival order, so events, moves and pause
keep being served meanwhile). Its right is checked here (``authorise``: with a token, every operator op
needs it) and every failure is a reply — the robot carries on. One thread per queryable drains Zenoh's
channel (``drain``), so a run-stop on ``stop`` never queues behind a request on ``cmd``. A reply leaves on
this robot's own key, never the query's (``reply``).
"""

from __future__ import annotations

import concurrent.futures
import hmac
import logging
from collections.abc import Callable
from typing import Any

from console import commands, zlink
from console.commands import Right, Via
from console.wire import error_dict
from core.errors import RetaskError
from sim2d.task.jsonable import jsonable

log = logging.getLogger("retask.robot")


class RobotDoor:
    """Serves a robot's queries: ``serve_cmd``, ``serve_stop`` (on the queryables' threads), the worker."""

    def __init__(self, node: Any):
        self.node = node
        """The handlers' target (``console.robot.RobotNode``): its ``op_*``, ``loop``, ``robot``, ``fleet``,
        ``token``."""
        self._worker = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="retask-robot-modify")
        self.lanes = commands.Lanes(control=commands.INLINE, brief=commands.INLINE, slow=self._worker)
        """How this door's ops leave the query's thread: ``SLOW`` to the modification worker, the rest on it."""

    def close(self) -> None:
        """The worker takes no more requests; the one running finishes, those queued are cancelled."""
        self._worker.shutdown(wait=False, cancel_futures=True)

    def drain(self, qable: Any, fn: Callable[[Any], None]) -> None:
        """Serve one queryable's queries with ``fn`` until it is undeclared (a partition or close)."""
        while True:
            try:
                q = qable.recv()
            except Exception:  # undeclared (partition or close): this thread ends, rejoin starts a new one
                return
            try:
                fn(q)
            except Exception:
                log.exception("query handler failed")

    def reply(self, q: Any, op: Any, leaf: str, result: Any = None, error: BaseException | None = None) -> None:
        """Answer ``q`` on this robot's ``leaf`` key (``zlink.CMD`` or ``zlink.STOP``)."""
        node = self.node
        body: dict = {"robot": node.robot, "op": op if isinstance(op, str) else None}
        # Why this robot's own key, not the query's: a fleet-wide query (retask/<fleet>/*/stop) is answered
        # on retask/<fleet>/<me>/stop, the one key the access control lets only this robot reply on, and the
        # key a console reads the replier's name from
        own = zlink.key(node.fleet, node.robot, leaf)
        try:
            if error is None:
                body |= {"ok": True, "result": jsonable(result)}
                q.reply(own, zlink.encode(body))
            else:
                err = error_dict(error)
                if getattr(error, "field", None):
                    err["field"] = error.field  # type: ignore[attr-defined]
                body |= {"ok": False, "error": err}
                q.reply_err(zlink.encode(body))
        except Exception:
            log.exception("cannot send a reply")
        finally:
            q.drop()

    def serve_stop(self, q: Any) -> None:
        """RUN-STOP over Zenoh: the safe-direction act, so no token (with certificates, the access control
        lets only the fleet's consoles query ``stop``; releasing it, ``resume``, needs the operator's token).
        It stops even when the request is malformed: refusing a stop over a typo is the wrong way round."""
        bad: RetaskError | None = None
        try:
            msg = zlink.decode_request(q.payload)
        except RetaskError as e:
            msg, bad = {}, e
        msg.pop("token", None)  # an older console still sends it: not needed, never an error
        try:
            if bad is not None:
                raise bad
            req = commands.decode("run_stop", {k: v for k, v in msg.items() if k != "op"}, commands.ZENOH)
        except RetaskError as e:
            self.node.loop.run_stop("RUN-STOP (malformed request)")
            self.reply(q, "run_stop", zlink.STOP, error=e)
            return
        self.answer(q, "run_stop", zlink.STOP, commands.submit(self.node, req, self.lanes))

    def serve_cmd(self, q: Any) -> None:
        """A request on ``.../cmd``: decoded by the command layer, run on the lane of its ``via`` and
        answered when it is done (a ``SLOW`` one by the modification worker, the rest on this thread)."""
        op = None
        try:
            msg = zlink.decode_request(q.payload)
            op = msg.get("op")
            cmd = commands.command(op, commands.ZENOH)
            if cmd.safety and cmd.via is Via.NOW:  # RUN-STOP: its own key and thread, never behind a query here
                raise zlink.bad_field("op", f"{op} has its own key .../{zlink.STOP}")
            self.authorise(cmd, msg)
            req = commands.decode(op, {k: v for k, v in msg.items() if k != "op"}, commands.ZENOH)
            fut = commands.submit(self.node, req, self.lanes)  # a worker closed with the robot raises here
        except Exception as e:  # every failure is a reply; the robot carries on
            self.reply(q, op, zlink.CMD, error=e)
            return
        self.answer(q, cmd.name, zlink.CMD, fut)

    def answer(self, q: Any, op: str, leaf: str, fut: concurrent.futures.Future) -> None:
        """Reply to ``q`` with ``fut``'s outcome once it is done (now, if it ran on this thread)."""

        def done(f: concurrent.futures.Future) -> None:
            if f.cancelled():  # the robot is closing: the worker dropped it
                self.reply(q, op, leaf, error=RetaskError("the robot is shutting down", kind="state"))
            elif f.exception() is not None:
                self.reply(q, op, leaf, error=f.exception())
            else:
                self.reply(q, op, leaf, f.result())

        fut.add_done_callback(done)

    def authorise(self, cmd: commands.Command, msg: dict) -> None:
        """With a token, every operator op needs it (the consoles' API rule: the same rights whatever the way
        in); reading (info, status) does not, nor does RUN-STOP (its own key, ``Right.VIEWER``)."""
        given = msg.pop("token", None)
        token = self.node.token
        if token is None or cmd.right is not Right.OPERATOR:
            return
        if not isinstance(given, str) or not hmac.compare_digest(given.encode(), token.encode()):
            raise zlink.bad_field("token", f"{cmd.name} needs the operator token of this robot", "unauthorized")
