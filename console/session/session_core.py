"""The operator session's state and its first rule: who holds control, and the mode.

:class:`SessionCore` holds what every part of the session reads (the cell, the bridge, the
plan on screen, the scene, the cycle thread) and decides control: one holder at a time, a
queue of browsers that asked, the operator dead-man (auto mode belongs to the browser that
switched it on and stops, recorded, when that browser no longer holds control) and, before
control, the role: every steering action asks :class:`~console.access.logins.Logins` first (who is
logged in on that browser, with which role; see :mod:`console.access.logins`). Planning
(:mod:`console.session.session_planning`) and picking
(:mod:`console.session.operator_session`) build on it.
"""

from __future__ import annotations

import math
import threading
import uuid
from abc import ABC, abstractmethod
from dataclasses import fields
from typing import TYPE_CHECKING, Any, Literal

from console.access.control import ControlArbiter
from console.access.logins import Login, LoginRefusedError, Logins
from console.session.plan_view import Notice, PlanView, SessionListener
from console.session.worker import PlanJob, Planner, PlanWorker, plan_in_process
from planner import Gripper, MulticupError, PlannerConfig, PlanResult, Scene
from planner.result import Grasp

if TYPE_CHECKING:
    from console.access.users import Role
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
    """The session's state, control and mode; see
    :class:`console.session.operator_session.OperatorSession` for the arguments. ``planner``
    plans a job (in-process by default, or a
    :class:`console.session.service_planner.ServicePlanner`). ``logins``: who may steer from
    which browser (:class:`~console.access.logins.Logins`); None: nobody can log in, so browsers
    may only look and press E-STOP (:data:`~console.session.plan_view.LOCAL` always may act)."""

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
        logins: Logins | None = None,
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
        self.logins = logins if logins is not None else Logins(None)
        self.mode: Mode = "manual"
        self.auto_owner: int | None = None
        # Who switched auto on, as recorded then: their login may have ended by the time it stops.
        self.auto_session = ""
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
        # the frame it was made from, and its approval names it (approved by scene epoch).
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

    # -- logins ----------------------------------------------------------------------------
    def who(self, client: int) -> str:
        """The session recorded with ``client``'s actions: ``alice (operator) browser-3``,
        ``browser-3`` (not logged in, or --dev) or ``console``
        (:data:`~console.session.plan_view.LOCAL`)."""
        return self.logins.session_name(client)

    def _steer(self, client: int, action: str, role: Role = "operator") -> None:
        """Raise unless ``client`` may do ``action``: logged in with ``role`` (or higher; see
        :mod:`console.access.logins`) and holding control. Expired logins end (and lose control)
        first, so an expired browser is told so."""
        self.expire_logins()
        self.logins.require(client, action, role)
        self.arbiter.check(client, action)

    def login(self, client: int, user: str, password: str) -> Login:
        """``client`` logs in (recorded, refusals too:
        :class:`~console.access.logins.LoginRefusedError` says the same whether the user exists or
        not). Logging in as someone else on a browser that held control releases it: control was the
        other person's."""
        try:
            new, old = self.logins.login(client, user, password)
        except LoginRefusedError as exc:
            self.audit.append(
                "state",
                {
                    "what": "login refused",
                    "user": user[:64],  # what was typed, bounded: a row, not a dump
                    "client": client,
                    "reason": exc.reason,
                },
                session=self.who(client),
            )
            raise
        if old is not None and old.user != new.user:
            self._login_ended(old, f"'{new.user}' logged in on the same browser")
        self.audit.append(
            "state",
            {"what": "login", "user": new.user, "role": new.role, "client": client},
            session=new.session_name,
        )
        self._tell(client, "Logged in", f"{new.user} ({new.role})", "green")
        self.listener.login_changed(client)
        self.listener.state_changed()
        return new

    def logout(self, client: int) -> None:
        """``client`` logs out: its control is released (to the first who asked)."""
        login = self.logins.logout(client)
        if login is not None:
            self._login_ended(login, "logged out")
        self.listener.login_changed(client)

    def expire_logins(self) -> None:
        """End the logins past their idle time or lifetime (see
        :class:`~console.access.logins.Logins`); called before every steering action and by the
        screen's status loop."""
        for login, why in self.logins.expire():
            self._login_ended(login, why)
            self._tell(login.client, "Logged out", f"{why}; log in again to steer")
            self.listener.login_changed(login.client)

    def _login_ended(self, login: Login, why: str) -> None:
        """Record that ``login`` ended; its browser loses control and its place in the queue."""
        self.audit.append(
            "state",
            {
                "what": "logout",
                "user": login.user,
                "role": login.role,
                "client": login.client,
                "reason": why,
            },
            session=login.session_name,
        )
        with self._lock:
            was = self.arbiter.holds(login.client)
            new = self.arbiter.disconnect(login.client)
            if was:
                self._control_left(login.client, new, why, login.session_name)
        if was and new is not None:
            self._tell(new, "Control", "You now hold control.", "green")
        self.listener.state_changed()

    # -- control ---------------------------------------------------------------------------
    def take_control(self, client: int) -> bool:
        """Take control if free (True); otherwise the request is queued and the holder asked.
        Only an operator or engineer may (see :mod:`console.access.logins`)."""
        self.expire_logins()
        self.logins.require(client, "take control", "operator")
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
        the next pick, and both are recorded; a cycle under way finishes. Its login ends."""
        who = self.who(client)
        login = self.logins.forget(client)
        if login is not None:
            self.audit.append(
                "state",
                {
                    "what": "logout",
                    "user": login.user,
                    "role": login.role,
                    "client": client,
                    "reason": "connection lost",
                },
                session=who,
            )
        with self._lock:
            was = self.arbiter.holds(client)
            new = self.arbiter.disconnect(client)
            if was:
                self._control_left(client, new, "connection lost", who)
        if was:
            self._tell(
                None,
                "Control lost",
                f"Browser {client} disconnected while holding control; "
                + ("nobody holds control now." if new is None else f"browser {new} holds it now."),
                "yellow",
            )
        self.listener.state_changed()

    def _control_left(self, client: int, new: int | None, why: str, who: str | None = None) -> None:
        """Record that ``client`` (recorded as ``who``, by default :meth:`who`) no longer holds
        control; stop auto mode if it was theirs."""
        who = who or self.who(client)
        what = "control released" if why == "released" else "control lost"
        self.audit.append(
            "state",
            {"what": what, "client": client, "new_holder": new, "reason": why},
            session=who,
        )
        if self.mode == "auto":
            self._stop_auto(f"{who} no longer holds control ({why})")

    def _stop_auto(self, reason: str) -> None:
        """Back to manual before the next pick; recorded and shown to everyone."""
        with self._lock:
            if self.mode != "auto":
                return
            owner = self.auto_owner
            session = self.auto_session or (self.who(owner) if owner is not None else "console")
            self.mode = "manual"
            self.auto_owner = None
            self.auto_session = ""
            self.audit.append(
                "state",
                {"what": "mode", "mode": "manual", "reason": reason},
                session=session,
            )
        self._tell(None, "Auto mode stopped", reason, "yellow")
        self.listener.state_changed()
