"""The planner as a service on the cell's Zenoh network: workers answer ``plan_request``
queries on ``multicup/<cell>/planner/plan`` with a ``plan_reply`` (the schema is in
:mod:`robot_bridge.plan_messages`, the shared request record in :mod:`robot_bridge.plan_record`;
their names are re-exported here).

Exactly once: a worker claims a request id in a record shared by the cell's workers (SQLite in
the state directory) before planning, and stores the reply; a repeat is answered from the
record (``"duplicate": true``), on any worker. A claim whose worker has lost its liveliness
token (``multicup/<cell>/alive/planner/<worker>``) is taken over, so a client that retries on a
timeout with the same id gets its plan from another worker. Routing, liveliness and timeouts
are Zenoh's own: every worker declares the shared queryable as complete (the router sends a
query to one of them) and its own ``multicup/<cell>/planner/plan/<worker>``, which
:class:`PlannerClient` uses to spread requests over the live workers it sees (liveliness) and
to fail over to the next one on a timeout.
"""

from __future__ import annotations

import json
import queue
import threading
import time
from pathlib import Path
from typing import Any

from robot_bridge.cell_config import CellConfig
from robot_bridge.errors import BridgeError, MessageError
from robot_bridge.frames import DepthFrame, FrameError, decode_frame, decode_header
from robot_bridge.keys import Keys
from robot_bridge.messages import new_id
from robot_bridge.plan_messages import (
    MAX_GRASPS,
    PlanRequest,
    UnknownFrameError,
    contact_rows,
    error_reply,
)
from robot_bridge.plan_record import PlanRecord, record_path
from robot_bridge.sqlite_store import undeclare_all
from robot_bridge.zenoh_session import open_session

__all__ = [
    "FRAMES_KEPT",
    "MAX_GRASPS",
    "PlanRecord",
    "PlanRequest",
    "PlannerClient",
    "PlannerWorker",
    "UnknownFrameError",
    "contact_rows",
    "error_reply",
    "record_path",
]

FRAMES_KEPT = 8
"""Frames a worker keeps per cell, newest last, for requests that name one."""
CONFIGS_KEPT = 32
"""Distinct validated config overrides a worker keeps (the oldest goes first)."""


