"""The operator console: a viser app over :class:`~console.operator_session.OperatorSession`.

The session decides (control, selection, approval, modes, the dead-man, the gripper, a held
part, recovery); :mod:`console.panels` holds the widgets and their text; :mod:`console.layers`
draws the 3D view. This module only wires them: viser events go to the session with the
browser's client id, the session's events come back as drawing. Nothing here decides who may
do what: each browser gets its own Login folder (:mod:`console.login_panel`) whose presses go
to the session like the rest, and the websocket only opens for the console's own origin
(:mod:`console.web_guard`).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from console.app_names import ConsoleNames, client_id
from console.client_guard import DEFAULT_MAX_UPLOAD_BYTES, UploadGuard, only_values
from console.control import ControlError
from console.explain import ranked_table, stage_table, why_no_multi_text
from console.layers import Layers
from console.login_panel import LoginPanel
from console.logins import Logins
from console.markup import code_block, inert
from console.operator_session import OperatorSession
from console.panels import HITS_OF, Panels, cycle_text
from console.plan_view import Notice, PlanView, Selection, SessionListener
from console.scene_loading import GENERATED_CAMERA_HEIGHT, load_source
from console.web_guard import WebGuard, guarded_serve, is_loopback
from console.worker import PLANNERS, PlanJob, Planner, plan_in_process
from planner import MulticupError, PlannerConfig, Scene
from planner.sim.builtin import BUILTIN_SCENES
from robot_bridge.audit import AuditLog, default_audit_path
from robot_bridge.bridge import Bridge
from robot_bridge.cell_config import CellConfig

__all__ = ["ConsoleApp", "PlanView", "load_source"]


class ConsoleApp(ConsoleNames, SessionListener):
    """One console: a viser server, the operator session with its planner worker, the bridge
    and (by default) the embedded simulated cell. The shorter names (``app.view``,
    ``app.approve(client)``, ...) come from :class:`~console.app_names.ConsoleNames`."""

    def __init__(
        self,
        scene_source: str = "builtin:bin",
        cell: CellConfig | None = None,
        host: str = "127.0.0.1",
        port: int = 8080,
        embedded_sim: bool = True,
        audit_path: str | Path | None = None,
        config: PlannerConfig | None = None,
        extra_sources: list[str] | None = None,
        live: bool = False,
        camera_hz: float = 2.0,
        planner: str = "inprocess",
        affordance: str = "scene",
        logins: Logins | None = None,
        web: WebGuard | None = None,
        max_upload_bytes: int = DEFAULT_MAX_UPLOAD_BYTES,
    ) -> None:
        """``live``: plan the cell's camera stream (``multicup/<cell>/camera/depth``), every
        new frame at once, instead of a stored scene; with the embedded simulated cell its
        camera publishes ``scene_source``'s bin at ``camera_hz`` frames per second.
        ``planner``: ``"inprocess"`` plans here; ``"zenoh"`` sends every plan to the cell's
        planner service (``multicup planner serve``), with the same screens.
        ``affordance``: the map planned on from the start (the *Affordance map* selector's
        choices, "file" for the scene's own, or learned:FILE).
        ``logins``: who may steer (:class:`~console.logins.Logins`: a users file, or
        :meth:`~console.logins.Logins.dev_mode` for no login, loopback only); None: nobody can
        log in, browsers may only look and press E-STOP. ``web``: the websocket's allowed
        origins besides the console's own, and TLS (:class:`~console.web_guard.WebGuard`).
        ``max_upload_bytes``: the largest upload a browser may start
        (:class:`~console.client_guard.UploadGuard`; more is refused before it is buffered)."""
        import viser

        from console.session_planning import checked_affordance

        if planner not in PLANNERS:
            raise MulticupError(f"planner: found {planner!r}, expected one of {PLANNERS}")
        # Before the simulated cell starts: a bad name or model file leaves nothing running.
        affordance = checked_affordance(affordance)
        logins = logins if logins is not None else Logins(None)
        if logins.dev and not is_loopback(host):
            raise MulticupError(
                f"--dev on host {host!r}: refused, a console without logins may only listen on "
                "loopback (127.0.0.1, ::1 or localhost); drop --dev and log in with a users file"
            )
        web = web or WebGuard()
        cell = cell or CellConfig.load()
        scene, bin_sim = load_source(scene_source)
        sources = (
            [f"generated:{s}" for s in ("boxes", "fruits", "daily")]
            + [f"builtin:{n}" for n in BUILTIN_SCENES]
            + list(extra_sources or [])
        )
        self.sim: Any = None
        if embedded_sim:
            from robot_bridge.sim import SimCell

            # The router lives in the simulated cell: it starts before the bridge connects.
            if live:
                from robot_bridge.sim import bin_rerender

                rerender = (
                    None
                    if bin_sim is None
                    else bin_rerender(bin_sim, scene.name, GENERATED_CAMERA_HEIGHT)
                )
                self.sim = SimCell(cell, scene, camera_hz=camera_hz, rerender=rerender)
            else:
                self.sim = SimCell(cell, scene)
        self.audit = AuditLog(audit_path or default_audit_path())
        self.bridge = Bridge(cell, self.audit)
        # The console's own reads (frames for the live view, plans from the planner service)
        # go over its own identity: the bridge's commands the cell and reads no frames.
        self.zenoh_session: Any = None
        if planner == "zenoh" or live:
            from robot_bridge.network.zenoh_session import open_session

            self.zenoh_session = open_session(cell.zenoh, "client", identity="console")
        plans: Planner = plan_in_process
        if planner == "zenoh":
            from console.service_planner import ServicePlanner

            plans = ServicePlanner(self.zenoh_session, cell.name)
        self.planner = planner
        self.session = OperatorSession(
            cell,
            self.bridge,
            self.audit,
            scene,
            scene_source,
            bin_sim=bin_sim,
            config=config,
            sim=self.sim,
            sources=sources,
            listener=self,
            planner=plans,
            logins=logins,
        )
        self.session.use_affordance(affordance)
        self._drawn_scene: Scene | None = None
        self.web = web
        self.login_panels: dict[int, LoginPanel] = {}
        try:
            with guarded_serve(web, host, port):
                self.server = viser.ViserServer(
                    host=host, port=port, label="multicup", verbose=False
                )
        except BaseException:
            self.session.close()
            self.bridge.close()
            if self.sim is not None:
                self.sim.close()
            raise
        # Before any widget exists: a browser may set only widget values, and an upload is
        # checked at its start (size, control) before a byte of it is buffered.
        only_values(self.server)
        self.upload_guard = UploadGuard(
            self.server, self.session.check_upload, self._refuse_upload, max_upload_bytes
        )
        self.server.scene.set_up_direction("+z")
        # Clicks on the TCP markers are wired here, with the browser's id (see _draw_plan).
        self.layers = Layers(self.server.scene, cell, on_pick=None)
        self.panels = Panels(self.server.gui, self.session, self.layers.visible)
        self._wire()
        self.layers.draw_cell()
        self.layers.draw_arm(cell.home_q)
        self.server.on_client_connect(self._on_connect)
        self.server.on_client_disconnect(self._on_disconnect)
        self._closed = threading.Event()
        self._status_thread = threading.Thread(target=self._status_loop, daemon=True)
        self._status_thread.start()
        self.bridge.wait_ready(cell.liveliness_wait_s)
        self.state_changed()
        self.feed: Any = None
        self._timing = ""
        if live:
            from console.live import FrameFeed

            self.session.live = True
            self.feed = FrameFeed(self.zenoh_session, cell.name, self.session.set_frame)
        else:
            self.session.start()

    # -- wiring ----------------------------------------------------------------------------
    def _wire(self) -> None:
        p, s = self.panels, self.session

        def on(widget: Any, fn: Callable[..., Any], click: bool = False) -> None:
            def handler(e: Any) -> None:
                self._guard(e.client, fn)

            (widget.on_click if click else widget.on_update)(handler)

        on(p.btn_estop, s.estop, click=True)
        on(p.btn_release, s.release_estop, click=True)
        on(p.btn_control, s.take_control, click=True)
        on(p.btn_release_control, s.release_control, click=True)
        on(p.btn_approve, s.approve, click=True)
        on(p.btn_reject, s.reject, click=True)
        on(p.btn_prev, lambda c: s.select(c, s.selected_index() - 1), click=True)
        on(p.btn_next, lambda c: s.select(c, s.selected_index() + 1), click=True)
        on(p.btn_replan, s.request_replan, click=True)
        on(p.btn_place, lambda c: s.hold_action(c, "place"), click=True)
        on(p.btn_release_part, lambda c: s.hold_action(c, "release"), click=True)
        on(p.btn_ack, s.acknowledge_recovery, click=True)
        on(p.num_grasp, self._grasp_number)
        on(p.dd_mode, lambda c: s.set_mode(c, p.dd_mode.value))
        on(p.dd_scene, lambda c: s.set_scene_source(c, p.dd_scene.value))
        on(p.dd_gripper, lambda c: s.set_gripper(c, p.dd_gripper.value))
        on(p.dd_affordance, lambda c: s.set_affordance(c, p.dd_affordance.value))
        for w in p.param_widgets:
            on(w, lambda c: s.set_config(c, p.read_config(s.config)))
        p.up_scene.on_upload(lambda e: self._on_upload(e.client, p.up_scene.value))
        for name in p.cb_layers:
            p.cb_layers[name].on_update(self._layer_toggle(name))
        p.dd_hits.on_update(self._hits_changed)

    def _grasp_number(self, client: int) -> None:
        v = self.session.view
        want = self.panels.grasp_number(0 if v is None else v.count)
        if want != self.session.selected_index():
            self.session.select(client, want)

    def _layer_toggle(self, name: str) -> Callable[[Any], None]:
        # Looking is everyone's: layer toggles need no control, only a true or false.
        def toggle(e: Any) -> None:
            try:
                visible = self.panels.layer_visible(name)
            except MulticupError as exc:
                self._notify(e.client, "Refused", str(exc))
                self.panels.cb_layers[name].value = self.layers.visible[name]
                return
            self.layers.set_visible(name, visible)

        return toggle

    def _hits_changed(self, e: Any) -> None:
        try:
            self.panels.hits_of()
        except MulticupError as exc:
            self._notify(e.client, "Refused", str(exc))
            self.panels.dd_hits.value = HITS_OF[0]
            return
        self._redraw()

    def _guard(self, client: Any, fn: Callable[[int], Any]) -> None:
        """Run an operator action for ``client``; a refusal or an error becomes a notification
        (never a traceback) and the shared widgets are put back to the session's state, so
        that a watcher's change is undone for everyone."""
        try:
            fn(client_id(client))
            return
        except MulticupError as exc:  # ControlError included
            self._notify(client, "Refused", str(exc))
        except Exception as exc:  # the UI must survive; the operator sees what went wrong
            self._notify(client, "Error", f"{type(exc).__name__}: {exc}")
        self.panels.restore(self.session)

    def _notify(self, client: Any, title: str, body: str, color: Any = "red") -> None:
        targets = [client] if client is not None else list(self.server.get_clients().values())
        for c in targets:
            try:
                c.add_notification(title, body, color=color, auto_close_seconds=8.0)
            except Exception:
                pass

    def _refuse_upload(self, client: int, message: str) -> None:
        """The upload guard refused ``client``'s transfer: tell that browser only."""
        c = self.server.get_clients().get(client)
        if c is not None:
            self._notify(c, "Upload refused", message)

    def _on_upload(self, client: Any, file: Any) -> None:
        name = str(getattr(file, "name", "upload"))

        def do(cid: int) -> None:
            try:
                scene = self.session.upload(cid, name, file.content)
            except ControlError:
                raise
            except MulticupError as exc:
                self._notify(client, "Upload refused", str(exc))
                return
            self._notify(
                client, "Scene loaded", f"{name}: {scene.shape[1]}x{scene.shape[0]}", "green"
            )

        self._guard(client, do)

    # -- browsers --------------------------------------------------------------------------
    def _on_connect(self, client: Any) -> None:
        client.camera.position = (0.95, -0.5, 0.75)
        client.camera.look_at = (0.5, 0.0, 0.1)
        if not self.session.logins.dev:
            # Under the E-STOP and Release e-stop buttons, above the tabs.
            order = self.panels.btn_release.order + 0.5
            panel = LoginPanel(
                client,
                order,
                on_login=lambda user, pw: self._guard(
                    client, lambda c: self.session.login(c, user, pw)
                ),
                on_logout=lambda: self._guard(client, self.session.logout),
            )
            self.login_panels[int(client.client_id)] = panel
        self.state_changed()

    def _on_disconnect(self, client: Any) -> None:
        self.login_panels.pop(int(client.client_id), None)
        self.session.disconnect(client_id(client))

    def login_changed(self, client: int) -> None:
        panel = self.login_panels.get(client)
        if panel is not None:
            panel.show(self.session.logins.current(client))

    # -- SessionListener: the session's events become drawing ----------------------------------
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

    def _freshness(self) -> str:
        """Live mode: the frame's and the plan's age, and a warning when stale."""
        if self.feed is None:
            return ""
        from console.live import freshness_text

        v = self.session.view
        latest = self.feed.latest.frame_id if self.feed.latest is not None else None
        plan_age = None if v is None or v.frame_ts is None else time.time() - v.frame_ts
        return "\n\n" + freshness_text(
            self.feed.age_s(), None if v is None else v.frame_id, latest, plan_age
        )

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

    # -- drawing ---------------------------------------------------------------------------
    def _draw_plan(self, view: PlanView) -> None:
        self.layers.draw_plan(view.result, view.gripper, self._hits_orientation())
        # The TCP markers answer clicks with the browser's id: selecting is the holder's.
        for h in self.layers.handles["candidates"]:
            if str(getattr(h, "name", "")).endswith("/tcp"):
                h.on_click(self._on_marker_click)

    def _on_marker_click(self, event: Any) -> None:
        idx = getattr(event, "instance_index", None)
        if idx is not None:
            self._guard(event.client, lambda c: self.session.select(c, int(idx)))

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
        last_seq = 0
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
                events = self.audit.events(since=last_seq)
                if events:
                    last_seq = events[-1].seq
                    recent = self.audit.events(since=max(0, last_seq - 20))
                    # Rows quote whatever was recorded (reasons, names, ids): shown verbatim.
                    self.panels.md_audit.content = code_block(
                        (e.line() for e in recent), max_chars=150
                    )
            except Exception:
                continue

    def close(self) -> None:
        self._closed.set()
        if self.feed is not None:
            self.feed.close()
        self.session.close()
        if self.zenoh_session is not None:
            self.zenoh_session.close()
        self.bridge.close()
        if self.sim is not None:
            self.sim.close()
        self.server.stop()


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
