"""What every controller shares: a queryable that validates commands, answers malformed ones
with an error reply, never executes a command id twice (a durable record,
:mod:`robot_bridge.controllers.command_record`, also across restarts), and a liveliness token."""

from __future__ import annotations

import queue
import threading
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from robot_bridge.controllers.command_record import (
    DEFAULT_WINDOW_S,
    CommandRecord,
    record_path_for,
)
from robot_bridge.errors import MessageError
from robot_bridge.protocol.messages import Ack, Message, command_id_of, decode

#: How long ``close`` waits for the worker to finish the command in progress.
CLOSE_WAIT_S = 1.0


@dataclass
class Faults:
    """Fault switches of a simulated controller (mutable at run time, for tests).

    Attributes:
        delay_s: extra seconds before each reply.
        drop_replies: this many next replies are not sent (the command still runs).
        die_after_s: during the next command, the controller's session closes after this many
            seconds, as if the process died mid-command.
        leak_cup: this cup never builds vacuum (valve controller only).
    """

    delay_s: float = 0.0
    drop_replies: int = 0
    die_after_s: float | None = None
    leak_cup: int | None = None


class CommandServer:
    """Serve one command key: ``execute(msg) -> Ack`` runs in a worker thread, one at a time.

    ``urgent(msg)`` is called in Zenoh's callback thread before queueing and may answer at once
    (the arm's stop); it returns None to queue the command as usual.

    Every query is answered (unless a fault switch drops it): a command that does not decode,
    or anything that goes wrong before it runs, gets a ``rejected`` ack with the reason. Each
    command id is recorded as running in ``record_path`` (SQLite; by default
    :func:`~robot_bridge.controllers.command_record.record_path_for` of ``key``, under
    ``$MULTICUP_STATE_DIR``) before it executes, and its ack after; a repeat is answered from
    that record with ``duplicate`` true and never executed again. ``record_size`` is the
    number of acks cached in memory in front of the file. A command whose ``ts`` is more than
    ``record_window_s`` from this controller's clock is rejected, never executed (the record
    keeps ids that long: the cell config's ``[records] command_window_s``).
    """

    def __init__(
        self,
        session: Any,
        key: str,
        kind: type[Message],
        execute: Callable[[Any], Ack],
        faults: Faults,
        urgent: Callable[[Any], Ack | None] | None = None,
        limits: dict[str, int] | None = None,
        record_size: int = 10000,
        record_path: str | Path | None = None,
        record_window_s: float = DEFAULT_WINDOW_S,
    ) -> None:
        self.session = session
        self.key = key
        self.kind = kind
        self.execute = execute
        self.urgent = urgent
        self.faults = faults
        self.limits = limits or {}
        self.record = CommandRecord(
            record_path if record_path is not None else record_path_for(key),
            cache_size=record_size,
            window_s=record_window_s,
        )
        # (query, command, claimed here); None wakes the worker to stop.
        self._queue: queue.Queue[tuple[Any, Any, bool] | None] = queue.Queue()
        self._closed = threading.Event()
        self._worker = threading.Thread(target=self._run, name=f"ctl {key}", daemon=True)
        self._worker.start()
        self.queryable = session.declare_queryable(key, self._on_query)

    def _on_query(self, query: Any) -> None:
        raw = b""
        cid: str | None = None
        claimed = False
        try:
            raw = query.payload.to_bytes() if query.payload is not None else b""
            msg = decode(raw, self.kind, **self.limits)
            cid = msg.id
            claimed = self.record.claim(msg.id, getattr(msg, "ts", None))
            if not claimed:
                done = self.record.get(msg.id)
                if done is not None:
                    self._reply(query, _as_duplicate(done))
                else:  # a retry while the original is queued or running: answer after it
                    self._queue.put((query, msg, False))
                return
            ack = self.urgent(msg) if self.urgent is not None else None
            if ack is not None:
                self.record.put(msg.id, ack)
                self._reply(query, ack)
                return
            self._queue.put((query, msg, True))
        except Exception as exc:  # malformed, or anything else: still answered, never silent
            if cid is None:
                cid = command_id_of(raw)
            ack = Ack(cid, False, "rejected", _reason(exc))
            if claimed and cid is not None:
                # Claimed but not run: record the refusal, so that a repeat is not taken for
                # a command interrupted mid-way.
                try:
                    self.record.put(cid, ack)
                except Exception:
                    pass
            self._reply(query, ack)

    def _run(self) -> None:
        try:
            while not self._closed.is_set():
                item = self._queue.get()
                if item is None:
                    break
                query, msg, claimed = item
                if claimed:
                    self._execute(query, msg)
                else:
                    self._answer_repeat(query, msg)
                # Zenoh finalises a query (and the asker's get completes) when it is dropped.
                del query, item
        finally:
            # Commands still queued were claimed but never ran: their rows stay "running", so
            # a repeat after a restart is answered as interrupted and not executed.
            self.record.close()

    def _execute(self, query: Any, msg: Any) -> None:
        try:
            ack = self.execute(msg)
        except Exception as exc:  # a controller bug must still answer, never hang the cell
            ack = Ack(msg.id, False, "failed", _reason(exc))
        if self._closed.is_set():
            # Closed (or died) mid-command: as with a crashed process, the ack is neither
            # recorded nor sent, and the id stays "running": a repeat is never re-executed.
            return
        # Answer first, record after: the claim is already on disk, and the ack row is not
        # synced on its own anyway, so recording it first only delays the answer (0.2 ms at
        # the median). A repeat arriving meanwhile finds the id claimed here and waits in this
        # worker's queue behind the record. Should the record fail or the process die between
        # the two, the id stays "running" and a repeat is answered as interrupted, never run.
        self._reply(query, ack)
        try:
            self.record.put(msg.id, ack)
        except Exception:
            pass

    def _answer_repeat(self, query: Any, msg: Any) -> None:
        try:
            done = self.record.get(msg.id)
        except Exception as exc:
            done = Ack(msg.id, False, "rejected", _reason(exc))
        if done is None:  # the original was answered by ``urgent`` and has not been recorded
            done = Ack(
                msg.id,
                False,
                "rejected",
                f"command {msg.id!r} is still running; not executed again",
            )
        self._reply(query, _as_duplicate(done))

    def _reply(self, query: Any, ack: Ack) -> None:
        if self.faults.delay_s > 0:
            self._closed.wait(self.faults.delay_s)
        if self.faults.drop_replies > 0:
            self.faults.drop_replies -= 1
            return
        try:
            body = ack.to_json()
        except (TypeError, ValueError) as exc:  # a controller state that is not JSON
            why = f"controller error: ack not encodable: {exc}"
            body = Ack(ack.id, False, "failed", why).to_json()
        try:
            query.reply(query.key_expr, body)
        except Exception:  # the session closed under us (a simulated death): nothing to answer
            pass

    def close(self) -> None:
        """Stop serving: no more answers or records; the worker closes the record when the
        command in progress (if any) returns. Waits up to ``CLOSE_WAIT_S`` for that, unless
        called from the command itself (a simulated death)."""
        self._closed.set()
        self._queue.put(None)
        try:
            self.queryable.undeclare()
        except Exception:
            pass
        if threading.current_thread() is not self._worker:
            self._worker.join(timeout=CLOSE_WAIT_S)


def _reason(exc: BaseException) -> str:
    """Why a command was not done, short enough for a valid ack (readers refuse long ones)."""
    if isinstance(exc, MessageError):
        why = str(exc)
    else:
        why = f"controller error: {type(exc).__name__}: {exc}"
    return why if len(why) <= 500 else why[:497] + "..."


def _as_duplicate(ack: Ack) -> Ack:
    return Ack(ack.id, ack.ok, ack.status, ack.reason, ack.state, True)
