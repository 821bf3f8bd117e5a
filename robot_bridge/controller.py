"""What every controller shares: a queryable that validates commands, answers malformed ones
with an error reply, never executes a command id twice, and a liveliness token."""

from __future__ import annotations

import queue
import threading
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from robot_bridge.errors import MessageError
from robot_bridge.messages import Ack, Message, command_id_of, decode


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
    ) -> None:
        self.session = session
        self.kind = kind
        self.execute = execute
        self.urgent = urgent
        self.faults = faults
        self.limits = limits or {}
        self.record: OrderedDict[str, Ack] = OrderedDict()
        self.record_size = record_size
        self._queue: queue.Queue[Any] = queue.Queue()
        self._lock = threading.Lock()
        self._closed = threading.Event()
        self.queryable = session.declare_queryable(key, self._on_query)
        self._worker = threading.Thread(target=self._run, name=f"ctl {key}", daemon=True)
        self._worker.start()

    def _on_query(self, query: Any) -> None:
        raw = query.payload.to_bytes() if query.payload is not None else b""
        try:
            msg = decode(raw, self.kind, **self.limits)
        except MessageError as exc:
            self._reply(query, Ack(command_id_of(raw), False, "rejected", str(exc)))
            return
        with self._lock:
            done = self.record.get(msg.id)
        if done is not None:
            self._reply(query, _as_duplicate(done))
            return
        if self.urgent is not None:
            ack = self.urgent(msg)
            if ack is not None:
                self._remember(msg.id, ack)
                self._reply(query, ack)
                return
        self._queue.put((query, msg))

    def _run(self) -> None:
        while not self._closed.is_set():
            try:
                query, msg = self._queue.get(timeout=0.1)
            except queue.Empty:
                continue
            with self._lock:
                done = self.record.get(msg.id)
            if done is not None:  # a retry that arrived while the original was running
                self._reply(query, _as_duplicate(done))
                del query
                continue
            try:
                ack = self.execute(msg)
            except Exception as exc:  # a controller bug must still answer, never hang the cell
                ack = Ack(msg.id, False, "failed", f"controller error: {type(exc).__name__}: {exc}")
            self._remember(msg.id, ack)
            if not self._closed.is_set():
                self._reply(query, ack)
            # Zenoh finalises a query (and the asker's get completes) when it is dropped.
            del query

    def _remember(self, cid: str, ack: Ack) -> None:
        with self._lock:
            self.record[cid] = ack
            while len(self.record) > self.record_size:
                self.record.popitem(last=False)

    def _reply(self, query: Any, ack: Ack) -> None:
        if self.faults.delay_s > 0:
            self._closed.wait(self.faults.delay_s)
        if self.faults.drop_replies > 0:
            self.faults.drop_replies -= 1
            return
        try:
            query.reply(query.key_expr, ack.to_json())
        except Exception:  # the session closed under us (a simulated death): nothing to answer
            pass

    def close(self) -> None:
        self._closed.set()
        try:
            self.queryable.undeclare()
        except Exception:
            pass


def _as_duplicate(ack: Ack) -> Ack:
    return Ack(ack.id, ack.ok, ack.status, ack.reason, ack.state, True)
