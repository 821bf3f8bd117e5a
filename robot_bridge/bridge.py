"""The bridge: takes an approved grasp through the pick sequence over Zenoh, with a check at
each step, and records every approval, command, acknowledgement and fault in the audit log.

Sequence: approval record -> controllers alive -> re-check reachability -> arm to pregrasp ->
valves of the active cups on (all others off) -> approach -> part present on every active cup ->
lift -> place -> valves off -> home. A timeout, a lost controller, an e-stop or a failed check
ends the cycle: the arm is told to stop, valves are switched off unless a part is lifted (then
they stay on so nothing falls), and the report says why. Nothing is retried blindly and no
command id is sent twice.
"""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from planner.result import Grasp
from robot_bridge.audit import AuditLog
from robot_bridge.cell_config import CellConfig
from robot_bridge.errors import ApprovalError, BridgeError, MessageError
from robot_bridge.keys import Keys
from robot_bridge.messages import (
    Ack,
    ArmCommand,
    ArmState,
    EStop,
    Message,
    ValveCommand,
    ValveState,
    decode,
    new_id,
)
from robot_bridge.reachability import Reach, Reachability
from robot_bridge.zenoh_session import open_session

STEPS = (
    "approval",
    "controllers",
    "reachability",
    "pregrasp",
    "valves on",
    "approach",
    "part present",
    "lift",
    "place",
    "valves off",
    "home",
)


@dataclass(frozen=True)
class StepReport:
    """One step of a pick: name, passed or not, milliseconds, and what happened."""

    name: str
    ok: bool
    ms: float
    detail: str = ""


@dataclass(frozen=True)
class CycleReport:
    """How a pick went.

    Attributes:
        ok: every step passed.
        steps: the steps that ran, in order.
        reason: why the cycle stopped ("" when it completed).
        cycle_id: the audit id of this cycle.
        valves: the last per-cup valve state reported.
        reach: the reachability answer used.
    """

    ok: bool
    steps: tuple[StepReport, ...]
    reason: str
    cycle_id: str
    valves: dict[str, Any] = field(default_factory=dict)
    reach: Reach | None = None


class _CycleStoppedError(Exception):
    pass


