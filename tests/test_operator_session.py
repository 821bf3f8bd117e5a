"""The operator session without viser: who may steer, the approval binding, the operator
dead-man, auto mode without a holder, one gripper, a held part and a recovery. (One module
over 400 lines: these cases share one stand-in bridge and its fixtures.)

The bridge here is a stand-in that keeps the documented API (approve, execute, held,
hold_action, recovery, set_gripper) and records every call; the planner and the reachability
check are the real ones, on a constructed scene."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pytest

from console.access.control import ControlError
from console.access.logins import Logins
from console.session.operator_session import (
    LOCAL,
    Notice,
    OperatorSession,
    SessionListener,
    load_source,
)
from planner import Gripper, MulticupError
from robot_bridge.cell_config import CellConfig
from robot_bridge.errors import BridgeError


@dataclass(frozen=True)
class Report:
    ok: bool
    reason: str = ""
    held: tuple[int, ...] = ()
    steps: tuple[Any, ...] = ()
    cycle_id: str = "c"
    stopped_at: str = "home"


@dataclass(frozen=True)
class Unfinished:
    cycle_id: str
    plan_id: str
    last_step: str
    held: tuple[int, ...]
    actions: tuple[str, ...]
    message: str


class FakeBridge:
    """Records calls; ``gate`` holds execute() open (a cycle under way) until set."""

    def __init__(self, cell: CellConfig) -> None:
        self.cell = cell
        self.listeners: list[Any] = []
        self.alive = {"arm": True, "valve": True}
        self.estopped = False
        self.valve_state = None
        self.arm_state = None
        self.recovery: Unfinished | None = None
        self._held: tuple[int, ...] = ()
        self.calls: list[tuple[str, Any]] = []
        self.gate = threading.Event()
        self.gate.set()
        self.executing = threading.Event()
        self.next_report: Report | Exception = Report(True)

    @property
    def held(self) -> tuple[int, ...]:
        return self._held

    def current_q(self) -> np.ndarray:
        return self.cell.home_q.copy()

    def approve(  # type: ignore[no-untyped-def]
        self, grasp, plan_id, scene_id, session, mode="manual", grasp_index=None, frame_id=None
    ):
        self.calls.append(("approve", dict(grasp=grasp, plan_id=plan_id, session=session,
                                          mode=mode, grasp_index=grasp_index,
                                          frame_id=frame_id)))  # fmt: skip
        return f"approval-{len(self.calls)}"

    def execute(self, approval_id, grasp, plan_id, scene_id, session, on_step=None):  # type: ignore[no-untyped-def]
        self.calls.append(("execute", dict(approval=approval_id, grasp=grasp, session=session)))
        self.executing.set()
        assert self.gate.wait(30)
        self.executing.clear()
        rep = self.next_report
        if isinstance(rep, Exception):
            raise rep
        self._held = rep.held
        return rep

    def reject(self, grasp, plan_id, session, reason=""):  # type: ignore[no-untyped-def]
        self.calls.append(("reject", session))

    def set_gripper(self, gripper: Gripper) -> None:
        if self._held:
            raise BridgeError("gripper: refused while a part is held")
        self.calls.append(("set_gripper", gripper.name))
        self.cell = self.cell.with_gripper(gripper)

    def hold_action(self, action: str, session: str) -> Report:
        self.calls.append(("hold_action", (action, session)))
        self._held = ()
        return Report(True)

    def acknowledge_recovery(self, session: str) -> None:
        self.calls.append(("acknowledge_recovery", session))
        self.recovery = None

    def estop(self, reason: str, source: str = "console") -> None:
        self.estopped = True

    def release_estop(self, source: str = "console") -> None:
        self.estopped = False

    def called(self, what: str) -> list[Any]:
        return [c for w, c in self.calls if w == what]


class FakeAudit:
    def __init__(self) -> None:
        self.rows: list[tuple[str, dict[str, Any], str | None]] = []

    def append(self, kind: str, payload: dict[str, Any], **kw: Any) -> None:
        self.rows.append((kind, payload, kw.get("session")))

    def events(self, **kw: Any) -> list[Any]:
        return []

    def count(self, kind: str) -> int:
        return sum(1 for k, _, _ in self.rows if k == kind)

    def states(self, what: str) -> list[tuple[dict[str, Any], str | None]]:
        return [(p, s) for k, p, s in self.rows if k == "state" and p.get("what") == what]


@dataclass
class FakeSim:
    grippers: list[str] = field(default_factory=list)
    scenes: list[Any] = field(default_factory=list)

    @property
    def valve(self) -> FakeSim:
        return self

    def set_scene(self, scene: Any) -> None:
        self.scenes.append(scene)

    def set_gripper(self, gripper: Gripper) -> None:
        self.grippers.append(gripper.name)


class Notices(SessionListener):
    def __init__(self) -> None:
        self.got: list[Notice] = []

    def notice(self, n: Notice) -> None:
        self.got.append(n)

    def titles(self) -> list[str]:
        return [n.title for n in self.got]


def wait_for(cond: Any, timeout: float = 30.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.02)
    return False


def join_auto_steps() -> None:
    """Let every auto step that was started make its decision."""
    for t in threading.enumerate():
        if t.name == "auto step":
            t.join(10)


@dataclass
class Rig:
    session: OperatorSession
    bridge: FakeBridge
    audit: FakeAudit
    sim: FakeSim
    notices: Notices


@pytest.fixture(scope="module")
def cell() -> CellConfig:
    return CellConfig.load()


@pytest.fixture(scope="module")
def reach(cell: CellConfig) -> Any:
    from robot_bridge.reachability import Reachability

    return Reachability(cell)


@pytest.fixture
def made(cell: CellConfig, reach: Any) -> Iterator[Rig]:
    bridge = FakeBridge(cell)
    audit = FakeAudit()
    sim = FakeSim()
    notices = Notices()
    scene, bin_sim = load_source("builtin:two_boxes")
    s = OperatorSession(
        cell,
        bridge,  # type: ignore[arg-type]
        audit,  # type: ignore[arg-type]
        scene,
        "builtin:two_boxes",
        bin_sim=bin_sim,
        sim=sim,
        reach=reach,
        sources=["builtin:two_boxes", "builtin:large_box"],
        listener=notices,
        logins=Logins.dev_mode(),  # client ids steer without a login (test_console_auth.py: with)
    )
    s.start()
    assert wait_for(lambda: s.view is not None and s.view.count > 1)
    yield Rig(s, bridge, audit, sim, notices)
    bridge.gate.set()
    if s.cycle_thread is not None:
        s.cycle_thread.join(30)
    s.close()


def plans(s: OperatorSession) -> int:
    return len(s.plan_times)


def test_a_watcher_cannot_steer_what_the_holder_approves(made: Rig) -> None:
    s = made.session
    bridge = made.bridge
    sim = made.sim
    assert s.take_control(1)
    s.select(1, 1)
    view, config, source = s.view, s.config, s.source
    watcher = 2
    refused = [
        lambda: s.select(watcher, 0),
        lambda: s.set_config(watcher, config.with_(voxel_size=0.008)),
        lambda: s.set_scene_source(watcher, "builtin:large_box"),
        lambda: s.upload(watcher, "x.npz", b""),
        lambda: s.set_gripper(watcher, "four_cup"),
        lambda: s.request_replan(watcher),
        lambda: s.approve(watcher),
        lambda: s.reject(watcher),
        lambda: s.set_mode(watcher, "auto"),
        lambda: s.release_estop(watcher),
        lambda: s.hold_action(watcher, "place"),
        lambda: s.acknowledge_recovery(watcher),
    ]
    for attempt in refused:
        with pytest.raises(ControlError, match="browser 1 holds control"):
            attempt()
    assert s.view is view and view.selected == 1 and s.config is config and s.source == source
    assert s.gripper.name == "two_cup" and s.mode == "manual"
    assert bridge.calls == [] and sim.grippers == []
    # Anyone may stop the cell.
    s.estop(watcher)
    assert bridge.estopped


def test_approval_carries_the_plan_the_index_and_the_grasp_the_holder_saw(made: Rig) -> None:
    s = made.session
    bridge = made.bridge
    s.take_control(4)
    sel = s.select(4, 1)
    assert sel is not None and sel.reach.reachable
    shown = s.view.plan_id
    s.approve(4)
    s.cycle_thread.join(30)
    (appr,) = bridge.called("approve")
    assert appr["plan_id"] == shown
    assert appr["grasp_index"] == 1 and appr["session"] == "browser-4" and appr["mode"] == "manual"
    np.testing.assert_array_equal(appr["grasp"].position, sel.grasp.position)
    np.testing.assert_array_equal(appr["grasp"].active, sel.grasp.active)
    (ex,) = bridge.called("execute")
    assert ex["grasp"] is appr["grasp"] and ex["session"] == "browser-4"


def test_the_holders_lost_connection_stops_auto_before_the_next_pick(made: Rig) -> None:
    s = made.session
    bridge = made.bridge
    audit = made.audit
    notices = made.notices
    s.take_control(3)
    bridge.gate.clear()  # the first auto pick stays under way until we let it finish
    s.set_mode(3, "auto")
    assert bridge.executing.wait(30)
    s.disconnect(3)
    assert s.mode == "manual" and s.arbiter.state.holder is None
    assert audit.states("control lost") == [
        ({"what": "control lost", "client": 3, "new_holder": None, "reason": "connection lost"},
         "browser-3")
    ]  # fmt: skip
    modes = audit.states("mode")
    assert [p["mode"] for p, _ in modes] == ["auto", "manual"]
    assert "connection lost" in modes[1][0]["reason"] and modes[1][1] == "browser-3"
    assert "Control lost" in notices.titles() and "Auto mode stopped" in notices.titles()
    # The cycle under way finishes (it was approved); then the scene is planned again...
    done = plans(s)
    bridge.gate.set()
    s.cycle_thread.join(30)
    assert wait_for(lambda: plans(s) > done)
    join_auto_steps()
    # ... and no further pick starts.
    assert len(bridge.called("execute")) == 1
    sessions = [a["session"] for a in bridge.called("approve")]
    assert sessions == ["browser-3 (auto)"]


def test_auto_mode_refuses_to_run_with_no_holder(made: Rig) -> None:
    s = made.session
    bridge = made.bridge
    audit = made.audit
    with pytest.raises(ControlError, match="nobody holds control"):
        s.set_mode(LOCAL, "auto")
    # Even if auto were on with its owner gone, the next step does not pick.
    s.mode, s.auto_owner = "auto", 7
    s._auto_step()
    assert s.mode == "manual" and bridge.called("approve") == []
    assert any("nobody holds control" in p["reason"] for p, _ in audit.states("mode"))
    # Handing control over ends the previous holder's auto mode as well.
    s.take_control(5)
    bridge.gate.clear()
    s.set_mode(5, "auto")
    assert bridge.executing.wait(30)
    s.take_control(6)
    s.release_control(5)
    assert s.arbiter.state.holder == 6 and s.mode == "manual"
    bridge.gate.set()
    s.cycle_thread.join(30)
    join_auto_steps()
    assert [a["session"] for a in bridge.called("approve")] == ["browser-5 (auto)"]


def test_gripper_change_is_refused_during_a_cycle_and_while_a_part_is_held(made: Rig) -> None:
    s = made.session
    bridge = made.bridge
    sim = made.sim
    s.take_control(1)
    bridge.gate.clear()
    s.approve(1)
    assert bridge.executing.wait(30)
    with pytest.raises(MulticupError, match="cycle is running"):
        s.set_gripper(1, "four_cup")
    bridge.next_report = Report(False, "valve lost after lift", held=(0, 1))
    bridge.gate.set()
    s.cycle_thread.join(30)
    with pytest.raises(MulticupError, match="held on cups"):
        s.set_gripper(1, "four_cup")
    assert s.gripper.name == "two_cup" and bridge.called("set_gripper") == []
    s.hold_action(1, "release")
    s.cycle_thread.join(30)
    # Idle again: the one gripper changes everywhere, and the planner follows.
    s.set_gripper(1, "four_cup")
    assert bridge.called("set_gripper") == ["four_cup"] and sim.grippers == ["four_cup"]
    assert s.gripper.name == "four_cup" and s.cell.gripper.name == "four_cup"
    assert wait_for(lambda: s.view is not None and s.view.gripper.name == "four_cup")
    assert s.view.grasp(0).active.shape == (4,)


def test_a_held_part_blocks_approval_until_placed(made: Rig) -> None:
    s = made.session
    bridge = made.bridge
    notices = made.notices
    s.take_control(1)
    bridge.next_report = Report(False, "part lost on cup 1 during the place", held=(0,))
    s.approve(1)
    s.cycle_thread.join(30)
    assert s.held == (0,) and "Part held" in notices.titles()
    held_notice = next(n for n in notices.got if n.title == "Part held")
    assert "part held on cups [0]: place or release" in held_notice.body
    with pytest.raises(MulticupError, match="part is held on cups"):
        s.approve(1)
    with pytest.raises(ControlError):
        s.hold_action(2, "place")
    bridge.next_report = Report(True)
    done = plans(s)
    s.hold_action(1, "place")
    s.cycle_thread.join(30)
    assert bridge.called("hold_action") == [("place", "browser-1")] and s.held == ()
    assert wait_for(lambda: plans(s) > done)  # the placed part left the scene: plan again
    s.approve(1)
    s.cycle_thread.join(30)
    assert len(bridge.called("execute")) == 2


def test_an_unfinished_cycle_blocks_approval_until_acknowledged(made: Rig) -> None:
    s = made.session
    bridge = made.bridge
    bridge.recovery = Unfinished(
        "c-17", "p-3", "lift", (0,), ("arm stopped",), "cycle c-17 unfinished"
    )
    s.take_control(1)
    with pytest.raises(MulticupError, match="c-17 did not finish"):
        s.approve(1)
    with pytest.raises(MulticupError, match="Acknowledge recovery"):
        s.set_mode(1, "auto")
    with pytest.raises(ControlError):
        s.acknowledge_recovery(2)
    s.acknowledge_recovery(1)
    assert bridge.called("acknowledge_recovery") == ["browser-1"] and s.recovery is None
    s.approve(1)
    s.cycle_thread.join(30)
    assert bridge.called("execute")


def test_any_error_in_the_cycle_reaches_the_operator(made: Rig) -> None:
    s = made.session
    bridge = made.bridge
    notices = made.notices
    s.take_control(1)
    bridge.next_report = IndexError("list index out of range")
    s.approve(1)
    s.cycle_thread.join(30)
    failed = [n for n in notices.got if n.title == "Pick failed"]
    assert failed and "IndexError: list index out of range" in failed[0].body
    assert failed[0].client is None  # every browser sees it


def test_the_local_operator_is_never_browser_minus_one(made: Rig) -> None:
    s = made.session
    bridge = made.bridge
    s.take_control(LOCAL)
    s.approve(LOCAL)
    s.cycle_thread.join(30)
    assert [a["session"] for a in bridge.called("approve")] == ["console"]


def test_the_holder_chooses_the_affordance_map_and_it_is_planned(made: Rig) -> None:
    s = made.session
    own = s.scene.affordance.copy()
    with pytest.raises(ControlError):
        s.set_affordance(2, "learned")
    assert s.affordance == "scene"
    assert s.take_control(1)
    before = plans(s)
    s.set_affordance(1, "learned")
    assert s.affordance == "learned" and not np.array_equal(s.scene.affordance, own)
    assert wait_for(lambda: plans(s) > before)
    assert made.audit.states("affordance") == [
        ({"what": "affordance", "map": "learned"}, "browser-1")
    ]
    with pytest.raises(MulticupError, match="expected one of"):
        s.set_affordance(1, "magic")
    s.set_affordance(1, "scene")
    assert np.array_equal(s.scene.affordance, own)


def test_a_failed_plan_blocks_approval_until_a_plan_succeeds(made: Rig) -> None:
    s = made.session
    s.take_control(6)
    works = s.worker.planner

    def down(job: Any) -> Any:
        raise BridgeError("planner service: no planner worker is alive for cell 'cell1'")

    s.worker.planner = down
    s.request_replan(6)
    assert wait_for(lambda: s.plan_error)
    assert "Planning failed" in made.notices.titles()
    with pytest.raises(MulticupError, match=r"newest plan request failed .*no planner worker"):
        s.approve(6)
    assert made.bridge.called("approve") == []
    s.worker.planner = works
    s.request_replan(6)
    assert wait_for(lambda: not s.plan_error)
    s.approve(6)
    s.cycle_thread.join(30)
    assert len(made.bridge.called("approve")) == 1


def test_the_map_chosen_at_start_is_planned_and_joins_the_choices(
    cell: CellConfig, reach: Any, tmp_path: Any
) -> None:
    from planner.affordance.learned import DEFAULT_MODEL_PATH

    scene, bin_sim = load_source("builtin:two_boxes")
    s = OperatorSession(
        cell,
        FakeBridge(cell),  # type: ignore[arg-type]
        FakeAudit(),  # type: ignore[arg-type]
        scene,
        "builtin:two_boxes",
        bin_sim=bin_sim,
        sim=FakeSim(),
        reach=reach,
        logins=Logins.dev_mode(),
    )
    try:
        with pytest.raises(MulticupError, match="learned:FILE"):
            s.use_affordance("magic")
        junk = tmp_path / "junk.pt"
        junk.write_bytes(b"not a model")
        with pytest.raises(MulticupError, match=r"junk\.pt"):
            s.use_affordance(f"learned:{junk}")
        assert s.affordance == "scene" and s.affordances == s.AFFORDANCES
        named = f"learned:{DEFAULT_MODEL_PATH}"
        s.use_affordance(named)
        assert s.affordance == named and s.affordances == (*s.AFFORDANCES, named)
        learned = s.scene.affordance.copy()
        assert not np.array_equal(learned, scene.affordance)
        s.start()
        assert wait_for(lambda: plans(s) > 0)
        assert s.take_control(1)
        s.set_affordance(1, "scene")
        assert np.array_equal(s.scene.affordance, scene.affordance)
        s.set_affordance(1, named)
        assert np.array_equal(s.scene.affordance, learned)
        s.use_affordance("file")
        assert s.affordance == "scene"
    finally:
        s.close()
