"""What the bridge hears from the cell, kept current by Zenoh subscriptions: the controllers'
liveliness, the arm and valve states, e-stops (a release only from the release key,
:mod:`robot_bridge.network.estop`), the camera's newest frame id and, for approvals, the arm's
recent states and the camera's recent frames (:mod:`robot_bridge.cycle.scene_watch`); the abort flag
that a lost controller or an e-stop raises for the running sequence; and the cups that hold a
part (:mod:`robot_bridge.cycle.held_cups`). Every change goes to the bridge's ``listeners``.

A base class of :class:`robot_bridge.bridge.Bridge`, apart so that the bridge's own module is
about what it does (approvals, cycles, the safe state) rather than what it hears. Malformed
publications are ignored, never acted on.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable
from typing import Any

from robot_bridge.audit import AuditLog
from robot_bridge.cycle.held_cups import HeldCups
from robot_bridge.cycle.scene_watch import FrameNote, SceneWatch
from robot_bridge.errors import MessageError
from robot_bridge.network.estop import obeyed
from robot_bridge.protocol.frames import depth_preview
from robot_bridge.protocol.keys import Keys
from robot_bridge.protocol.messages import ArmState, EStop, ValveState, _load, decode_sample


class CellInputs:
    """The cell's state as published, for a subclass that sets ``audit``, ``keys`` and
    ``scene_watch`` before it subscribes."""

    audit: AuditLog
    keys: Keys
    scene_watch: SceneWatch

    def __init__(self) -> None:
        self.alive: dict[str, bool] = {"arm": False, "valve": False}
        self.estopped = False
        self.estop_reason = ""
        self.arm_state: ArmState | None = None
        self.valve_state: ValveState | None = None
        self.listeners: list[Callable[[str, Any], None]] = []
        self._lock = threading.Lock()
        self._abort = threading.Event()
        self._abort_reason = ""
        # Cups switched on by the running sequence, and those of them that have reported a
        # part: the held ones are never switched off by a fault (issue 13).
        self.held_cups = HeldCups()
        # The camera's newest frame id (what a plan request for "latest" gets).
        self._latest_frame = ""

    def _subscribe(self, session: Any) -> list[Any]:
        """Declare the subscriptions on the Zenoh ``session``; returns them (to undeclare)."""
        return [
            session.liveliness().declare_subscriber(
                self.keys.prefix + "/alive/*", self._on_alive, history=True
            ),
            session.declare_subscriber(self.keys.arm_state, self._on_arm),
            session.declare_subscriber(self.keys.valve_state, self._on_valve),
            session.declare_subscriber(self.keys.estop, self._on_estop),
            session.declare_subscriber(self.keys.estop_release, self._on_estop),
            session.declare_subscriber(self.keys.camera_info, self._on_frame_info),
            session.declare_subscriber(self.keys.camera_depth, self._on_frame),
        ]

    def _emit(self, what: str, data: Any) -> None:
        for cb in list(self.listeners):
            try:
                cb(what, data)
            except Exception:
                pass

    def _on_alive(self, sample: Any) -> None:
        import zenoh

        who = str(sample.key_expr).rsplit("/", 1)[-1]
        if who not in ("arm", "valve"):
            return
        up = sample.kind == zenoh.SampleKind.PUT
        with self._lock:
            was = self.alive.get(who, False)
            self.alive[who] = up
        if was and not up:
            self.audit.append("fault", {"what": "controller lost", "controller": who})
            self._trigger_abort(f"{who} controller lost")
        self._emit("alive", dict(self.alive))

    def _on_arm(self, sample: Any) -> None:
        state = decode_sample(sample, ArmState)
        if state is not None:
            self.arm_state = state
            self.scene_watch.note_arm(state)
            self._emit("arm_state", state)

    def _on_valve(self, sample: Any) -> None:
        state = decode_sample(sample, ValveState)
        if state is not None:
            self.valve_state = state
            self.note_valves(state.cups)
            self._emit("valve_state", state)

    def _on_estop(self, sample: Any) -> None:
        e = decode_sample(sample, EStop)
        if e is None or not obeyed(self.keys, sample.key_expr, e):
            return
        self.estopped = e.active
        self.estop_reason = e.reason
        if e.active:
            self._trigger_abort(f"e-stop ({e.source}: {e.reason or 'no reason given'})")
        self._emit("estop", e)

    def _on_frame_info(self, sample: Any) -> None:
        try:
            d = _load(sample.payload.to_bytes())
            fid = d.get("frame_id") if isinstance(d, dict) else None
            ts = d.get("ts") if isinstance(d, dict) else None
        except MessageError:
            return
        if not isinstance(fid, str) or not 0 < len(fid) <= 200:
            return
        with self._lock:
            self._latest_frame = fid
        if isinstance(ts, int | float) and not isinstance(ts, bool) and math.isfinite(ts):
            self.scene_watch.note_frame(FrameNote(fid, float(ts)))

    def _on_frame(self, sample: Any) -> None:
        try:
            fid, ts, depth, K = depth_preview(sample.payload.to_bytes())
        except MessageError:
            return
        self.scene_watch.note_frame(FrameNote(fid, ts, depth, K))

    @property
    def latest_frame_id(self) -> str:
        """The id of the newest frame the camera published ("" when none was seen)."""
        with self._lock:
            return self._latest_frame

    def _trigger_abort(self, reason: str) -> None:
        if not self._abort.is_set():
            self._abort_reason = reason
            self._abort.set()

    def abort_reason(self) -> str:
        """Why the running sequence must stop now ("" when it may go on)."""
        return self._abort_reason if self._abort.is_set() else ""

    # -- held parts -------------------------------------------------------------------------
    @property
    def held(self) -> tuple[int, ...]:
        """Cups holding a part now: switched on by a sequence and reported *part present*
        since. Empty normally; non-empty after a sequence stopped with a part on the gripper."""
        return self.held_cups.held()

    def engage(self, cups: list[int]) -> None:
        """The sequence is switching ``cups`` on: from now on a part reported under one of
        them is held."""
        self.held_cups.engage(cups)

    def disengage(self) -> None:
        """The sequence switched the engaged cups off on purpose (placed or released)."""
        if self.held_cups.disengage():
            self._emit("held", ())

    def note_valves(self, cups: dict[str, Any]) -> None:
        """A valve report (ack or publication): engaged cups reporting a part become held."""
        held = self.held_cups.note(cups)
        if held is not None:
            self._emit("held", held)
