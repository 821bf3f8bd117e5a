"""The operator session's state and its first rule: who holds control, and the mode.

:class:`SessionCore` holds what every part of the session reads (the cell, the bridge, the
plan on screen, the scene, the cycle thread) and decides control: one holder at a time, a
queue of browsers that asked, the operator dead-man (auto mode belongs to the browser that
switched it on and stops, recorded, when that browser no longer holds control). Planning
(:mod:`console.session_planning`) and picking (:mod:`console.operator_session`) build on it.
"""

from __future__ import annotations

import math
import threading
import uuid
from abc import ABC, abstractmethod
from dataclasses import fields
from typing import TYPE_CHECKING, Any, Literal

from console.control import ControlArbiter
from console.plan_view import Notice, PlanView, SessionListener, session_name
from console.worker import PlanJob, Planner, PlanWorker, plan_in_process
from planner import Gripper, MulticupError, PlannerConfig, PlanResult, Scene
from planner.result import Grasp

if TYPE_CHECKING:
    from robot_bridge.audit import AuditLog
    from robot_bridge.bridge import Bridge, CycleReport, StepReport
    from robot_bridge.cell_config import CellConfig
    from robot_bridge.reachability import Reachability

Mode = Literal["manual", "auto"]


def same_config(a: PlannerConfig, b: PlannerConfig) -> bool:
    """Equal up to float rounding: a widget that shows mm gives back metres a bit off."""
    for f in fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, float) and isinstance(y, float):
            if not math.isclose(x, y, rel_tol=1e-9, abs_tol=1e-12):
                return False
        elif x != y:
            return False
    return True


