"""The safe-state rule, applied to a stopped sequence and to a crash recovery alike (issues 10,
13): stop the arm; keep every cup that holds a part on; switch every other cup off; say where
the arm stopped. See :mod:`robot_bridge.cycle.pick_sequence` for when it applies.
"""

from __future__ import annotations

import numpy as np

from robot_bridge.cycle.host import CycleHost, CycleRun
from robot_bridge.errors import CycleStoppedError
from robot_bridge.protocol.messages import ArmCommand, new_id


def secure(bridge: CycleHost, seq: CycleRun) -> tuple[np.ndarray | None, list[str]]:
    """Stop the arm; from a fresh valve report, every engaged cup reporting a part joins the
    held cups (a held cup stays held while it is on); every other cup that is on goes off.
    Returns the joints the arm stopped at ((n_joints,) radians, None when unknown) and what was
    done, one text per action. Nothing here is abortable: the safe state must be reached."""
    q_stop: np.ndarray | None = None
    actions: list[str] = []
    if bridge.alive.get("arm"):
        try:
            stop = ArmCommand(new_id(), seq.plan_id, seq.scene_id, seq.session, "stop", [], 0)
            ack = bridge.command(bridge.keys.arm_cmd, stop, 1.0, "arm", seq, abortable=False)
            actions.append("arm stopped" if ack.ok else f"arm stop {ack.status}")
            q = ack.state.get("q") if isinstance(ack.state, dict) else None
            if isinstance(q, list) and len(q) == len(bridge.cell.home_q):
                q_stop = np.asarray(q, dtype=np.float64)
        except CycleStoppedError as exc:
            actions.append(f"arm stop failed: {exc}")
    else:
        actions.append("arm controller not alive: no stop could be sent")
    if not bridge.alive.get("valve"):
        actions.append("valve controller not alive: valve state unknown")
        return q_stop, actions
    try:
        cups = seq.valve({}, abortable=False)  # fresh: which cups hold a part now
        held = bridge.held_cups.settle(cups)
        off = {str(i): "off" for i, c in cups.items() if c.get("on") and int(i) not in held}
        if off:
            seq.valve(off, abortable=False)
        actions.append(f"cups {sorted(int(k) for k in off)} off" if off else "no cup on")
        if held:
            actions.append(f"cups {sorted(held)} left on: they hold a part")
    except (CycleStoppedError, ValueError, AttributeError) as exc:
        actions.append(f"valve state unknown: {exc}")
    return q_stop, actions


def where_stopped(
    bridge: CycleHost, seq: CycleRun, q: np.ndarray | None, held: tuple[int, ...]
) -> str:
    """One line for the operator: where the TCP stopped (base frame, metres), how far above
    the grasp of a pick, and which cups hold a part. ``q``: (n_joints,) radians, None for the
    arm's last reported joints."""
    if q is None:
        q = bridge.current_q()
    try:
        T = bridge.reach.fk_tcp(q)
    except Exception:
        return f"arm at q = {np.round(q, 3).tolist()} rad"
    where = f"arm stopped with the TCP at {np.round(T[:3, 3], 3).tolist()} m (base frame)"
    grasp = seq.grasp
    if grasp is not None:
        try:
            G = bridge.reach.camera_to_base(grasp.position, grasp.rotation)
            where += f", {(T[2, 3] - G[2, 3]) * 1000:.0f} mm above the grasp pose"
        except Exception:
            pass
    if held:
        where += f"; part held on cups {list(held)}: place or release it"
    return where
