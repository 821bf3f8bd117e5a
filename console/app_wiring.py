"""Browsers' presses go to the session: :class:`Wiring` is the half of
:class:`~console.app.ConsoleApp` that connects viser's widget events, uploads, marker clicks
and each browser's Login folder to :class:`~console.session.operator_session.OperatorSession`,
with the browser's client id. :meth:`Wiring._guard` turns a refusal or an error into a
notification and puts the shared widgets back. Nothing here decides who may do what: the
session does."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from console.access.control import ControlError
from console.app_drawing import SessionDrawing
from console.app_names import client_id
from console.screen.login_panel import LoginPanel
from console.screen.panels import HITS_OF
from planner import MulticupError


class Wiring(SessionDrawing):
    """Mixed into :class:`~console.app.ConsoleApp`; :meth:`_wire` runs once the panels exist."""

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

    def _on_marker_click(self, event: Any) -> None:
        idx = getattr(event, "instance_index", None)
        if idx is not None:
            self._guard(event.client, lambda c: self.session.select(c, int(idx)))

    # -- browsers ------------------------------------------------------------------------------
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
