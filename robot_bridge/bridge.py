"""The bridge: takes an approved grasp through the pick sequence over Zenoh
(:mod:`robot_bridge.cycle.pick_sequence`), and records every approval, command, acknowledgement and
fault in the audit log.

A timeout, a lost controller, an e-stop, a failed check or any error ends the cycle in the safe
state (:mod:`robot_bridge.cycle.safe_state`): the arm is told to stop, every cup that has reported a
part stays on (the part is held until an operator places or releases it, recorded), the other
cups go off, and the report says why and where the arm stopped. Nothing is retried blindly and
no command id is sent twice.

The bridge connects as the ``bridge`` identity, the only one the cell's router lets command the
controllers or release an e-stop (:mod:`robot_bridge.network.cell_acl`). It holds the liveliness
token ``multicup/<cell>/alive/bridge``; controllers take no motion without it and stop on their own
when it disappears (a dead-man for the bridge process). On start, a bridge that finds a cycle in
the audit log with a start and no end (its process died) brings the cell to the safe state,
records the recovery, and refuses new cycles until an operator acknowledges it
(:mod:`robot_bridge.cycle.recovery`, :meth:`Bridge.acknowledge_recovery`).

The parts live in their own modules: approval rows (:mod:`robot_bridge.cycle.approval_records`),
one command and its ack (:mod:`robot_bridge.cycle.command_query`), what it hears from the cell
(:mod:`robot_bridge.cycle.cell_inputs`).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from planner.result import Grasp
from robot_bridge.audit import AuditLog
from robot_bridge.cell_config import CellConfig
from robot_bridge.cycle.approval import grasp_hash
from robot_bridge.cycle.approval_records import approval_for, record_approval
from robot_bridge.cycle.cell_inputs import CellInputs
from robot_bridge.cycle.command_query import ask
from robot_bridge.cycle.host import CycleRun
from robot_bridge.cycle.pick_sequence import (
    CycleReport,
    Sequence,
    StepReport,
    hold_steps,
    pick_steps,
)
from robot_bridge.cycle.recovery import Recovery, record_acknowledgement, recover_unfinished
from robot_bridge.cycle.safe_state import secure, where_stopped
from robot_bridge.cycle.scene_watch import SceneWatch
from robot_bridge.errors import BridgeError
from robot_bridge.network.estop import estop_publisher
from robot_bridge.network.zenoh_session import open_session
from robot_bridge.protocol.keys import Keys
from robot_bridge.protocol.messages import Ack, EStop, Message, new_id
from robot_bridge.reachability import Reach, Reachability
from robot_bridge.sqlite_store import undeclare_all
from robot_bridge.transforms import inverse

__all__ = ["Bridge", "CycleReport", "Recovery", "StepReport"]


class Bridge(CellInputs):
    """The console's side of the cell: commands out, states and liveliness in
    (:class:`~robot_bridge.cycle.cell_inputs.CellInputs`)."""

    def __init__(
        self,
        cell: CellConfig,
        audit: AuditLog,
        reach: Reachability | None = None,
        session_id: str = "bridge",
        recover: bool = True,
    ) -> None:
        self.cell = cell
        self.keys = Keys(cell.name)
        self.audit = audit
        self.reach = reach or Reachability(cell)
        self.session_id = session_id
        super().__init__()
        self.last_reach: Reach | None = None
        self.recovery: Recovery | None = None
        self._cycle_lock = threading.Lock()
        # What the bin, the arm and the camera did lately: whether a plan's frame may be
        # approved. What happened before this start is unknown, so it starts the scene epoch
        # (not recorded: the log shows the start by itself).
        self.scene_watch = SceneWatch(cell, self._flange_and_tcp())
        self.session = open_session(cell.zenoh, "client", identity="bridge")
        self._subs = self._subscribe(self.session)
        self.estop_pub = estop_publisher(self.session, self.keys.estop)
        self.release_pub = estop_publisher(self.session, self.keys.estop_release)
        # The dead-man the controllers watch: gone when this process dies or closes.
        self.token = self.session.liveliness().declare_token(self.keys.alive("bridge"))
        if recover:
            self._recover()

    def _flange_and_tcp(self) -> Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]:
        """Forward kinematics on its own Pinocchio data (a cycle's reachability checks use
        the model's): joints (6,) radians -> the flange's and the TCP's (4, 4) base-frame
        poses."""
        reach = self.reach
        data = reach.model.createData()
        T_tcp_flange = inverse(self.cell.T_flange_tcp)

        def fk(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            reach.pin.framesForwardKinematics(reach.model, data, np.asarray(q, dtype=np.float64))
            T_tcp = data.oMf[reach.tcp].homogeneous.copy()
            return T_tcp @ T_tcp_flange, T_tcp

        return fk

    def scene_changed(self, cause: str) -> None:
        """The bin changed now (``cause``: "the last pick's place", ...): plans of frames
        captured before are no longer approvable. Recorded (a ``state`` row)."""
        ts = self.scene_watch.changed(cause)
        self.audit.append("state", {"what": "scene epoch", "ts": ts, "cause": cause}, sync=False)

    def approvability(self, frame_id: str, grasp: Grasp | None = None) -> str:
        """Why a plan of camera frame ``frame_id`` (``grasp`` on it, camera frame) cannot be
        approved now, naming the condition that failed; "" when it can
        (:mod:`robot_bridge.cycle.scene_watch`)."""
        return self.scene_watch.refusal(frame_id, grasp)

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
        self.estopped = True
        self._trigger_abort(f"e-stop ({source}: {reason})")
        if self._cycle_lock.locked():
            self.scene_changed("an e-stop during a cycle")
        self.estop_pub.put(msg.to_json())
        self.audit.append("estop", msg.to_dict(), session=source)

    def release_estop(self, source: str = "console") -> None:
        """Release the e-stop: published on the release key, which only the bridge may use
        (:mod:`robot_bridge.network.estop`), and recorded."""
        msg = EStop(False, source, "released")
        self.audit.append("estop", msg.to_dict(), session=source)
        self.release_pub.put(msg.to_json())
        self.estopped = False

    def approve(
        self,
        grasp: Grasp,
        plan_id: str,
        scene_id: str,
        session: str,
        mode: str = "manual",
        grasp_index: int | None = None,
        frame_id: str | None = None,
    ) -> str:
        """Record an operator's approval of exactly ``grasp``; returns the approval id.

        The record holds a hash of the pose, the cups and the gripper (:func:`grasp_hash`):
        :meth:`execute` refuses any other grasp under this approval. Raises
        :class:`ApprovalError` (recorded) for a grasp planned for another gripper, and, when
        ``frame_id`` names the camera frame the plan came from, unless that frame is
        approvable (:meth:`approvability`: captured after the bin last changed, with the arm
        clear of the view, young enough, and no newer frame shows a change under the cups)."""
        refusal = "" if frame_id is None else self.approvability(frame_id, grasp)
        note = None if frame_id is None else self.scene_watch.frame(frame_id)
        return record_approval(
            self.audit,
            self.cell.gripper,
            refusal,
            grasp,
            plan_id,
            scene_id,
            session,
            mode,
            grasp_index,
            frame_id,
            None if note is None else note.ts,
            self.scene_watch.epoch[0],
        )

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

    def set_gripper(self, gripper: Any) -> None:
        """Make ``gripper`` the cell's gripper for every later approval and cycle; refused
        (:class:`BridgeError`) while a cycle runs or a part is held."""
        if not self._cycle_lock.acquire(blocking=False):
            raise BridgeError("gripper: refused while a pick cycle runs; wait for it to end")
        try:
            if self.held:
                raise BridgeError(
                    f"gripper: refused while a part is held on cups {list(self.held)}; "
                    "place or release it first"
                )
            self.cell = self.cell.with_gripper(gripper)
            self.scene_watch.cell = self.cell
            self.audit.append(
                "state",
                {
                    "what": "gripper",
                    "name": gripper.name,
                    "digest": getattr(gripper, "digest", ""),
                    "cups": int(gripper.n_cups),
                },
            )
        finally:
            self._cycle_lock.release()

    # -- the pick ---------------------------------------------------------------------------
    def execute(
        self,
        approval_id: str,
        grasp: Grasp,
        plan_id: str,
        scene_id: str,
        session: str,
        on_step: Callable[[StepReport], None] | None = None,
        on_step_start: Callable[[str], None] | None = None,
    ) -> CycleReport:
        """Run one pick for an approved grasp (camera frame). Never raises for cell failures:
        they end the cycle in the safe state and are in the report. Raises
        :class:`ApprovalError` (recorded) without a valid approval record for exactly this
        grasp and the cell's gripper, and :class:`BridgeError` while another cycle runs, a part
        is held or a recovery waits for acknowledgement."""
        if not self._cycle_lock.acquire(blocking=False):
            raise BridgeError("a pick cycle is already running; wait for it or press e-stop")
        try:
            self._refuse_unless_clear("pick")
            approval = approval_for(
                self.audit, self.cell.gripper, approval_id, grasp, plan_id, session
            )
            self._abort.clear()
            self._abort_reason = ""
            if self.estopped:
                self._trigger_abort("e-stop active; release it first")
            seq = Sequence(
                self, approval_id, plan_id, scene_id, session, "pick", on_step, on_step_start
            )
            seq.grasp = grasp
            return seq.run(
                pick_steps(seq, grasp, approval.session or "?"),
                {"grasp": grasp.to_dict(), "grasp_hash": grasp_hash(grasp)},
            )
        finally:
            self._cycle_lock.release()

    def _refuse_unless_clear(self, what: str) -> None:
        if self.recovery is not None:
            raise BridgeError(
                f"{what}: refused, {self.recovery.message}; an operator must acknowledge the "
                "recovery first"
            )
        if self.held:
            raise BridgeError(
                f"{what}: refused, a part is held on cups {list(self.held)}; place or release "
                "it first"
            )

    def hold_action(self, action: str, session: str) -> CycleReport:
        """An operator's deliberate action on a held part, recorded: ``"place"`` (lift if the
        arm is at the grasp, place, valves off, home) or ``"release"`` (the held cups off where
        the arm is). Raises :class:`BridgeError` when nothing is held or the e-stop is active."""
        if action not in ("place", "release"):
            raise BridgeError(f"hold action: found {action!r}, expected 'place' or 'release'")
        if not self._cycle_lock.acquire(blocking=False):
            raise BridgeError("hold action: a cycle is running; wait for it or press e-stop")
        try:
            held = self.held
            if not held:
                raise BridgeError(f"{action}: nothing is held")
            if self.estopped:
                raise BridgeError(f"{action}: the e-stop is active; release it first")
            if self.recovery is not None:
                raise BridgeError(f"{action}: acknowledge the recovery first")
            cycle_id = new_id()
            self.audit.append(
                "hold",
                {"action": action, "held": list(held)},
                command_id=cycle_id,
                session=session,
            )
            self._abort.clear()
            self._abort_reason = ""
            self.engage([])  # the held cups stay engaged: a fault keeps them on
            seq = Sequence(self, cycle_id, "held-part", "held-part", session, f"{action} held")
            return seq.run(hold_steps(seq, action, held), {"held": list(held)})
        finally:
            self._cycle_lock.release()

    # -- the safe state ---------------------------------------------------------------------
    def safe_state(self, seq: CycleRun, reason: str) -> str:
        """Stop the arm; keep every cup that holds a part on, switch the other cups off.
        Returns where the arm stopped (one line)."""
        self.audit.append(
            "fault",
            {"what": "cycle stopped", "reason": reason, "held_before": list(self.held)},
            plan_id=seq.plan_id,
            command_id=seq.cycle_id,
            session=seq.session,
        )
        q_stop, _ = secure(self, seq)
        held_now = self.held
        self._emit("held", held_now)
        return where_stopped(self, seq, q_stop, held_now)

    # -- recovery after a crash -------------------------------------------------------------
    def _recover(self) -> None:
        self.recovery = recover_unfinished(self)
        if self.recovery is not None:
            self._emit("recovery", self.recovery)

    def acknowledge_recovery(self, session: str) -> None:
        """An operator has seen the recovery: recorded, and new cycles are allowed again (a
        held part must still be placed or released)."""
        rec = self.recovery
        if rec is None:
            return
        record_acknowledgement(self.audit, rec, session)
        self.recovery = None
        self._emit("recovery", None)

    # -- commands ---------------------------------------------------------------------------
    def command(
        self,
        key: str,
        msg: Message,
        timeout: float,
        who: str,
        seq: CycleRun,
        abortable: bool = True,
    ) -> Ack:
        """Send one command of ``seq`` and wait for its acknowledgement
        (:func:`~robot_bridge.cycle.command_query.ask`), giving up at the timeout or, when
        ``abortable``, as soon as the cycle is aborted (e-stop, lost controller)."""
        abort = self.abort_reason if abortable else None
        return ask(
            self.session, self.audit, key, msg, timeout, who, seq.plan_id, seq.session, abort
        )

    def close(self, timeout: float = 5.0) -> None:
        """Stop a running cycle (it ends in the safe state, with its record), then leave."""
        if self._cycle_lock.locked():
            self._trigger_abort("the bridge is closing")
            if self._cycle_lock.acquire(timeout=timeout):
                self._cycle_lock.release()
        undeclare_all([*self._subs, self.token])
        try:
            self.session.close()
        except Exception:
            pass