class SessionCore(ABC):
    """The session's state, control and mode; see :class:`console.operator_session.OperatorSession`
    for the arguments. ``planner`` plans a job (in-process by default, or a
    :class:`console.service_planner.ServicePlanner`)."""

    def __init__(
        self,
        cell: CellConfig,
        bridge: Bridge,
        audit: AuditLog,
        scene: Scene,
        source: str,
        bin_sim: Any = None,
        config: PlannerConfig | None = None,
        sim: Any = None,
        reach: Reachability | None = None,
        sources: list[str] | None = None,
        listener: SessionListener | None = None,
        planner: Planner = plan_in_process,
    ) -> None:
        if reach is None:
            from robot_bridge.reachability import Reachability

            reach = Reachability(cell)
        self.cell = cell
        self.bridge = bridge
        self.audit = audit
        self.sim = sim
        self.reach = reach
        self.config = config or PlannerConfig(nms=True)
        self.listener = listener or SessionListener()
        self.arbiter = ControlArbiter()
        self.mode: Mode = "manual"
        self.auto_owner: int | None = None
        self.view: PlanView | None = None
        # Why the newest plan request failed ("" when it did not): the plan on screen may be
        # of an older scene then, so nothing is approved until a plan succeeds.
        self.plan_error = ""
        self.scene = scene
        self.bin_sim = bin_sim
        self.source = source
        self.scene_id = self._new_scene_id(scene)
        self.sources = list(sources or [])
        if source not in self.sources:
            self.sources.insert(0, source)
        self.uploads: dict[str, Scene] = {}
        self.cycle_thread: threading.Thread | None = None
        self.cycle_steps: list[StepReport] = []
        self.last_report: CycleReport | None = None
        self.held_pick: tuple[Grasp, PlanView] | None = None
        self.plan_times: list[float] = []
        # Live mode: the scene is the camera's newest frame (set_frame); each plan remembers
        # the frame it was made from, and its approval names it (stale plans are refused).
        self.live = False
        self.frame: Any = None
        # The affordance map planned on: "scene" (the scene's own: the file's, or a generated
        # bin's ground truth), "analytic" or "learned"; base_scene keeps the scene's own map.
        self.affordance = "scene"
        # A learned:FILE map chosen at start (``multicup console --affordance``) joins the
        # selector's choices.
        self.extra_affordances: tuple[str, ...] = ()
        self.base_scene = scene
        # One lock for every decision that may start a pick, so that a lost holder and an
        # auto step cannot interleave between the check and the approval.
        self._lock = threading.RLock()
        self.worker = PlanWorker(self._on_plan, planner)
        bridge.listeners.append(self._on_bridge)

    @staticmethod
    def _new_scene_id(scene: Scene) -> str:
        return f"{scene.name}-{uuid.uuid4().hex[:8]}"

    @abstractmethod
    def _on_plan(
        self, job: PlanJob, result: PlanResult | None, error: Exception | None, ms: float
    ) -> None:
        """A plan finished (or failed) in the planner thread."""

    def close(self) -> None:
        self.worker.close()

    # -- what the screen reads -------------------------------------------------------------
    @property
    def gripper(self) -> Gripper:
        """The one gripper: the cell's, as the bridge and the simulated cell have it."""
        return self.cell.gripper

    @property
    def held(self) -> tuple[int, ...]:
        """Cups holding a part now (empty normally)."""
        return tuple(self.bridge.held)

    @property
    def recovery(self) -> Any:
        """The unfinished cycle the bridge found on start, until acknowledged (else None)."""
        return self.bridge.recovery

    def cycle_running(self) -> bool:
        return self.cycle_thread is not None and self.cycle_thread.is_alive()

    def selected_index(self) -> int:
        return self.view.selected if self.view is not None else 0

    def _check_idle(self, action: str) -> None:
        if self.cycle_running():
            raise MulticupError(f"{action}: refused, a pick cycle is running; wait for it")
        if self.held:
            raise MulticupError(
                f"{action}: refused, a part is held on cups {list(self.held)}; place or "
                "release it first"
            )

    # -- notices ---------------------------------------------------------------------------
    def _tell(self, client: int | None, title: str, body: str, color: str = "red") -> None:
        self.listener.notice(Notice(client, title, body, color))

    def _on_bridge(self, what: str, data: Any) -> None:
        if what in ("alive", "estop", "held", "recovery"):
            self.listener.state_changed()

    # -- control ---------------------------------------------------------------------------
    def take_control(self, client: int) -> bool:
        """Take control if free (True); otherwise the request is queued and the holder asked."""
        got = self.arbiter.request(client)
        if got:
            self._tell(client, "Control", "You hold control.", "green")
        else:
            holder = self.arbiter.state.holder
            self._tell(
                client,
                "Control requested",
                f"Browser {holder} holds control; they were asked to hand over.",
                "yellow",
            )
            self._tell(
                holder,
                "Control requested",
                f"Browser {client} asks for control: press 'Release control' to hand over.",
                "yellow",
            )
        self.listener.state_changed()
        return got

    def release_control(self, client: int) -> int | None:
        """The holder hands control to the first who asked (or to nobody); returns the new
        holder. Auto mode stops: it belongs to the browser that switched it on."""
        with self._lock:
            was = self.arbiter.holds(client)
            new = self.arbiter.release(client)
            if was:
                self._control_left(client, new, "released")
        if was and new is not None:
            self._tell(new, "Control", "You now hold control.", "green")
        self.listener.state_changed()
        return new

    def disconnect(self, client: int) -> None:
        """A browser's connection is lost. For the holder this is the operator dead-man:
        control is released (to the first waiting browser, if any), auto mode stops before
        the next pick, and both are recorded; a cycle under way finishes."""
        with self._lock:
            was = self.arbiter.holds(client)
            new = self.arbiter.disconnect(client)
            if was:
                self._control_left(client, new, "connection lost")
        if was:
            self._tell(
                None,
                "Control lost",
                f"Browser {client} disconnected while holding control; "
                + ("nobody holds control now." if new is None else f"browser {new} holds it now."),
                "yellow",
            )
        self.listener.state_changed()

    def _control_left(self, client: int, new: int | None, why: str) -> None:
        """Record that ``client`` no longer holds control; stop auto mode if it was theirs."""
        what = "control lost" if why == "connection lost" else "control released"
        self.audit.append(
            "state",
            {"what": what, "client": client, "new_holder": new, "reason": why},
            session=session_name(client),
        )
        if self.mode == "auto":
            self._stop_auto(f"{session_name(client)} no longer holds control ({why})")

    def _stop_auto(self, reason: str) -> None:
        """Back to manual before the next pick; recorded and shown to everyone."""
        with self._lock:
            if self.mode != "auto":
                return
            owner = self.auto_owner
            self.mode = "manual"
            self.auto_owner = None
            self.audit.append(
                "state",
                {"what": "mode", "mode": "manual", "reason": reason},
                session=session_name(owner) if owner is not None else "console",
            )
        self._tell(None, "Auto mode stopped", reason, "yellow")
        self.listener.state_changed()
