"""The planner as a service on the cell's Zenoh network: workers answer ``plan_request``
queries on ``multicup/<cell>/planner/plan`` with a ``plan_reply`` (the schema is in
:mod:`robot_bridge.protocol.plan_messages`, the shared request record in
:mod:`robot_bridge.service.plan_record`; their names are re-exported here, as is
:class:`PlannerClient` from :mod:`robot_bridge.service.planner_client`).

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

import collections
import json
import queue
import threading
import time
from pathlib import Path
from typing import Any

from planner import strict_json
from robot_bridge.cell_config import CellConfig
from robot_bridge.errors import MessageError
from robot_bridge.network.zenoh_session import open_session
from robot_bridge.protocol.frames import DepthFrame, FrameError, decode_frame, decode_header
from robot_bridge.protocol.keys import Keys
from robot_bridge.protocol.plan_messages import (
    MAX_GRASPS,
    PlanRequest,
    UnknownFrameError,
    contact_rows,
    error_reply,
)
from robot_bridge.service.plan_record import PlanRecord, record_path
from robot_bridge.service.planner_client import PlannerClient
from robot_bridge.sqlite_store import undeclare_all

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
FRAME_WAIT_S = 0.5
"""Seconds a request naming a frame not seen yet waits for it to arrive."""
CONFIGS_KEPT = 32
"""Distinct validated config overrides a worker keeps (the oldest goes first)."""


class PlannerWorker:
    """One planner worker: a Zenoh client (the ``planner`` identity, the only one the router
    lets serve plan requests) that keeps the newest frames of its cells and answers their plan
    requests, one at a time, in its own thread.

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
        self.record = PlanRecord(
            record or record_path("+".join(sorted(self.cells))),
            keep_s=cell.records.plan_keep_minutes * 60.0,
        )
        self.wait_s = wait_s
        self.planned: list[str] = []  # request ids this worker answered itself (tests, stats)
        self._frames: dict[tuple[str, str], bytes] = {}
        self._order: dict[str, list[str]] = {c: [] for c in self.cells}
        self._lock = threading.Lock()
        self._arrived = threading.Condition(self._lock)
        self._evicted: collections.deque[tuple[str, str]] = collections.deque(maxlen=4096)
        self._ready: dict[str, tuple[str, DepthFrame, Any]] = {}  # cell: newest, decoded
        self._grippers: dict[str, Any] = {}
        self._configs: dict[str, Any] = {}
        self._queue: queue.Queue[Any] = queue.Queue()
        self._closed = threading.Event()
        self.session = open_session(cell.zenoh, "client", identity="planner")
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
                old = (cell, order.pop(0))
                self._frames.pop(old, None)
                self._evicted.append(old)
            self._arrived.notify_all()
        # The newest frame is decoded now, while no request waits for it (0.7 ms of a live
        # request's round trip otherwise); older ones are decoded when asked for.
        try:
            from robot_bridge.protocol.frames import scene_from_frame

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

    def _frame(
        self, cell: str, frame_id: str, pinned: bytes | None = None
    ) -> tuple[DepthFrame, Any]:
        """The frame ``frame_id`` of ``cell`` ("latest": the newest) and its scene; ``pinned``:
        its bytes as held when the request arrived (:meth:`pinned_frame`), if they were."""
        from robot_bridge.protocol.frames import scene_from_frame

        fid = self.latest(cell) if frame_id == "latest" else frame_id
        with self._lock:
            ready = self._ready.get(cell)
        if ready is not None and ready[0] == fid:
            return ready[1], ready[2]
        raw = pinned if pinned is not None else self._arriving(cell, fid)
        if raw is None:
            raise UnknownFrameError(
                f"frame {frame_id!r}: not seen by worker {self.name} (it keeps the last "
                f"{FRAMES_KEPT} frames of {Keys(cell).camera_depth}); send the frame along or "
                "ask for 'latest'"
            )
        frame = decode_frame(raw)
        return frame, scene_from_frame(frame)

    def _arriving(self, cell: str, fid: str) -> bytes | None:
        """The bytes of frame ``fid``, waiting up to :data:`FRAME_WAIT_S` for one the worker
        has not seen yet: the camera's small frame notice can overtake the 0.9 MB frame through
        the routers, and a client asking at once reached the worker first (one request of 224
        in a 4-cell run). A frame already let go, or "" (no frame yet), is not waited for."""
        end = time.monotonic() + FRAME_WAIT_S
        with self._arrived:
            while True:
                raw = self._frames.get((cell, fid))
                if raw is not None or not fid or (cell, fid) in self._evicted:
                    return raw
                left = end - time.monotonic()
                if left <= 0 or self._closed.is_set():
                    return None
                self._arrived.wait(left)

    # -- requests ---------------------------------------------------------------------------
    def _on_query(self, query: Any) -> None:
        raw = query.payload.to_bytes() if query.payload is not None else b""
        att = query.attachment.to_bytes() if query.attachment is not None else None
        cell = self._cell_of(query.key_expr)
        self._queue.put((query, raw, att, cell, self.pinned_frame(raw, cell)))

    def pinned_frame(self, raw: bytes, cell: str) -> bytes | None:
        """The bytes of the frame a request names, taken when it arrives: behind a queue
        (a killed worker's load on its survivor) the frame could leave the last
        :data:`FRAMES_KEPT` before the request's turn, and a retried request was then refused
        (one of 221 in a 4-cell run). None for "latest", an attached frame, a frame not held
        or a malformed request (the planning path says why)."""
        try:
            fid = PlanRequest.parse(raw).frame_id
        except MessageError:
            return None
        return None if fid == "latest" else self.frame_bytes(fid, cell)

    def _run(self) -> None:
        while not self._closed.is_set():
            try:
                query, raw, att, cell, pinned = self._queue.get(timeout=0.1)
            except queue.Empty:
                continue
            try:
                text = self.answer_json(raw, att, cell, pinned)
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
        out: dict[str, Any] = strict_json.loads(self.answer_json(raw, attachment, cell))
        return out

    def answer_json(
        self,
        raw: bytes,
        attachment: bytes | None = None,
        cell: str | None = None,
        pinned: bytes | None = None,
    ) -> str:
        """:meth:`answer` as the JSON text that is sent; a plan's reply is serialised once,
        and the record stores that same text. ``pinned``: the named frame's bytes as held when
        the request arrived (:meth:`pinned_frame`), used if the worker no longer holds it."""
        cell = cell or self.cells[0]
        try:
            req = PlanRequest.parse(raw)
        except MessageError as exc:
            from robot_bridge.protocol.messages import command_id_of

            return json.dumps(error_reply(command_id_of(raw), str(exc), self.name))
        end = time.monotonic() + self.wait_s
        while True:
            state, owner, stored = self.record.claim(req.id, self.name)
            if state == "done" and stored is not None:
                out: dict[str, Any] = strict_json.loads(stored)
                out["duplicate"] = True
                return strict_json.dumps(out).decode()
            if state == "new" or owner == self.name:
                break
            if not self._alive(owner, cell) and self.record.take_over(req.id, owner, self.name):
                break
            if time.monotonic() > end:
                why = f"request {req.id!r} is still being planned by {owner}"
                return json.dumps(error_reply(req.id, why, self.name))
            time.sleep(0.02)
        # orjson writes the result's fields as they are: 4x faster than making them plain
        # (to_dict) and writing them with json (planner/strict_json.py), the same text read back.
        text = strict_json.dumps(self._plan(req, attachment, cell, pinned)).decode()
        self.record.finish(req.id, text)
        self.planned.append(req.id)
        return text

    def _alive(self, worker: str, cell: str) -> bool:
        try:
            replies = self.session.liveliness().get(Keys(cell).alive_planner(worker), timeout=0.5)
            return any(getattr(r, "ok", None) is not None for r in replies)
        except Exception:
            return False

    def _plan(
        self, req: PlanRequest, attachment: bytes | None, cell: str, pinned: bytes | None = None
    ) -> dict[str, Any]:
        from planner import MulticupError, plan
        from robot_bridge.protocol.frames import scene_from_frame

        frame_id = req.frame_id
        try:
            if attachment:
                frame = decode_frame(attachment)
                scene = scene_from_frame(frame)
            else:
                frame, scene = self._frame(cell, req.frame_id, pinned)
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
        body = result.json_fields(max_grasps=req.max_grasps)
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