class PlannerWorker:
    """One planner worker: a Zenoh client that keeps the newest frames of its cells and answers
    their plan requests, one at a time, in its own thread.

    ``cells``: the cell names it serves (default: ``cell.name``); one worker may serve several
    cells that share a router. Workers that serve the same cells share one request record.
    """

    def __init__(
        self,
        cell: CellConfig,
        name: str,
        record: str | Path | None = None,
        wait_s: float = 30.0,
        cells: list[str] | None = None,
    ) -> None:
        self.cell = cell
        self.name = name
        self.cells = list(cells or [cell.name])
        self.keys = Keys(self.cells[0])
        self.record = PlanRecord(record or record_path("+".join(sorted(self.cells))))
        self.wait_s = wait_s
        self.planned: list[str] = []  # request ids this worker answered itself (tests, stats)
        self._frames: dict[tuple[str, str], bytes] = {}
        self._order: dict[str, list[str]] = {c: [] for c in self.cells}
        self._lock = threading.Lock()
        self._ready: dict[str, tuple[str, DepthFrame, Any]] = {}  # cell: newest, decoded
        self._grippers: dict[str, Any] = {}
        self._configs: dict[str, Any] = {}
        self._queue: queue.Queue[Any] = queue.Queue()
        self._closed = threading.Event()
        self.session = open_session(cell.zenoh, "client")
        self._handles: list[Any] = []
        for c in self.cells:
            k = Keys(c)
            self._handles += [
                self.session.declare_subscriber(k.camera_depth, self._on_frame),
                self.session.declare_queryable(k.planner_plan, self._on_query, complete=True),
                self.session.declare_queryable(
                    f"{k.planner_plan}/{name}", self._on_query, complete=True
                ),
                self.session.liveliness().declare_token(k.alive_planner(name)),
            ]
        self._thread = threading.Thread(target=self._run, name=f"planner {name}", daemon=True)
        self._thread.start()

    @staticmethod
    def _cell_of(key_expr: Any) -> str:
        parts = str(key_expr).split("/")
        return parts[1] if len(parts) > 1 else ""

    # -- frames -----------------------------------------------------------------------------
    def _on_frame(self, sample: Any) -> None:
        cell = self._cell_of(sample.key_expr)
        raw = sample.payload.to_bytes()
        try:
            fid = decode_header(raw)["frame_id"]
        except FrameError:
            return  # a malformed frame is never planned on
        with self._lock:
            order = self._order.setdefault(cell, [])
            self._frames[(cell, fid)] = raw
            order.append(fid)
            while len(order) > FRAMES_KEPT:
                self._frames.pop((cell, order.pop(0)), None)
        # The newest frame is decoded now, while no request waits for it (0.7 ms of a live
        # request's round trip otherwise); older ones are decoded when asked for.
        try:
            from robot_bridge.frames import scene_from_frame

            frame = decode_frame(raw)
            ready = (fid, frame, scene_from_frame(frame))
        except Exception:  # the request that names it gets the error
            return
        with self._lock:
            self._ready[cell] = ready

    def latest(self, cell: str | None = None) -> str:
        """The newest frame id seen for ``cell`` (default: the first cell), "" when none."""
        with self._lock:
            order = self._order.get(cell or self.cells[0], [])
            return order[-1] if order else ""

    @property
    def latest_frame_id(self) -> str:
        return self.latest()

    def frame_bytes(self, frame_id: str, cell: str | None = None) -> bytes | None:
        with self._lock:
            return self._frames.get((cell or self.cells[0], frame_id))

    def _frame(self, cell: str, frame_id: str) -> tuple[DepthFrame, Any]:
        """The frame ``frame_id`` of ``cell`` ("latest": the newest) and its scene."""
        from robot_bridge.frames import scene_from_frame

        fid = self.latest(cell) if frame_id == "latest" else frame_id
        with self._lock:
            ready = self._ready.get(cell)
        if ready is not None and ready[0] == fid:
            return ready[1], ready[2]
        raw = self.frame_bytes(fid, cell)
        if raw is None:
            raise UnknownFrameError(
                f"frame {frame_id!r}: not seen by worker {self.name} (it keeps the last "
                f"{FRAMES_KEPT} frames of {Keys(cell).camera_depth}); send the frame along or "
                "ask for 'latest'"
            )
        frame = decode_frame(raw)
        return frame, scene_from_frame(frame)

    # -- requests ---------------------------------------------------------------------------
    def _on_query(self, query: Any) -> None:
        raw = query.payload.to_bytes() if query.payload is not None else b""
        att = query.attachment.to_bytes() if query.attachment is not None else None
        self._queue.put((query, raw, att, self._cell_of(query.key_expr)))

    def _run(self) -> None:
        while not self._closed.is_set():
            try:
                query, raw, att, cell = self._queue.get(timeout=0.1)
            except queue.Empty:
                continue
            try:
                text = self.answer_json(raw, att, cell)
            except Exception as exc:  # a worker bug still answers, never leaves a client hanging
                why = f"internal error: {type(exc).__name__}: {exc}"
                text = json.dumps(error_reply(None, why, self.name))
            if not self._closed.is_set():
                try:
                    query.reply(query.key_expr, text)
                except Exception:
                    pass
            del query

    def answer(
        self, raw: bytes, attachment: bytes | None = None, cell: str | None = None
    ) -> dict[str, Any]:
        """The reply to one request of ``cell`` (never raises for bad input)."""
        out: dict[str, Any] = json.loads(self.answer_json(raw, attachment, cell))
        return out

    def answer_json(
        self, raw: bytes, attachment: bytes | None = None, cell: str | None = None
    ) -> str:
        """:meth:`answer` as the JSON text that is sent; a plan's reply is serialised once,
        and the record stores that same text."""
        cell = cell or self.cells[0]
        try:
            req = PlanRequest.parse(raw)
        except MessageError as exc:
            from robot_bridge.messages import command_id_of

            return json.dumps(error_reply(command_id_of(raw), str(exc), self.name))
        end = time.monotonic() + self.wait_s
        while True:
            state, owner, stored = self.record.claim(req.id, self.name)
            if state == "done" and stored is not None:
                out: dict[str, Any] = json.loads(stored)
                out["duplicate"] = True
                return json.dumps(out, allow_nan=False)
            if state == "new" or owner == self.name:
                break
            if not self._alive(owner, cell) and self.record.take_over(req.id, owner, self.name):
                break
            if time.monotonic() > end:
                why = f"request {req.id!r} is still being planned by {owner}"
                return json.dumps(error_reply(req.id, why, self.name))
            time.sleep(0.02)
        text = json.dumps(self._plan(req, attachment, cell), allow_nan=False)
        self.record.finish(req.id, text)
        self.planned.append(req.id)
        return text

    def _alive(self, worker: str, cell: str) -> bool:
        try:
            replies = self.session.liveliness().get(Keys(cell).alive_planner(worker), timeout=0.5)
            return any(getattr(r, "ok", None) is not None for r in replies)
        except Exception:
            return False

    def _plan(self, req: PlanRequest, attachment: bytes | None, cell: str) -> dict[str, Any]:
        from planner import MulticupError, plan
        from robot_bridge.frames import scene_from_frame

        frame_id = req.frame_id
        try:
            if attachment:
                frame = decode_frame(attachment)
                scene = scene_from_frame(frame)
            else:
                frame, scene = self._frame(cell, req.frame_id)
            frame_id = frame.frame_id
            gripper = self._gripper(req.gripper)
            config = self._config(req.config)
            t0 = time.perf_counter()
            result = plan(scene, gripper, config)
            ms = (time.perf_counter() - t0) * 1000
        except UnknownFrameError as exc:
            return {**error_reply(req.id, str(exc), self.name, frame_id), "frame_unknown": True}
        except (MulticupError, TypeError, ValueError) as exc:
            return error_reply(req.id, str(exc), self.name, frame_id)
        body = result.to_dict(max_grasps=req.max_grasps)
        contact = contact_rows(result.artifacts, req.max_grasps)
        if contact is not None:
            body["contact"] = contact
        return {
            "v": 1,
            "type": "plan_reply",
            "id": req.id,
            "ok": True,
            **body,
            "reason": result.reason,
            "frame_id": frame.frame_id,
            "frame_ts": frame.ts,
            "worker": self.name,
            "duplicate": False,
            "plan_ms": round(ms, 3),
        }

    def _gripper(self, name: str) -> Any:
        """The preset ``name``, loaded once per worker (a preset file read and hashed on every
        request cost 0.4 ms); a bad name raises on every request, as before."""
        from planner import Gripper

        if name not in self._grippers:
            self._grippers[name] = Gripper.load(name)
        return self._grippers[name]

    def _config(self, overrides: dict[str, Any]) -> Any:
        """``PlannerConfig`` with ``overrides``, validated once per distinct set (0.2 ms each
        time); bad overrides raise on every request, as before."""
        from planner import PlannerConfig

        key = json.dumps(overrides, sort_keys=True, default=str)
        config = self._configs.get(key)
        if config is None:
            config = PlannerConfig().with_(**overrides)
            if len(self._configs) >= CONFIGS_KEPT:
                self._configs.pop(next(iter(self._configs)))
            self._configs[key] = config
        return config

    def close(self) -> None:
        """Leave as a stopped worker would: the token goes, queued requests go unanswered
        (their clients retry with the same id)."""
        self._closed.set()
        undeclare_all(self._handles)
        try:
            self.session.close()
        except Exception:
            pass
        self.record.close()


