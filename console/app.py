"""The operator console: a viser app over the planner and the robot bridge.

It shows what the planner saw and decided (layers, trace, ranked list, why no multiple-cup
grasp), lets the browser that holds control approve, reject or skip a grasp (manual mode) or let
the cell pick on its own (auto mode), and always offers the e-stop. Planning runs off the event
loop; every approval goes through the bridge and its reachability check.
"""

from __future__ import annotations

import io
import tempfile
import threading
import time
import uuid
import zipfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from console.control import ControlArbiter, ControlError
from console.explain import ranked_table, stage_table, why_no_multi
from console.layers import LAYERS, Layers
from console.worker import PlanJob, PlanWorker
from planner import Gripper, MulticupError, PlannerConfig, PlanResult, Scene
from planner.gripper import preset_names
from planner.scenes import BUILTIN_SCENES
from planner.scenes.editing import remove_picked
from robot_bridge.audit import AuditLog
from robot_bridge.bridge import Bridge, CycleReport, StepReport
from robot_bridge.cell_config import CellConfig
from robot_bridge.reachability import Reachability

GENERATED_CAMERA_HEIGHT = 0.8
"""The default cell's camera hangs 0.8 m above its tote floor."""


def load_source(source: str) -> tuple[Scene, Any]:
    """The scene, and for ``generated:SET[:SEED]`` the MuJoCo bin behind it (else None), so
    that picked objects can leave the bin and the rest resettle."""
    from planner.cli import GENERATED_PREFIX, parse_generated, resolve_scene

    if source.startswith(GENERATED_PREFIX):
        from planner.scenes.bins import generate_bin

        obj_set, seed = parse_generated(source)
        return generate_bin(obj_set, seed, camera_height=GENERATED_CAMERA_HEIGHT)
    return resolve_scene(source), None


@dataclass
class PlanView:
    """The plan on screen: result, ids, selection and reachability notes."""

    result: PlanResult
    plan_id: str
    scene_id: str
    selected: int = 0
    notes: dict[int, str] = field(default_factory=dict)
    plan_ms: float = 0.0
    draw_ms: float = 0.0