class Bridge:
    """The console's side of the cell: commands out, states and liveliness in."""

    def __init__(
        self,
        cell: CellConfig,
        audit: AuditLog,
        reach: Reachability | None = None,
        session_id: str = "bridge",
    ) -> None:
        self.cell = cell
        self.keys = Keys(cell.name)
        self.audit = audit
        self.reach = reach or Reachability(cell)
        self.session_id = session_id
        self.alive: dict[str, bool] = {"arm": False, "valve": False}
        self.estopped = False
        self.estop_reason = ""
        self.arm_state: ArmState | None = None
        self.valve_state: ValveState | None = None
        self.listeners: list[Callable[[str, Any], None]] = []
        self._lock = threading.Lock()
        self._cycle_lock = threading.Lock()
        self._abort = threading.Event()
        self._abort_reason = ""
        self.session = open_session(cell.zenoh, "client")
        self._subs = [
            self.session.liveliness().declare_subscriber(
                self.keys.prefix + "/alive/*", self._on_alive, history=True
            ),
            self.session.declare_subscriber(self.keys.arm_state, self._on_arm),
            self.session.declare_subscriber(self.keys.valve_state, self._on_valve),
            self.session.declare_subscriber(self.keys.estop, self._on_estop),
        ]
        self.estop_pub = self.session.declare_publisher(self.keys.estop)

    # -- inputs -----------------------------------------------------------------------------
    def _emit(self, what: str, data: Any) -> None:
        for cb in list(self.listeners):
            try:
                cb(what, data)
            except Exception:
                pass

    def _on_alive(self, sample: Any) -> None:
        import zenoh

        who = str(sample.key_expr).rsplit("/", 1)[-1]
        up = sample.kind == zenoh.SampleKind.PUT
        with self._lock:
            was = self.alive.get(who, False)
            self.alive[who] = up
        if was and not up:
            self.audit.append("fault", {"what": "controller lost", "controller": who})
            self._trigger_abort(f"{who} controller lost")
        self._emit("alive", dict(self.alive))

    @staticmethod
    def _decoded(sample: Any, kind: type[Message]) -> Any:
        """A publication's message, or None when it is malformed (ignored, never acted on)."""
        try:
            return decode(sample.payload.to_bytes(), kind)
        except MessageError:
            return None

    def _on_arm(self, sample: Any) -> None:
        state = self._decoded(sample, ArmState)
        if state is not None:
            self.arm_state = state
            self._emit("arm_state", state)

    def _on_valve(self, sample: Any) -> None:
        state = self._decoded(sample, ValveState)
        if state is not None:
            self.valve_state = state
            self._emit("valve_state", state)

    def _on_estop(self, sample: Any) -> None:
        e = self._decoded(sample, EStop)
        if e is None:
            return
        self.estopped = e.active
        self.estop_reason = e.reason
        if e.active:
            self._trigger_abort(f"e-stop ({e.source}: {e.reason or 'no reason given'})")
        self._emit("estop", e)

    def _trigger_abort(self, reason: str) -> None:
        if not self._abort.is_set():
            self._abort_reason = reason
            self._abort.set()

    # -- operator actions -------------------------------------------------------------------
    def wait_ready(self, timeout: float | None = None) -> bool:
        """Wait until both controllers are alive."""
        end = time.monotonic() + (self.cell.liveliness_wait_s if timeout is None else timeout)
        while time.monotonic() < end:
            if all(self.alive.get(w) for w in ("arm", "valve")):
                return True
            time.sleep(0.02)
        return False

    def estop(self, reason: str, source: str = "console") -> None:
        """Stop everything now: published to every controller and recorded."""
        msg = EStop(True, source, reason)
        self.audit.append("estop", msg.to_dict(), session=source)
        self.estopped = True
        self._trigger_abort(f"e-stop ({source}: {reason})")
        self.estop_pub.put(msg.to_json())

    def release_estop(self, source: str = "console") -> None:
        msg = EStop(False, source, "released")
        self.audit.append("estop", msg.to_dict(), session=source)
        self.estop_pub.put(msg.to_json())
        self.estopped = False

    def approve(
        self, grasp: Grasp, plan_id: str, scene_id: str, session: str, mode: str = "manual"
    ) -> str:
        """Record an operator's approval of ``grasp``; returns the approval id."""
        approval_id = new_id()
        self.audit.append(
            "approval",
            {"grasp": grasp.to_dict(), "scene_id": scene_id, "mode": mode},
            plan_id=plan_id,
            command_id=approval_id,
            session=session,
        )
        return approval_id

    def reject(self, grasp: Grasp, plan_id: str, session: str, reason: str = "") -> None:
        self.audit.append(
            "rejection",
            {"grasp": grasp.to_dict(), "reason": reason},
            plan_id=plan_id,
            session=session,
        )

    def current_q(self) -> np.ndarray:
        s = self.arm_state
        return np.asarray(s.q) if s is not None else self.cell.home_q.copy()

    # -- the pick ---------------------------------------------------------------------------
    def execute(
        self,
        approval_id: str,
        grasp: Grasp,
        plan_id: str,
        scene_id: str,
        session: str,
        on_step: Callable[[StepReport], None] | None = None,
    ) -> CycleReport:
        """Run one pick for an approved grasp (camera frame). Never raises for cell failures:
        they end the cycle and are in the report; raises :class:`ApprovalError` without a
        valid approval record."""
        if not self._cycle_lock.acquire(blocking=False):
            raise BridgeError("a pick cycle is already running; wait for it or press e-stop")
        try:
            return self._execute(approval_id, grasp, plan_id, scene_id, session, on_step)
        finally:
            self._cycle_lock.release()

    def _execute(
        self,
        approval_id: str,
        grasp: Grasp,
        plan_id: str,
        scene_id: str,
        session: str,
        on_step: Callable[[StepReport], None] | None,
    ) -> CycleReport:
        approvals = self.audit.events(kind="approval", command_id=approval_id)
        if not approvals or approvals[0].plan_id != plan_id:
            raise ApprovalError(
                f"approval {approval_id!r}: no approval record for plan "
                f"{plan_id!r}; nothing moves without one"
            )
        if self.audit.events(kind="cycle", command_id=approval_id):
            raise ApprovalError(f"approval {approval_id!r}: already used by a cycle; approve again")
        cycle_id = approval_id
        self._abort.clear()
        self._abort_reason = ""
        if self.estopped:
            self._trigger_abort("e-stop active; release it first")
        steps: list[StepReport] = []
        state: dict[str, Any] = {"lifted": False, "valves": {}, "reach": None, "valves_on": False}
        self.audit.append(
            "cycle",
            {"event": "start", "grasp": grasp.to_dict()},
            plan_id=plan_id,
            command_id=cycle_id,
            session=session,
        )

        def arm_cmd(step_name: str, q: list[float], dur: float) -> ArmCommand:
            return ArmCommand(new_id(), plan_id, scene_id, session, step_name, q, dur)

        def valve_cmd(cups: dict[str, str]) -> ValveCommand:
            return ValveCommand(new_id(), plan_id, scene_id, session, cups)

        n = self.cell.gripper.n_cups
        active = [int(i) for i in np.flatnonzero(grasp.active)]

        def step(name: str, fn: Callable[[], str]) -> None:
            t0 = time.perf_counter()
            if self._abort.is_set():
                raise _CycleStoppedError(self._abort_reason)
            try:
                detail = fn()
            except _CycleStoppedError as exc:
                rep = StepReport(name, False, (time.perf_counter() - t0) * 1000, str(exc))
                steps.append(rep)
                if on_step:
                    on_step(rep)
                raise
            rep = StepReport(name, True, (time.perf_counter() - t0) * 1000, detail)
            steps.append(rep)
            if on_step:
                on_step(rep)

        def alive_check() -> str:
            dead = [w for w in ("arm", "valve") if not self.alive.get(w)]
            if dead:
                raise _CycleStoppedError(f"controller(s) not alive: {', '.join(dead)}")
            return "arm and valve alive"

        def reach_check() -> str:
            r = self.reach.check(grasp, self.current_q())
            state["reach"] = r
            if not r.reachable:
                raise _CycleStoppedError(f"unreachable: {r.reason}")
            return f"reachable, joint path {r.cost:.2f} rad"

        def move(step_name: str, q: np.ndarray) -> Callable[[], str]:
            def run() -> str:
                dq = float(np.max(np.abs(q - self.current_q())))
                dur = round(dq / self.cell.joint_speed + 0.2, 3)
                ack = self._command(
                    self.keys.arm_cmd,
                    arm_cmd(step_name, [float(v) for v in q], dur),
                    dur + self.cell.reply_margin_s,
                    "arm",
                    plan_id,
                    session,
                )
                if not ack.ok:
                    raise _CycleStoppedError(f"arm {ack.status}: {ack.reason}")
                return f"arm at {step_name} in {dur:.2f} s"

            return run

        def valve_set(cups: dict[str, str]) -> dict[str, Any]:
            """Send a valve command (empty: report only); returns the per-cup state."""
            ack = self._command(
                self.keys.valve_cmd,
                valve_cmd(cups),
                self.cell.valve_timeout_s,
                "valve",
                plan_id,
                session,
            )
            if not ack.ok:
                raise _CycleStoppedError(f"valve {ack.status}: {ack.reason}")
            reported: dict[str, Any] = ack.state.get("cups", {})
            state["valves"] = reported
            return reported

        def valves(cups: dict[str, str], what: str) -> Callable[[], str]:
            def run() -> str:
                valve_set(cups)
                state["valves_on"] = any(v == "on" for v in cups.values())
                return what

            return run

        def part_check() -> str:
            cups = valve_set({})
            missing = [
                f"cup {i} (valve {self.cell.gripper.valve_channels[i]}, "
                f"{cups.get(str(i), {}).get('vacuum_kpa', '?')} kPa)"
                for i in active
                if not cups.get(str(i), {}).get("part_present")
            ]
            if missing:
                raise _CycleStoppedError("no part under " + ", ".join(missing))
            return f"part present on cups {active}"

        on_map = {str(i): ("on" if i in active else "off") for i in range(n)}
        off_map = {str(i): "off" for i in range(n)}
        reason = ""
        try:
            step("approval", lambda: f"approval {approval_id} by {approvals[0].session}")
            step("controllers", alive_check)
            step("reachability", reach_check)
            r: Reach = state["reach"]
            assert r.q_pregrasp is not None and r.q_grasp is not None and r.q_lift is not None
            step("pregrasp", move("pregrasp", r.q_pregrasp))
            step("valves on", valves(on_map, f"cups {active} on, others off"))
            step("approach", move("grasp", r.q_grasp))
            step("part present", part_check)
            step("lift", move("lift", r.q_lift))
            state["lifted"] = True
            step("place", move("place", self.cell.place_q))
            step("valves off", valves(off_map, "all cups off"))
            state["lifted"] = False
            step("home", move("home", self.cell.home_q))
        except _CycleStoppedError as exc:
            reason = str(exc)
            self._safe_state(
                bool(state["lifted"]),
                bool(state["valves_on"]),
                arm_cmd,
                valve_cmd(off_map),
                plan_id,
                session,
            )
        ok = not reason
        self.audit.append(
            "cycle",
            {"event": "end", "ok": ok, "reason": reason, "steps": [s.__dict__ for s in steps]},
            plan_id=plan_id,
            command_id=cycle_id,
            session=session,
        )
        return CycleReport(
            ok, tuple(steps), reason, cycle_id, dict(state["valves"]), state["reach"]
        )

    def _safe_state(
        self,
        lifted: bool,
        valves_on: bool,
        arm_cmd: Callable[[str, list[float], float], ArmCommand],
        valves_off: ValveCommand,
        plan_id: str,
        session: str,
    ) -> None:
        """Stop the arm; switch the valves off unless a part is held in the air."""
        self.audit.append(
            "fault",
            {"what": "cycle stopped", "reason": self._abort_reason, "lifted": lifted},
            plan_id=plan_id,
            session=session,
        )
        if self.alive.get("arm"):
            try:
                self._command(
                    self.keys.arm_cmd,
                    arm_cmd("stop", [], 0.0),
                    1.0,
                    "arm",
                    plan_id,
                    session,
                    abortable=False,
                )
            except _CycleStoppedError:
                pass
        if valves_on and not lifted and self.alive.get("valve"):
            try:
                self._command(
                    self.keys.valve_cmd,
                    valves_off,
                    self.cell.valve_timeout_s,
                    "valve",
                    plan_id,
                    session,
                    abortable=False,
                )
            except _CycleStoppedError:
                pass

    def _command(
        self,
        key: str,
        msg: Message,
        timeout: float,
        who: str,
        plan_id: str,
        session: str,
        abortable: bool = True,
    ) -> Ack:
        """Send one command as a Zenoh query and wait for its acknowledgement, giving up at the
        timeout or as soon as the cycle is aborted (e-stop, lost controller)."""
        cid = msg.id  # type: ignore[attr-defined]
        self.audit.append(
            "command",
            {"key": key, "message": msg.to_dict()},
            plan_id=plan_id,
            command_id=cid,
            session=session,
        )

        def timed_out() -> _CycleStoppedError:
            why = f"{who} controller did not answer within {timeout:.1f} s"
            self.audit.append(
                "fault",
                {"what": "timeout", "key": key, "reason": why},
                plan_id=plan_id,
                command_id=cid,
                session=session,
            )
            return _CycleStoppedError(why)

        replies: queue.Queue[Any] = queue.Queue()
        self.session.get(key, replies.put, payload=msg.to_json(), timeout=timeout)
        end = time.monotonic() + timeout
        while True:
            if abortable and self._abort.is_set():
                self.audit.append(
                    "fault",
                    {"what": "aborted while waiting", "key": key, "reason": self._abort_reason},
                    plan_id=plan_id,
                    command_id=cid,
                    session=session,
                )
                raise _CycleStoppedError(self._abort_reason)
            try:
                reply = replies.get(timeout=0.01)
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
                why = f"{who} controller error reply: {err}"
                self.audit.append(
                    "fault",
                    {"what": "error reply", "reason": why},
                    plan_id=plan_id,
                    command_id=cid,
                    session=session,
                )
                raise _CycleStoppedError(why)
            try:
                ack = decode(ok.payload.to_bytes(), Ack)
            except MessageError as exc:
                self.audit.append(
                    "fault",
                    {"what": "malformed ack", "reason": str(exc)},
                    plan_id=plan_id,
                    command_id=cid,
                    session=session,
                )
                raise _CycleStoppedError(f"{who} controller sent a malformed reply: {exc}") from exc
            self.audit.append(
                "ack", ack.to_dict(), plan_id=plan_id, command_id=cid, session=session
            )
            if ack.id != cid:
                raise _CycleStoppedError(
                    f"{who} controller answered command {ack.id!r}, expected {cid!r}"
                )
            return ack

    def close(self) -> None:
        for s in self._subs:
            try:
                s.undeclare()
            except Exception:
                pass
        try:
            self.session.close()
        except Exception:
            pass
