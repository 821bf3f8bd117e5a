"""Approval rows in the audit log: an operator's approval of exactly one grasp, and the check
that a pick runs only under an unused approval of exactly that grasp and the cell's gripper.
Every refusal is recorded (a ``fault`` row) before :class:`ApprovalError` is raised.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from planner.result import Grasp
from robot_bridge.audit import AuditLog
from robot_bridge.cycle.approval import grasp_hash, gripper_mismatch
from robot_bridge.errors import ApprovalError
from robot_bridge.protocol.messages import new_id

if TYPE_CHECKING:
    from planner.gripper import Gripper


def record_approval(
    audit: AuditLog,
    gripper: Gripper,
    frame_refusal: str,
    grasp: Grasp,
    plan_id: str,
    scene_id: str,
    session: str,
    mode: str,
    grasp_index: int | None,
    frame_id: str | None,
    frame_ts: float | None = None,
    scene_epoch: float | None = None,
) -> str:
    """Record the approval of ``grasp`` (camera frame) planned for ``gripper``; returns the
    approval id. Refused for a grasp of another gripper, and with ``frame_refusal`` (why the
    plan's camera frame ``frame_id`` is not approvable, :mod:`robot_bridge.cycle.scene_watch`;
    "" when it is). The record keeps the frame's capture time and the scene epoch."""
    mismatch = gripper_mismatch(grasp, gripper) or frame_refusal
    if mismatch:
        audit.append(
            "fault",
            {"what": "approval refused", "reason": mismatch, "grasp": grasp.to_dict()},
            plan_id=plan_id,
            session=session,
        )
        raise ApprovalError(f"approve: refused, {mismatch}")
    approval_id = new_id()
    audit.append(
        "approval",
        {
            "grasp": grasp.to_dict(),
            "grasp_hash": grasp_hash(grasp),
            "grasp_index": grasp_index,
            "gripper": {"name": gripper.name, "digest": getattr(gripper, "digest", "")},
            "scene_id": scene_id,
            "frame_id": frame_id,
            "frame_ts": frame_ts,
            "scene_epoch": scene_epoch,
            "mode": mode,
        },
        plan_id=plan_id,
        command_id=approval_id,
        session=session,
        # Nothing moves on it before the first command row, whose fsync covers it.
        sync=False,
    )
    return approval_id


def approval_for(
    audit: AuditLog, gripper: Gripper, approval_id: str, grasp: Grasp, plan_id: str, session: str
) -> Any:
    """The approval record of ``approval_id`` for exactly ``grasp`` of plan ``plan_id`` and
    ``gripper``, not yet used by a cycle; otherwise a recorded refusal."""

    def refuse(why: str) -> ApprovalError:
        audit.append(
            "fault",
            {"what": "execution refused", "approval": approval_id, "reason": why},
            plan_id=plan_id,
            session=session,
        )
        return ApprovalError(f"approval {approval_id!r}: {why}")

    approvals = audit.events(kind="approval", command_id=approval_id)
    if not approvals or approvals[0].plan_id != plan_id:
        raise refuse(f"no approval record for plan {plan_id!r}; nothing moves without one")
    if audit.events(kind="cycle", command_id=approval_id):
        raise refuse("already used by a cycle; approve again")
    approved = approvals[0].payload.get("grasp_hash")
    if approved is not None and approved != grasp_hash(grasp):
        raise refuse(
            "the grasp to execute differs from the approved one (pose, cups or gripper); "
            "approve the grasp you want"
        )
    mismatch = gripper_mismatch(grasp, gripper)
    if mismatch:
        raise refuse(mismatch)
    return approvals[0]