class ConsoleApp:
    """One console: a viser server, the planner worker, the bridge and (by default) the
    embedded simulated cell."""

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
    ) -> None:
        import viser

        from robot_bridge.cli import default_audit_path

        self.cell = cell or CellConfig.load()
        self.gripper = self.cell.gripper
        self.config = config or PlannerConfig(nms=True)
        self.source = scene_source
        self.scene, self.bin_sim = load_source(scene_source)
        self.scene_id = f"{self.scene.name}-{uuid.uuid4().hex[:8]}"
        self.sources = (
            [f"generated:{s}" for s in ("boxes", "fruits", "daily")]
            + [f"builtin:{n}" for n in BUILTIN_SCENES]
            + list(extra_sources or [])
        )
        if scene_source not in self.sources:
            self.sources.insert(0, scene_source)
        self.sim = None
        if embedded_sim:
            from robot_bridge.sim import SimCell

            self.sim = SimCell(self.cell, self.scene)
        self.audit = AuditLog(audit_path or default_audit_path())
        self.bridge = Bridge(self.cell, self.audit)
        self.reach = Reachability(self.cell)
        self.arbiter = ControlArbiter()
        self.view: PlanView | None = None
        self.mode = "manual"
        self.cycle_thread: threading.Thread | None = None
        self.cycle_steps: list[StepReport] = []
        self.last_report: CycleReport | None = None
        self.plan_times: list[float] = []
        self._lock = threading.RLock()
        self.server = viser.ViserServer(host=host, port=port, label="multicup", verbose=False)
        self.server.scene.set_up_direction("+z")
        self.layers = Layers(self.server.scene, self.cell, on_pick=self.select)
        self._build_gui()
        self.layers.draw_cell()
        self.layers.draw_arm(self.cell.home_q)
        self.server.on_client_connect(self._on_connect)
        self.server.on_client_disconnect(self._on_disconnect)
        self.bridge.listeners.append(self._on_bridge)
        self.worker = PlanWorker(self._on_plan)
        self._status_thread = threading.Thread(target=self._status_loop, daemon=True)
        self._closed = threading.Event()
        self._status_thread.start()
        self.bridge.wait_ready(self.cell.liveliness_wait_s)
        self.replan()

    # -- GUI --------------------------------------------------------------------------------
    def _build_gui(self) -> None:
        g = self.server.gui
        g.configure_theme(control_width="large")
        self.md_status = g.add_markdown("starting...")
        self.btn_estop = g.add_button("E-STOP", color="red", icon=None, hint="stop everything now")
        self.btn_release = g.add_button("Release e-stop", color="gray")
        self.btn_estop.on_click(lambda e: self.estop(e.client))
        self.btn_release.on_click(lambda e: self.release_estop(e.client))
        tabs = g.add_tab_group()
        with tabs.add_tab("Operate"):
            self.btn_control = g.add_button("Take control")
            self.btn_release_control = g.add_button("Release control", color="gray")
            self.dd_mode = g.add_dropdown("Mode", ("manual", "auto"), initial_value="manual")
            self.md_selected = g.add_markdown("")
            self.num_grasp = g.add_number("Grasp #", 1, min=1, step=1)
            self.btn_prev = g.add_button("Previous")
            self.btn_next = g.add_button("Next")
            self.btn_approve = g.add_button("Approve", color="green")
            self.btn_reject = g.add_button("Reject", color="orange")
            self.md_cycle = g.add_markdown("_no cycle yet_")
            self.md_ranked = g.add_markdown("")
        with tabs.add_tab("Planner"):
            self.dd_scene = g.add_dropdown("Scene", tuple(self.sources), initial_value=self.source)
            self.up_scene = g.add_upload_button("Upload .npz or Suction FCN .zip")
            self.dd_gripper = g.add_dropdown(
                "Gripper", tuple(preset_names()), initial_value=self.gripper.name
            )
            c = self.config
            self.sl_voxel = g.add_slider("Voxel size (mm)", 3.0, 12.0, 0.5, c.voxel_size * 1000)
            self.dd_alpha = g.add_dropdown(
                "Delta-alpha (deg)",
                ("5", "10", "15", "20", "30"),
                initial_value=f"{c.angle_step_deg:g}",
            )
            self.sl_aff = g.add_slider(
                "Affordance threshold", 0.0, 0.95, 0.05, c.affordance_threshold
            )
            self.sl_tol = g.add_slider("Normal tolerance (deg)", 5.0, 30.0, 1.0, c.normal_tol_deg)
            self.sl_mincups = g.add_slider("Min cups", 2, 4, 1, c.min_cups)
            self.dd_engine = g.add_dropdown("Engine", ("sparse", "dense"), initial_value=c.engine)
            self.cb_nms = g.add_checkbox("Fold near-duplicates (NMS)", c.nms)
            self.btn_replan = g.add_button("Re-plan")
            self.md_timing = g.add_markdown("")
        with tabs.add_tab("Why / trace"):
            self.md_why = g.add_markdown("")
            self.md_trace = g.add_markdown("")
            self.plot_trace: Any = None
        with tabs.add_tab("Layers"):
            self.cb_layers = {}
            for name in LAYERS:
                cb = g.add_checkbox(name, self.layers.visible[name])
                cb.on_update(self._layer_toggle(name, cb))
                self.cb_layers[name] = cb
            self.dd_hits = g.add_dropdown(
                "Kernel hits of",
                ("all orientations", "selected grasp"),
                initial_value="all orientations",
            )
        with tabs.add_tab("Audit"):
            self.md_audit = g.add_markdown("")
        self.btn_control.on_click(lambda e: self._guard(e.client, self.take_control))
        self.btn_release_control.on_click(lambda e: self.release_control(e.client))
        self.num_grasp.on_update(lambda e: self._select_number())
        self.btn_prev.on_click(lambda e: self.select(self._sel() - 1))
        self.btn_next.on_click(lambda e: self.select(self._sel() + 1))
        self.btn_approve.on_click(lambda e: self._guard(e.client, self.approve))
        self.btn_reject.on_click(lambda e: self._guard(e.client, self.reject))
        self.dd_mode.on_update(lambda e: self._guard(e.client, self.set_mode, self.dd_mode.value))
        self.btn_replan.on_click(lambda e: self._replan_ui())
        for w in (
            self.sl_voxel,
            self.dd_alpha,
            self.sl_aff,
            self.sl_tol,
            self.sl_mincups,
            self.dd_engine,
            self.cb_nms,
            self.dd_gripper,
        ):
            w.on_update(lambda e: self._replan_ui())
        self.dd_scene.on_update(lambda e: self.set_scene_source(self.dd_scene.value))
        self.up_scene.on_upload(lambda e: self._on_upload(e.client, self.up_scene.value))
        self.dd_hits.on_update(lambda e: self._redraw())

    def _layer_toggle(self, name: str, cb: Any) -> Callable[[Any], None]:
        return lambda e: self.layers.set_visible(name, cb.value)

    # -- notifications and guards -----------------------------------------------------------
    def notify(self, client: Any, title: str, body: str, color: Any = "red") -> None:
        targets = [client] if client is not None else list(self.server.get_clients().values())
        for c in targets:
            try:
                c.add_notification(title, body, color=color, auto_close_seconds=8.0)
            except Exception:
                pass

    def _guard(self, client: Any, fn: Callable[..., Any], *args: Any) -> None:
        """Run an operator action; refusals and errors become notifications, never tracebacks."""
        try:
            fn(client, *args)
        except (ControlError, MulticupError) as exc:
            self.notify(client, "Refused", str(exc))
        except Exception as exc:  # the UI must survive; the operator sees what went wrong
            self.notify(client, "Error", f"{type(exc).__name__}: {exc}")

    # -- control ----------------------------------------------------------------------------
    def _cid(self, client: Any) -> int:
        return int(client.client_id) if client is not None else -1

    def take_control(self, client: Any) -> bool:
        got = self.arbiter.request(self._cid(client))
        if got:
            self.notify(client, "Control", "You hold control.", "green")
        else:
            holder = self.arbiter.state.holder
            self.notify(
                client,
                "Control requested",
                f"Browser {holder} holds control; they were asked to hand over.",
                "yellow",
            )
            for cid, c in self.server.get_clients().items():
                if cid == holder:
                    self.notify(
                        c,
                        "Control requested",
                        f"Browser {self._cid(client)} asks for control: press "
                        "'Release control' to hand over.",
                        "yellow",
                    )
        self._refresh_status()
        return got

    def release_control(self, client: Any) -> None:
        new = self.arbiter.release(self._cid(client))
        if self.mode == "auto" and new is None:
            self.mode = "manual"
        for cid, c in self.server.get_clients().items():
            if cid == new:
                self.notify(c, "Control", "You now hold control.", "green")
        self._refresh_status()

    def _on_connect(self, client: Any) -> None:
        client.camera.position = (0.95, -0.5, 0.75)
        client.camera.look_at = (0.5, 0.0, 0.1)
        self._refresh_status()

    def _on_disconnect(self, client: Any) -> None:
        self.arbiter.disconnect(self._cid(client))
        self._refresh_status()

    # -- planning ---------------------------------------------------------------------------
    def current_config(self) -> PlannerConfig:
        return self.config.with_(
            voxel_size=float(self.sl_voxel.value) / 1000.0,
            angle_step_deg=float(self.dd_alpha.value),
            affordance_threshold=float(self.sl_aff.value),
            normal_tol_deg=float(self.sl_tol.value),
            min_cups=int(self.sl_mincups.value),
            engine=self.dd_engine.value,
            nms=bool(self.cb_nms.value),
        )

    def _replan_ui(self) -> None:
        self.replan()

    def replan(self) -> int:
        """Ask for a new plan with the current scene, gripper and parameters (non-blocking)."""
        try:
            cfg = self.current_config()
            if self.dd_gripper.value != self.gripper.name:
                self.gripper = Gripper.load(self.dd_gripper.value)
        except MulticupError as exc:
            self.notify(None, "Bad parameter", str(exc))
            return -1
        self.md_timing.content = "_planning..._"
        return self.worker.submit(
            self.scene,
            self.gripper,
            cfg,
            trajectory_cost=self.reach.joint_cost(self.bridge.current_q()),
        )

    def _on_plan(
        self, job: PlanJob, result: PlanResult | None, error: Exception | None, ms: float
    ) -> None:
        if error is not None:
            msg = (
                str(error)
                if isinstance(error, MulticupError)
                else f"{type(error).__name__}: {error}"
            )
            self.notify(None, "Planning failed", msg)
            self.md_timing.content = f"planning failed: {msg}"
            return
        assert result is not None
        t0 = time.perf_counter()
        plan_id = uuid.uuid4().hex
        self.audit.append(
            "plan",
            {
                "scene_id": self.scene_id,
                "gripper": job.gripper.name,
                "kind": result.kind,
                "n_grasps": result.ranked.count if result.ranked else 0,
                "reason": result.reason,
                "best": result.best.to_dict() if result.best else None,
                "total_ms": result.total_ms,
            },
            plan_id=plan_id,
        )
        with self._lock:
            self.view = PlanView(result, plan_id, self.scene_id, plan_ms=ms)
        if job.scene is not getattr(self, "_drawn_scene", None):
            self.layers.draw_scene(job.scene)
            self._drawn_scene = job.scene
        if result.kind != "multi" and not self.layers.visible["dropped"]:
            # Show what the normal check dropped: the engineer's first question.
            widget: Any = self.cb_layers["dropped"]
            widget.value = True
            self.layers.set_visible("dropped", True)
        self.layers.draw_plan(result, job.gripper, self._hits_orientation())
        self.md_why.content = why_no_multi(result, job.config) or (
            f"Multiple-cup grasp found: {result.ranked.count if result.ranked else 0} candidates."
        )
        self.md_trace.content = stage_table(result)
        self._plot(result)
        self.select(self._first_reachable(result))
        draw_ms = (time.perf_counter() - t0) * 1000
        self.view.draw_ms = draw_ms
        self.plan_times.append(ms + draw_ms)
        self.md_timing.content = (
            f"plan {result.total_ms:.0f} ms (request to result {ms:.0f} ms), draw {draw_ms:.0f} ms"
        )
        if self.mode == "auto":
            threading.Thread(target=self._auto_step, daemon=True).start()

    def _plot(self, result: PlanResult) -> None:
        from viser import uplot

        x = np.arange(len(result.trace), dtype=np.float64)
        counts = np.array([max(s.count_out, 1) for s in result.trace], dtype=np.float64)
        ms = np.array([s.ms for s in result.trace], dtype=np.float64)
        if self.plot_trace is not None:
            self.plot_trace.remove()
        self.plot_trace = self.server.gui.add_uplot(
            data=(x, np.log10(counts), ms),
            series=(
                uplot.Series(label="stage"),
                uplot.Series(label="log10 count out", stroke="blue", width=2),
                uplot.Series(label="ms", stroke="red", width=2),
            ),
            title="stage trace",
            aspect=2.0,
            order=self.md_trace.order + 0.1,
        )

    def _first_reachable(self, result: PlanResult, limit: int = 20) -> int:
        """Index of the best grasp the arm can reach among the first ``limit`` (0 if none):
        the ranked order is kept, unreachable ones are only skipped for the selection."""
        if result.ranked is None or result.ranked.count == 0:
            return 0
        q = self.bridge.current_q()
        for i in range(min(limit, result.ranked.count)):
            if self.reach.check(result.ranked.grasp(i, self.gripper.valve_channels), q).reachable:
                return i
        return 0

    def _hits_orientation(self) -> int | None:
        if self.dd_hits.value != "selected grasp" or self.view is None:
            return None
        v = self.view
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
        if self.view is not None:
            self.layers.draw_plan(self.view.result, self.gripper, self._hits_orientation())
            self.layers.draw_selected(self.view.result, self.gripper, self.view.selected)

    def _select_number(self) -> None:
        want = int(self.num_grasp.value) - 1
        if want != self._sel():
            self.select(want)

    def _sel(self) -> int:
        return self.view.selected if self.view is not None else 0

    def select(self, index: int) -> None:
        """Select a ranked grasp (from the list, Next/Previous or a click in the 3D view)."""
        with self._lock:
            v = self.view
            if v is None or v.result.ranked is None or v.result.ranked.count == 0:
                self.md_selected.content = "_no grasp to select_"
                self.md_ranked.content = "_no grasps_"
                return
            v.selected = int(np.clip(index, 0, v.result.ranked.count - 1))
        g = v.result.ranked.grasp(v.selected, self.gripper.valve_channels)
        reach = self.reach.check(g, self.bridge.current_q())
        v.notes[v.selected] = "ok" if reach.reachable else "unreachable"
        jd, jv, jo = g.scores
        cups = ", ".join(
            f"cup {i} (valve {g.valve_channels[i]}) {'ON' if a else 'off'}"
            for i, a in enumerate(g.active)
        )
        self.md_selected.content = (
            f"**Grasp {v.selected + 1} of {v.result.ranked.count}** · {g.kind}-cup · "
            f"n_obj {g.n_objects} · J {g.score:.3f} (J_d {jd:.3f}, J_v {jv:.3f}, J_o {jo:.3f})\n\n"
            f"{cups}\n\napproach {g.approach_error_deg:.1f} deg off the surface normal · reach: "
            + ("**reachable**" if reach.reachable else f"**unreachable**: {reach.reason}")
        )
        self.md_ranked.content = ranked_table(v.result, v.selected, reach_notes=v.notes)
        if int(self.num_grasp.value) != v.selected + 1:
            widget: Any = self.num_grasp
            widget.value = v.selected + 1
        self.layers.draw_selected(v.result, self.gripper, v.selected)
        if reach.reachable and reach.q_grasp is not None and not self._cycle_running():
            self.layers.draw_arm(reach.q_grasp)
        if self.dd_hits.value == "selected grasp":
            self.layers.draw_plan(v.result, self.gripper, self._hits_orientation())

    # -- scene sources ----------------------------------------------------------------------
    def set_scene_source(self, source: str) -> None:
        try:
            scene, self.bin_sim = load_source(source)
        except MulticupError as exc:
            self.notify(None, "Cannot load scene", str(exc))
            return
        self._set_scene(scene, source)

    def _set_scene(self, scene: Scene, label: str) -> None:
        self.scene = scene
        self.scene_id = f"{scene.name}-{uuid.uuid4().hex[:8]}"
        if self.sim is not None:
            self.sim.valve.set_scene(scene)
        self.audit.append("state", {"what": "scene", "source": label, "scene_id": self.scene_id})
        self.replan()

    def _on_upload(self, client: Any, file: Any) -> None:
        name = str(getattr(file, "name", "upload"))
        data: bytes = file.content
        try:
            tmp = Path(tempfile.mkdtemp(prefix="multicup-upload-"))
            if name.endswith(".npz"):
                (tmp / "scene.npz").write_bytes(data)
                scene = Scene.load(tmp / "scene.npz")
            elif name.endswith(".zip"):
                with zipfile.ZipFile(io.BytesIO(data)) as z:
                    z.extractall(tmp)
                folders = [p.parent for p in tmp.rglob("test-image.depth.png")]
                if not folders:
                    raise MulticupError(
                        f"upload {name!r}: no Suction FCN layout inside, expected "
                        "test-image.depth.png and the other files of that layout"
                    )
                from planner.io import load_suction_fcn

                scene = load_suction_fcn(folders[0])
            else:
                raise MulticupError(
                    f"upload {name!r}: expected a .npz scene or a .zip of a Suction FCN folder"
                )
        except (MulticupError, zipfile.BadZipFile) as exc:
            self.notify(client, "Upload refused", str(exc))
            return
        self.bin_sim = None
        self._set_scene(scene, f"upload:{name}")
        self.notify(client, "Scene loaded", f"{name}: {scene.shape[1]}x{scene.shape[0]}", "green")

    # -- approval and the cycle -------------------------------------------------------------
    def _cycle_running(self) -> bool:
        return self.cycle_thread is not None and self.cycle_thread.is_alive()

    def approve(self, client: Any) -> str | None:
        """Approve the selected grasp: control, reachability, approval record, then the pick."""
        self.arbiter.check(self._cid(client), "approve")
        return self._approve_selected(client, "manual")

    def _approve_selected(self, client: Any, mode: str) -> str | None:
        if self._cycle_running():
            raise MulticupError("approve: a pick cycle is running; wait for it or press e-stop")
        if self.bridge.estopped:
            raise MulticupError("approve: the e-stop is active; release it first")
        v = self.view
        if v is None or v.result.ranked is None or v.result.ranked.count == 0:
            raise MulticupError("approve: there is no grasp to approve")
        g = v.result.ranked.grasp(v.selected, self.gripper.valve_channels)
        reach = self.reach.check(g, self.bridge.current_q())
        if not reach.reachable:
            v.notes[v.selected] = "unreachable"
            raise MulticupError(f"approve: grasp {v.selected + 1} is unreachable: {reach.reason}")
        session = f"browser-{self._cid(client)}"
        approval = self.bridge.approve(g, v.plan_id, v.scene_id, session, mode)
        self.cycle_steps = []
        self.cycle_thread = threading.Thread(
            target=self._run_cycle, args=(approval, g, v, session, client), daemon=True
        )
        self.cycle_thread.start()
        return approval

    def _run_cycle(self, approval: str, grasp: Any, v: PlanView, session: str, client: Any) -> None:
        def on_step(s: StepReport) -> None:
            self.cycle_steps.append(s)
            self._refresh_cycle()

        try:
            report = self.bridge.execute(approval, grasp, v.plan_id, v.scene_id, session, on_step)
        except MulticupError as exc:
            self.notify(client, "Pick refused", str(exc))
            return
        self.last_report = report
        self._refresh_cycle()
        if report.ok:
            self.notify(None, "Pick done", f"cups {grasp.active_cups} held the part(s)", "green")
            self.scene = self._after_pick(grasp, v)
            if self.sim is not None:
                self.sim.valve.set_scene(self.scene)
            self.replan()
        else:
            if self.mode == "auto":
                self.mode = "manual"
                self._set_mode_widget("manual")
            self.notify(None, "Pick stopped", report.reason)

    def _set_mode_widget(self, mode: str) -> None:
        widget: Any = self.dd_mode
        widget.value = mode

    def _after_pick(self, grasp: Any, v: PlanView) -> Scene:
        """The scene once the picked objects are gone: a generated bin resettles in MuJoCo and is
        seen again; other scenes lose the picked objects' pixels."""
        if self.bin_sim is None:
            return remove_picked(self.scene, grasp, v.result.artifacts.clusters)
        from planner.scenes.bins import render_bin
        from planner.scenes.editing import objects_under_cups

        ids = np.asarray(self.scene.truth["object_id"])
        picked = sorted(
            {int(k) - 1 for k in np.unique(ids[objects_under_cups(self.scene, grasp)]) if k > 0}
        )
        sim = self.bin_sim
        sim.remove(picked)
        return render_bin(
            sim.items,
            sim.poses(),
            sim.present,
            sim.tote,
            np.random.default_rng(len(self.audit.events(kind="cycle"))),
            camera_height=GENERATED_CAMERA_HEIGHT,
            name=self.scene.name,
        )

    def reject(self, client: Any) -> None:
        self.arbiter.check(self._cid(client), "reject")
        v = self.view
        if v is None or v.result.ranked is None or v.result.ranked.count == 0:
            return
        g = v.result.ranked.grasp(v.selected, self.gripper.valve_channels)
        self.bridge.reject(g, v.plan_id, f"browser-{self._cid(client)}", "operator rejected")
        v.notes[v.selected] = "rejected"
        self.select(v.selected + 1)

    def set_mode(self, client: Any, mode: str) -> None:
        if mode == self.mode:
            return
        if mode == "auto":
            self.arbiter.check(self._cid(client), "auto mode")
            self.audit.append(
                "state", {"what": "mode", "mode": "auto"}, session=f"browser-{self._cid(client)}"
            )
            self.mode = "auto"
            threading.Thread(target=self._auto_step, daemon=True).start()
        else:
            self.mode = "manual"
            self.audit.append(
                "state", {"what": "mode", "mode": "manual"}, session=f"browser-{self._cid(client)}"
            )
        self._refresh_status()

    def _auto_step(self) -> None:
        """Auto mode: pick the best reachable grasp of the current plan."""
        time.sleep(0.2)
        if self.mode != "auto" or self._cycle_running() or self.bridge.estopped:
            return
        v = self.view
        if v is None or v.result.ranked is None or v.result.ranked.count == 0:
            self.mode = "manual"
            self._set_mode_widget("manual")
            self.notify(None, "Auto mode stopped", "no grasp left in the scene", "yellow")
            return
        for i in range(min(v.result.ranked.count, 20)):
            g = v.result.ranked.grasp(i, self.gripper.valve_channels)
            if self.reach.check(g, self.bridge.current_q()).reachable:
                v.selected = i
                try:
                    self._approve_selected(None, "auto")
                except MulticupError as exc:
                    self.notify(None, "Auto mode", str(exc))
                return
        self.mode = "manual"
        self.notify(None, "Auto mode stopped", "no reachable grasp among the top 20", "yellow")

    def estop(self, client: Any) -> None:
        """Always allowed, from any browser."""
        self.mode = "manual"
        self.bridge.estop(
            f"e-stop pressed in browser {self._cid(client)}", source=f"browser-{self._cid(client)}"
        )
        self.notify(None, "E-STOP", "Everything stopped. Release the e-stop to continue.")
        self._refresh_status()

    def release_estop(self, client: Any) -> None:
        try:
            self.arbiter.check(self._cid(client), "release e-stop")
        except ControlError as exc:
            self.notify(client, "Refused", str(exc))
            return
        self.bridge.release_estop(source=f"browser-{self._cid(client)}")
        self._refresh_status()

    # -- live status ------------------------------------------------------------------------
    def _on_bridge(self, what: str, data: Any) -> None:
        if what in ("alive", "estop"):
            self._refresh_status()

    def _refresh_status(self) -> None:
        st = self.arbiter.state
        alive = self.bridge.alive
        dot = {True: "up", False: "**DOWN**"}
        holder = "nobody" if st.holder is None else f"browser {st.holder}"
        wait = f" (waiting: {', '.join(map(str, st.waiting))})" if st.waiting else ""
        estop = " · **E-STOP ACTIVE**" if self.bridge.estopped else ""
        self.md_status.content = (
            f"**{self.cell.name}** · arm {dot[alive.get('arm', False)]} · valve "
            f"{dot[alive.get('valve', False)]} · control: {holder}{wait} · mode **{self.mode}**"
            f"{estop}"
        )

    def _refresh_cycle(self) -> None:
        lines = ["| step | | ms | detail |", "| --- | --- | ---: | --- |"]
        for s in self.cycle_steps:
            lines.append(
                f"| {s.name} | {'ok' if s.ok else '**FAILED**'} | {s.ms:.0f} | {s.detail} |"
            )
        if self.last_report is not None and not self._cycle_running():
            r = self.last_report
            lines.append(f"\n**{'completed' if r.ok else 'stopped: ' + r.reason}**")
        vs = self.bridge.valve_state
        if vs is not None:
            lines.append(
                "\n| cup | valve | on | vacuum kPa | part |\n| --- | --- | --- | ---: | --- |"
            )
            for k, c in sorted(vs.cups.items(), key=lambda kv: int(kv[0])):
                ch = self.gripper.valve_channels[int(k)] if int(k) < self.gripper.n_cups else "?"
                lines.append(
                    f"| {k} | {ch} | {'on' if c['on'] else 'off'} | "
                    f"{c['vacuum_kpa']:.0f} | {'yes' if c['part_present'] else 'no'} |"
                )
        self.md_cycle.content = "\n".join(lines)

    def _status_loop(self) -> None:
        last_seq = 0
        while not self._closed.wait(0.25):
            try:
                if self._cycle_running():
                    s = self.bridge.arm_state
                    if s is not None:
                        self.layers.draw_arm(np.asarray(s.q))
                    self._refresh_cycle()
                events = self.audit.events(since=max(0, last_seq - 0))
                if events:
                    last_seq = events[-1].seq
                    recent = self.audit.events(since=max(0, last_seq - 20))
                    self.md_audit.content = (
                        "```\n" + "\n".join(e.line()[:150] for e in recent) + "\n```"
                    )
            except Exception:
                continue

    def close(self) -> None:
        self._closed.set()
        self.worker.close()
        self.bridge.close()
        if self.sim is not None:
            self.sim.close()
        self.server.stop()


