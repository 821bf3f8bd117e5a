"""Recovery after a crash: a bridge that finds a cycle in the audit log with a start and no end
(its process died mid-cycle) brings the cell to the safe state, records that, and refuses new
cycles until an operator acknowledges it (:meth:`robot_bridge.bridge.Bridge.acknowledge_recovery`).
"""

from __future__ import annotations

from dataclasses import dataclass

from robot_bridge.audit import AuditLog
from robot_bridge.cycle.host import CycleHost
from robot_bridge.cycle.pick_sequence import Sequence
from robot_bridge.cycle.safe_state import secure
from robot_bridge.protocol.messages import new_id


@dataclass(frozen=True)
class Recovery:
    """What a bridge found and did on start when an earlier bridge process ended mid-cycle.

    Attributes:
        cycle_id, plan_id: the unfinished cycle (the latest one if there were several).
        last_step: its last recorded step ("" when none).
        held: cups left on because they hold a part.
        actions: what was done to reach the safe state.
        message: one line for the operator.
        cycles: every unfinished cycle id covered by this recovery.
    """

    cycle_id: str
    plan_id: str | None
    last_step: str
    held: tuple[int, ...]
    actions: tuple[str, ...]
    message: str
    cycles: tuple[str, ...] = ()


def recover_unfinished(bridge: CycleHost) -> Recovery | None:
    """Bring the cell to the safe state when an earlier bridge died mid-cycle, recorded per
    unfinished cycle; None when no unacknowledged cycle was left unfinished."""
    pending = [c for c in bridge.audit.unfinished_cycles() if not c.acknowledged]
    if not pending:
        return None
    last = pending[-1]
    bridge.wait_ready(bridge.cell.liveliness_wait_s)
    seq = Sequence(
        bridge, new_id(), last.plan_id or "recovery", "recovery", bridge.session_id, "recovery"
    )
    # Nobody knows which cups the dead bridge switched on: any cup on with a part holds it.
    bridge.held_cups.suspect_all(bridge.cell.gripper.n_cups)
    _, actions = secure(bridge, seq)
    held = bridge.held_cups.keep_held_only()
    step = f"last step {last.last_step!r}" if last.last_step else "no step recorded"
    message = (
        f"unfinished cycle {last.cycle_id} (process ended mid-cycle), {step}; "
        f"safe state: {'; '.join(actions)}"
    )
    for c in pending:
        bridge.audit.append(
            "recovery",
            {
                "event": "recovered",
                "last_step": c.last_step,
                "held": sorted(held),
                "actions": actions,
            },
            plan_id=c.plan_id,
            command_id=c.cycle_id,
            session=bridge.session_id,
        )
    return Recovery(
        last.cycle_id,
        last.plan_id,
        last.last_step,
        tuple(sorted(held)),
        tuple(actions),
        message,
        tuple(c.cycle_id for c in pending),
    )


def record_acknowledgement(audit: AuditLog, rec: Recovery, session: str) -> None:
    """An operator of ``session`` has seen ``rec``: one row per cycle it covers."""
    for cid in rec.cycles or (rec.cycle_id,):
        audit.append(
            "recovery",
            {"event": "acknowledged", "message": rec.message},
            plan_id=rec.plan_id,
            command_id=cid,
            session=session,
        )