class PlannerClient:
    """Ask the cell's planner service for plans, retrying on a timeout with the same id."""

    def __init__(self, session: Any, cell: str, balance: bool = True) -> None:
        self.session = session
        self.keys = Keys(cell)
        self.balance = balance
        self._next = 0
        # The live workers as Zenoh's liveliness reports them (tokens appearing and going),
        # so that a request does not first ask the routers who is alive (0.4 ms a plan).
        self._prefix = self.keys.alive_planner("")
        self._live: set[str] = set()
        self._live_lock = threading.Lock()
        self._live_sub = session.liveliness().declare_subscriber(
            self.keys.alive_planner("*"), self._on_alive, history=True
        )

    def _on_alive(self, sample: Any) -> None:
        import zenoh

        name = str(sample.key_expr)[len(self._prefix) :]
        with self._live_lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self._live.add(name)
            else:
                self._live.discard(name)

    def workers(self, timeout: float = 0.3) -> list[str]:
        """The names of the live workers (their liveliness tokens), sorted. When none has
        been reported yet (just after start), the routers are asked, for up to ``timeout``
        seconds."""
        with self._live_lock:
            names = set(self._live)
        if names:
            return sorted(names)
        for r in self.session.liveliness().get(self.keys.alive_planner("*"), timeout=timeout):
            ok = getattr(r, "ok", None)
            if ok is not None:
                names.add(str(ok.key_expr)[len(self._prefix) :])
        return sorted(names)

    def close(self) -> None:
        """Stop following the workers' liveliness (the session stays open)."""
        undeclare_all([self._live_sub])

    def _key(self, live: list[str]) -> str:
        if not (self.balance and live):
            return self.keys.planner_plan
        self._next += 1
        return f"{self.keys.planner_plan}/{live[self._next % len(live)]}"

    def plan(
        self,
        frame_id: str = "latest",
        gripper: str = "two_cup",
        config: dict[str, Any] | None = None,
        frame: bytes | None = None,
        timeout: float = 5.0,
        retries: int = 2,
        request_id: str | None = None,
        max_grasps: int = 20,
        require_workers: bool = False,
    ) -> dict[str, Any]:
        """The ``plan_reply`` dict; raises :class:`BridgeError` when no worker answered after
        ``retries`` retries (each with the same request id, so none is planned twice), and at
        once with ``require_workers`` when no worker's liveliness token is there."""
        req = PlanRequest(request_id or new_id(), frame_id, gripper, config or {}, max_grasps)
        payload = req.to_json()
        live = self.workers() if self.balance or require_workers else []
        if require_workers and not live:
            cell = self.keys.cell
            raise BridgeError(
                f"planner service: no planner worker is alive for cell {cell!r} (no "
                f"{self.keys.alive_planner('*')} token); start one with `multicup planner "
                f"serve --cell {cell}`"
            )
        for _ in range(retries + 1):
            kwargs: dict[str, Any] = {"payload": payload, "timeout": timeout}
            if frame is not None:
                kwargs["attachment"] = frame
            # A retry goes to the next live worker: a dead one's claim is taken over there.
            for reply in self.session.get(self._key(live), **kwargs):
                ok = getattr(reply, "ok", None)
                if ok is None:
                    continue
                try:
                    out: dict[str, Any] = json.loads(ok.payload.to_bytes())
                except ValueError:
                    continue
                if out.get("id") in (req.id, None):
                    return out
            live = self.workers() if self.balance else []
        raise BridgeError(
            f"planner service: no worker answered request {req.id} on {self.keys.planner_plan} "
            f"within {retries + 1} x {timeout:.1f} s; is `multicup planner serve` running?"
        )