def add_parsers(sub: Any) -> None:
    p = sub.add_parser("console", help="open the operator console (viser) with the simulated cell")
    p.add_argument("--host", default="127.0.0.1", help="bind address (default loopback only)")
    p.add_argument("--port", type=int, default=8080)
    p.add_argument(
        "--scene", default="builtin:bin", help="builtin:NAME, a Suction FCN folder or a .npz scene"
    )
    p.add_argument("--cell", default="default", help="cell TOML (name in static/cells or path)")
    p.add_argument(
        "--no-sim",
        action="store_true",
        help="do not start the simulated cell; connect to a running one",
    )
    p.add_argument("--audit", help="audit database (default: $MULTICUP_STATE_DIR/audit.db)")
    p.set_defaults(func=_cmd_console)


def _cmd_console(args: Any) -> int:
    cell = CellConfig.load(args.cell)
    extra = []
    for cand in (Path("../shared/data/suction_fcn_demo"), Path("shared/data/suction_fcn_demo")):
        if cand.is_dir():
            extra.append(str(cand))
            break
    app = ConsoleApp(
        args.scene,
        cell,
        args.host,
        args.port,
        embedded_sim=not args.no_sim,
        audit_path=args.audit,
        extra_sources=extra,
    )
    print(
        f"multicup console on http://{args.host}:{args.port}  (scene {app.scene.name}, cell "
        f"{cell.name}, audit {app.audit.path}); Ctrl-C to stop",
        flush=True,
    )
    try:
        while True:
            time.sleep(1.0)
    except KeyboardInterrupt:
        pass
    finally:
        app.close()
    return 0
