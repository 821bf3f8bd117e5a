"""One command to a controller as a Zenoh query, recorded, and its acknowledgement awaited.

The command row is written before the query goes out and the ack row when it comes back, so
that the audit log shows every command a controller may have executed. Whatever goes wrong
(timeout, error reply, malformed or mismatched ack, an abort while waiting) is recorded as a
fault and raised as :class:`~robot_bridge.errors.CycleStoppedError`: the sequence stops.
"""

from __future__ import annotations

import queue
import time
from collections.abc import Callable
from typing import Any

from robot_bridge.audit import AuditLog
from robot_bridge.errors import CycleStoppedError, MessageError
from robot_bridge.protocol.messages import Ack, Message, decode


def ask(
    zenoh_session: Any,
    audit: AuditLog,
    key: str,
    msg: Message,
    timeout: float,
    who: str,
    plan_id: str,
    session: str,
    abort_reason: Callable[[], str] | None = None,
) -> Ack:
    """Send ``msg`` on ``key`` and wait up to ``timeout`` seconds for the ``who`` controller's
    ack; ``session`` is the operator session recorded with it. ``abort_reason`` (None: never)
    is polled while waiting: a non-empty reason gives up at once (e-stop, lost controller)."""
    cid = msg.id  # type: ignore[attr-defined]
    audit.append(
        "command",
        {"key": key, "message": msg.to_dict()},
        plan_id=plan_id,
        command_id=cid,
        session=session,
    )

    def fault(what: str, why: str) -> CycleStoppedError:
        audit.append(
            "fault",
            {"what": what, "key": key, "reason": why},
            plan_id=plan_id,
            command_id=cid,
            session=session,
        )
        return CycleStoppedError(why)

    def timed_out() -> CycleStoppedError:
        return fault("timeout", f"{who} controller did not answer within {timeout:.1f} s")

    import zenoh

    replies: queue.Queue[Any] = queue.Queue()
    # A plain callable would run in a Python thread that zenoh-python starts for each get: the
    # start and the GIL hand-offs cost 0.3 ms at the median and up to 4 ms. ``put`` is quick
    # enough to run in Zenoh's own receiving thread.
    handler = zenoh.handlers.Callback(replies.put, indirect=False)
    zenoh_session.get(key, handler, payload=msg.to_json(), timeout=timeout)
    end = time.monotonic() + timeout
    while True:
        if abort_reason is not None:
            reason = abort_reason()
            if reason:
                raise fault("aborted while waiting", reason)
        try:
            reply = replies.get(timeout=0.005)
        except queue.Empty:
            if time.monotonic() > end:
                raise timed_out() from None
            continue
        if reply is None:
            continue
        ok = getattr(reply, "ok", None)
        if ok is None:
            err = reply.err.payload.to_string()
            if err == "Timeout":  # Zenoh's own answer when the query timed out
                raise timed_out()
            raise fault("error reply", f"{who} controller error reply: {err}")
        try:
            ack = decode(ok.payload.to_bytes(), Ack)
        except MessageError as exc:
            raise fault("malformed ack", f"{who} controller sent a malformed reply: {exc}") from exc
        # Synced with the next command row or the cycle's end row (write-ahead queue).
        audit.append(
            "ack", ack.to_dict(), plan_id=plan_id, command_id=cid, session=session, sync=False
        )
        if ack.id != cid:
            raise CycleStoppedError(
                f"{who} controller answered command {ack.id!r}, expected {cid!r}"
            )
        return ack
