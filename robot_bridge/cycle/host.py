"""What a pick cycle needs from the bridge that runs it: :class:`CycleHost`, and what the safe
state needs from the sequence it stops: :class:`CycleRun`.

The cycle's modules (:mod:`robot_bridge.cycle.pick_sequence`, :mod:`~robot_bridge.cycle.safe_state`,
:mod:`~robot_bridge.cycle.recovery`) are written against these protocols, so that they never
import :class:`robot_bridge.bridge.Bridge`, which sits above them and satisfies both by shape.
"""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np

from planner.result import Grasp
from robot_bridge.audit import AuditLog
from robot_bridge.cell_config import CellConfig
from robot_bridge.cycle.held_cups import HeldCups
from robot_bridge.protocol.keys import Keys
from robot_bridge.protocol.messages import Ack, Message
from robot_bridge.reachability import Reach, Reachability


class CycleRun(Protocol):
    """A running sequence as the safe state sees it: its ids, a pick's grasp (camera frame,
    None otherwise) and its valve command."""

    cycle_id: str
    plan_id: str
    scene_id: str
    session: str
    grasp: Grasp | None

    def valve(self, cups: dict[str, str], abortable: bool = True) -> dict[str, Any]:
        """Send a valve command (empty map: report only); returns the per-cup state."""
        ...


class CycleHost(Protocol):
    """The bridge as a cycle sees it: the cell, its record, what it hears from the controllers
    and how it sends them one command."""

    cell: CellConfig
    keys: Keys
    audit: AuditLog
    reach: Reachability
    last_reach: Reach | None
    session_id: str
    alive: dict[str, bool]
    held_cups: HeldCups

    @property
    def held(self) -> tuple[int, ...]:
        """The cups that hold a part."""
        ...

    def current_q(self) -> np.ndarray:
        """The arm's last reported joints, (n_joints,) radians."""
        ...

    def wait_ready(self, timeout: float | None = None) -> bool:
        """Wait until both controllers are alive."""
        ...

    def abort_reason(self) -> str:
        """Why the running cycle must stop ("" while it may go on)."""
        ...

    def engage(self, cups: list[int]) -> None:
        """The running sequence switches ``cups`` on."""
        ...

    def disengage(self) -> None:
        """The running sequence has switched its cups off."""
        ...

    def note_valves(self, cups: dict[str, Any]) -> None:
        """A valve report received as an ack."""
        ...

    def command(
        self,
        key: str,
        msg: Message,
        timeout: float,
        who: str,
        seq: CycleRun,
        abortable: bool = True,
    ) -> Ack:
        """Send one command of ``seq`` and wait for its acknowledgement; raises
        :class:`~robot_bridge.errors.CycleStoppedError` when none comes."""
        ...

    def scene_changed(self, cause: str) -> None:
        """The bin changed now (a sequence moved something): plans of older frames are stale."""
        ...

    def safe_state(self, seq: CycleRun, reason: str) -> str:
        """Bring the cell to the safe state after ``seq`` stopped; returns where the arm
        stopped (one line)."""
        ...
