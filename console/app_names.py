"""The names :class:`~console.app.ConsoleApp` always had, over its operator session and its
panels: tests, scripts and the benchmarks read and drive the console through them. They only
forward (a browser's client object becomes its id); nothing here decides."""

from __future__ import annotations

import threading
from typing import TYPE_CHECKING, Any

from console.session.plan_view import LOCAL

if TYPE_CHECKING:
    from console.access.control import ControlArbiter
    from console.screen.panels import Panels
    from console.session.operator_session import Mode, OperatorSession, PlanView, Selection
    from planner import Gripper, PlannerConfig, Scene
    from robot_bridge.bridge import CycleReport, StepReport
    from robot_bridge.cell_config import CellConfig


def client_id(client: Any) -> int:
    """viser's client id, or :data:`LOCAL` for an action without a browser (a server-side
    write to a widget, a script, a test)."""
    return int(client.client_id) if client is not None else LOCAL


class ConsoleNames:
    """Mixed into :class:`~console.app.ConsoleApp`, which sets ``session`` and ``panels``."""

    session: OperatorSession
    panels: Panels

    # -- the session's state, under the names the console always had ---------------------------
    @property
    def cell(self) -> CellConfig:
        return self.session.cell

    @property
    def gripper(self) -> Gripper:
        return self.session.gripper

    @property
    def config(self) -> PlannerConfig:
        return self.session.config

    @property
    def arbiter(self) -> ControlArbiter:
        return self.session.arbiter

    @property
    def view(self) -> PlanView | None:
        return self.session.view

    @property
    def mode(self) -> Mode:
        return self.session.mode

    @property
    def scene(self) -> Scene:
        return self.session.scene

    @property
    def bin_sim(self) -> Any:
        return self.session.bin_sim

    @property
    def source(self) -> str:
        return self.session.source

    @property
    def sources(self) -> list[str]:
        return self.session.sources

    @property
    def cycle_thread(self) -> threading.Thread | None:
        return self.session.cycle_thread

    @property
    def cycle_steps(self) -> list[StepReport]:
        return self.session.cycle_steps

    @property
    def last_report(self) -> CycleReport | None:
        return self.session.last_report

    @last_report.setter
    def last_report(self, report: CycleReport | None) -> None:
        self.session.last_report = report

    @property
    def plan_times(self) -> list[float]:
        return self.session.plan_times

    # The widgets most used from outside (tests, scripts); the rest are on ``self.panels``.
    @property
    def md_status(self) -> Any:
        return self.panels.md_status

    @property
    def md_selected(self) -> Any:
        return self.panels.md_selected

    @property
    def md_timing(self) -> Any:
        return self.panels.md_timing

    @property
    def md_cycle(self) -> Any:
        return self.panels.md_cycle

    @property
    def num_grasp(self) -> Any:
        return self.panels.num_grasp

    @property
    def sl_voxel(self) -> Any:
        return self.panels.sl_voxel

    @property
    def dd_mode(self) -> Any:
        return self.panels.dd_mode

    @property
    def dd_gripper(self) -> Any:
        return self.panels.dd_gripper

    @property
    def dd_scene(self) -> Any:
        return self.panels.dd_scene

    # -- the operator actions, as they were on ConsoleApp --------------------------------------
    def approve(self, client: Any) -> str:
        return self.session.approve(client_id(client))

    def reject(self, client: Any) -> None:
        self.session.reject(client_id(client))

    def select(self, index: int, client: Any = None) -> Selection | None:
        return self.session.select(client_id(client), index)

    def take_control(self, client: Any) -> bool:
        return self.session.take_control(client_id(client))

    def release_control(self, client: Any) -> None:
        self.session.release_control(client_id(client))

    def set_mode(self, client: Any, mode: Mode) -> None:
        self.session.set_mode(client_id(client), mode)

    def set_scene_source(self, source: str, client: Any = None) -> None:
        self.session.set_scene_source(client_id(client), source)

    def set_gripper(self, name: str, client: Any = None) -> None:
        self.session.set_gripper(client_id(client), name)

    def estop(self, client: Any) -> None:
        self.session.estop(client_id(client))

    def release_estop(self, client: Any) -> None:
        self.session.release_estop(client_id(client))

    def replan(self) -> int:
        return self.session.replan()

    def _cycle_running(self) -> bool:
        return self.session.cycle_running()
