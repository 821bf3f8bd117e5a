"""What the operator session shows and tells: the plan on screen, the selection, notices, and
the listener interface the screen implements. No viser here, no decisions."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from planner import Gripper, PlanResult
from planner.result import Grasp

if TYPE_CHECKING:
    from console.session.worker import PlanJob
    from robot_bridge.reachability import Reach

LOCAL = -1
"""Client id of the console process's own operator: no browser (scripts, tests)."""


def session_name(client: int) -> str:
    """The operator session recorded with an action of a browser nobody is logged in on:
    ``browser-<id>``, or ``console`` for :data:`LOCAL`. Never ``browser--1``: a pick is always
    traceable. With a login the session names the person too
    (:attr:`console.access.logins.Login.session_name`, ``alice (operator) browser-3``)."""
    return "console" if client == LOCAL else f"browser-{client}"


@dataclass
class PlanView:
    """The plan on screen: result, ids, the gripper it was made for, selection and
    reachability notes (grasp index -> "ok", "unreachable", "rejected"); in live mode the
    frame it was planned from (id and capture time, Unix seconds)."""

    result: PlanResult
    plan_id: str
    scene_id: str
    gripper: Gripper
    selected: int = 0
    notes: dict[int, str] = field(default_factory=dict)
    plan_ms: float = 0.0
    draw_ms: float = 0.0
    frame_id: str | None = None
    frame_ts: float | None = None
    reach_checked: dict[int, tuple[int, bytes, Any]] = field(default_factory=dict)
    """Grasp index -> (id of the reachability model, arm joints as bytes, its answer): the
    first selection reuses the check that chose it while the arm has not moved."""

    @property
    def count(self) -> int:
        """How many ranked grasps there are to select from."""
        rk = self.result.ranked
        return 0 if rk is None else rk.count

    def grasp(self, index: int) -> Grasp:
        assert self.result.ranked is not None
        return self.result.ranked.grasp(index, self.gripper.valve_channels)


@dataclass(frozen=True)
class Selection:
    """The selected grasp as shown.

    Attributes:
        index: 0-based rank of the grasp.
        count: grasps in the ranked list.
        grasp: the grasp (camera frame), with the plan's gripper's valve channels.
        reach: the reachability answer from the arm's current joints.
    """

    index: int
    count: int
    grasp: Grasp
    reach: Reach


@dataclass(frozen=True)
class Notice:
    """A message for the operators, shown as a notification: its title and body are plain text
    in the browser (never markdown or HTML; see :mod:`console.screen.markup`), so they carry outside
    strings as they are.

    Attributes:
        client: the browser it is for; None for every browser.
        title: short headline.
        body: what happened and what to do.
        color: viser notification colour name.
    """

    client: int | None
    title: str
    body: str
    color: str = "red"


class SessionListener:
    """What the session tells its screen. Every method may be called from any thread
    (planner worker, cycle thread, viser's handlers); the defaults do nothing."""

    def notice(self, n: Notice) -> None:
        """Show a notification."""

    def plan_ready(self, view: PlanView, job: PlanJob) -> None:
        """A new plan replaced the old one: draw its layers and texts (selection follows)."""

    def plan_failed(self, message: str) -> None:
        """Planning raised; ``message`` says why."""

    def plan_timed(self, view: PlanView) -> None:
        """The plan and its selection are drawn; ``view.plan_ms`` and ``draw_ms`` are set."""

    def selection_changed(self, view: PlanView, selection: Selection | None) -> None:
        """The selection moved (None: there is no grasp to select)."""

    def state_changed(self) -> None:
        """Control, mode, e-stop, liveliness, part held, recovery, gripper, scene or
        parameters changed: refresh the status line and the shared widgets."""

    def cycle_progress(self) -> None:
        """A pick step finished or the cycle ended."""

    def login_changed(self, client: int) -> None:
        """``client`` logged in or out, or its login expired: refresh its Login folder."""
