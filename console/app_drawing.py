"""The session's events become drawing: :class:`SessionDrawing` is the
:class:`~console.session.plan_view.SessionListener` half of
:class:`~console.app.ConsoleApp` (the plan's layers and texts, the selection, the status line,
the cycle table, notifications) and its status loop (the arm during a cycle, the live view's
freshness, the audit rows). It decides nothing; the widgets' presses are wired by
:mod:`console.app_wiring`."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np

from console.screen.explain import ranked_table, stage_table, why_no_multi_text
from console.screen.markup import code_block, inert
from console.screen.panels import cycle_text
from console.session.plan_view import Notice, PlanView, Selection, SessionListener

if TYPE_CHECKING:
    from console.screen.layers import Layers
    from console.screen.login_panel import LoginPanel
    from console.screen.panels import Panels
    from console.session.live import FrameFeed
    from console.session.operator_session import OperatorSession
    from console.session.worker import PlanJob
    from planner import Scene
    from robot_bridge.audit import AuditLog
    from robot_bridge.bridge import Bridge


class SessionDrawing(SessionListener):
    """Mixed into :class:`~console.app.ConsoleApp`, which sets the attributes below."""

    server: Any
    session: OperatorSession
    panels: Panels
    layers: Layers
    bridge: Bridge
    audit: AuditLog
    feed: FrameFeed | None
    login_panels: dict[int, LoginPanel]
    _drawn_scene: Scene | None
    _timing: str
    _closed: threading.Event
    _on_marker_click: Callable[[Any], None]
    """A click on a TCP marker (:class:`~console.app_wiring.Wiring`): selects that grasp."""

    # -- SessionListener -----------------------------------------------------------------------
    def notice(self, n: Notice) -> None:
        if n.client is None:
            self._notify(None, n.title, n.body, n.color)
            return
        c = self.server.get_clients().get(n.client)
        if c is not None:
            self._notify(c, n.title, n.body, n.color)

    def plan_ready(self, view: PlanView, job: PlanJob) -> None:
        result = view.result
        if job.scene is not self._drawn_scene:
            self.layers.draw_scene(job.scene)
            self._drawn_scene = job.scene
        if result.kind != "multi" and not self.layers.visible["dropped"]:
            # Show what the normal check dropped: the engineer's first question.
            self.panels.cb_layers["dropped"].value = True
            self.layers.set_visible("dropped", True)
        self._draw_plan(view)
        self.panels.md_why.content = why_no_multi_text(result, job.config) or (
            f"Multiple-cup grasp found: {view.count} candidates."
        )
        self.panels.md_trace.content = stage_table(result) + _planned_by(result)
        self.panels.plot(result)

    def plan_failed(self, message: str) -> None:
        self.panels.md_timing.content = f"planning failed: {inert(message)}"

    def plan_timed(self, view: PlanView) -> None:
        worker = getattr(view.result.artifacts, "worker", None)
        where = "" if worker is None else f" on planner worker {inert(worker)}"
        self._timing = (
            f"plan {view.result.total_ms:.0f} ms{where} (request to result "
            f"{view.plan_ms:.0f} ms), draw {view.draw_ms:.0f} ms"
        )
        self.panels.md_timing.content = self._timing + self._freshness()

    def selection_changed(self, view: PlanView, selection: Selection | None) -> None:
        ranked = ranked_table(view.result, view.selected, reach_notes=view.notes)
        self.panels.show_selection(view, selection, ranked)
        if selection is None:
            return
        self.layers.draw_selected(view.result, view.gripper, view.selected)
        r = selection.reach
        if r.reachable and r.q_grasp is not None and not self.session.cycle_running():
            self.layers.draw_arm(r.q_grasp)
        if self.panels.dd_hits.value == "selected grasp":
            self._draw_plan(view)

    def state_changed(self) -> None:
        self.panels.show_state(self.session)
        self.panels.sync(self.session)

    def cycle_progress(self) -> None:
        s = self.session
        self.panels.md_cycle.content = cycle_text(
            s.cycle_steps, s.last_report, s.cycle_running(), self.bridge.valve_state, s.gripper
        )

    def login_changed(self, client: int) -> None:
        panel = self.login_panels.get(client)
        if panel is not None:
            panel.show(self.session.logins.current(client))

    # -- drawing -------------------------------------------------------------------------------
    def _notify(self, client: Any, title: str, body: str, color: Any = "red") -> None:
        targets = [client] if client is not None else list(self.server.get_clients().values())
        for c in targets:
            try:
                c.add_notification(title, body, color=color, auto_close_seconds=8.0)
            except Exception:
                pass

    def _freshness(self) -> str:
        """Live mode: the frame's and the plan's age, and whether the bridge would approve the
        selected grasp of the plan on screen (its rule, its answer)."""
        if self.feed is None:
            return ""
        from console.session.live import freshness_text

        v = self.session.view
        plan_age = None if v is None or v.frame_ts is None else time.time() - v.frame_ts
        refusal = None
        if v is not None and v.frame_id is not None:
            grasp = v.grasp(v.selected) if 0 <= v.selected < v.count else None
            refusal = self.bridge.approvability(v.frame_id, grasp)
        return "\n\n" + freshness_text(self.feed.age_s(), plan_age, refusal)

    def _draw_plan(self, view: PlanView) -> None:
        self.layers.draw_plan(view.result, view.gripper, self._hits_orientation())
        # The TCP markers answer clicks with the browser's id: selecting is the holder's.
        for h in self.layers.handles["candidates"]:
            if str(getattr(h, "name", "")).endswith("/tcp"):
                h.on_click(self._on_marker_click)

    def _hits_orientation(self) -> int | None:
        v = self.session.view
        if self.panels.dd_hits.value != "selected grasp" or v is None:
            return None
        rk = v.result.ranked
        art = v.result.artifacts
        if rk is None or rk.count == 0 or rk.kind != "multi" or art.orientations is None:
            return None
        angles = np.degrees(
            np.stack([art.orientations.phi, art.orientations.theta, art.orientations.gamma], axis=1)
        )
        d = np.abs(angles - rk.angles_deg[v.selected]).sum(axis=1)
        return int(np.argmin(d))

    def _redraw(self) -> None:
        v = self.session.view
        if v is not None:
            self._draw_plan(v)
            self.layers.draw_selected(v.result, v.gripper, v.selected)

    def _status_loop(self) -> None:
        """Four times a second until closed: logins expire, the arm moves during a cycle, the
        live view's ages, the newest audit rows (read from the end of the log, whatever its
        length)."""
        last_seq = -1
        while not self._closed.wait(0.25):
            try:
                self.session.expire_logins()  # an expired login loses control even when idle
                if self.session.cycle_running():
                    s = self.bridge.arm_state
                    if s is not None:
                        self.layers.draw_arm(np.asarray(s.q))
                    self.cycle_progress()
                if self.feed is not None:
                    self.panels.md_timing.content = self._timing + self._freshness()
                seq = self.audit.last_seq()
                if seq != last_seq:
                    last_seq = seq
                    recent = self.audit.tail(20)
                    # Rows quote whatever was recorded (reasons, names, ids): shown verbatim.
                    self.panels.md_audit.content = code_block(
                        (e.line() for e in recent), max_chars=150
                    )
            except Exception:
                continue


def _planned_by(result: Any) -> str:
    """Under the stage table: which layers a plan made by the planner service lacks."""
    worker = getattr(result.artifacts, "worker", None)
    if worker is None:
        return ""
    return (
        f"\n\nPlanned by the planner service (worker {inert(worker)}); the kernel hits and the "
        "hits the normal check dropped are not sent, so those two layers stay empty (start the "
        "console with `--planner inprocess` to see them)."
    )
