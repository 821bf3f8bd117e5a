"""Every fault at every step of the pick sequence ends in the safe state, with a record.

An e-stop, a controller timeout (its reply dropped) and a lost controller (its process gone) are
injected in each of the eight motion and valve steps of a pick, over real Zenoh on 127.0.0.1
with the simulated cell. Afterwards the arm is not moving, every cup that reported a part is
still on (switching it off would drop the part) and every other cup is off, and the audit log
has the stopped cycle with its steps.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from bridge_helpers import fast_cell

from planner import Gripper, PlannerConfig, plan
from planner.sim.builtin import builtin_scene
from robot_bridge.audit import AuditLog
from robot_bridge.bridge import Bridge
from robot_bridge.sim import SimCell

SCENE = builtin_scene("bin")
GRASP = plan(SCENE, Gripper.load("two_cup"), PlannerConfig()).best
STEPS = ("pregrasp", "valves on", "approach", "part present", "lift", "place", "valves off", "home")
ARM_STEPS = {"pregrasp", "approach", "lift", "place", "home"}
# Cups carry a part once they touched it with vacuum on and until the valves-off step: a fault
# that hits 30 ms into a step (e-stop, lost controller) finds the part held from "part present"
# to "place"; a dropped reply lets the step finish first, so the approach already touches.
HELD_WHEN_HIT = {"part present", "lift", "place"}
HELD_WHEN_FINISHED = {"approach", "part present", "lift", "place"}


@pytest.fixture
def cell(tmp_path: Path) -> Iterator[tuple[SimCell, Bridge]]:
    cfg = replace(fast_cell(), valve_timeout_s=0.5)
    sim = SimCell(cfg, SCENE)
    bridge = Bridge(cfg, AuditLog(tmp_path / "audit.db"), reach=sim.reach)
    assert bridge.wait_ready(5.0)
    yield sim, bridge
    bridge.close()
    sim.close()


def run_with(bridge: Bridge, step: str, inject: Callable[[], None], delay: float | None):  # type: ignore[no-untyped-def]
    """Pick GRASP, calling ``inject`` when ``step`` starts (at once, or ``delay`` s into it)."""

    def on_start(name: str) -> None:
        if name != step:
            return
        if delay is None:
            inject()
        else:
            threading.Timer(delay, inject).start()

    assert GRASP is not None
    aid = bridge.approve(GRASP, "plan-f", "scene-f", "op-f")
    return bridge.execute(aid, GRASP, "plan-f", "scene-f", "op-f", on_step_start=on_start)


def assert_arm_still(sim: SimCell) -> None:
    deadline = time.monotonic() + 3.0
    while sim.arm.phase == "moving" and time.monotonic() < deadline:
        time.sleep(0.01)
    assert sim.arm.phase in ("idle", "stopped", "estop")
    q = sim.arm.q.copy()
    time.sleep(0.15)
    assert np.allclose(sim.arm.q, q), "the arm moved on after the cycle stopped"


def assert_records(bridge: Bridge, step: str, reason_part: str) -> None:
    rows = bridge.audit.events(kind="cycle", command_id=None)
    end = [e for e in rows if e.payload.get("event") == "end"]
    assert len(end) == 1 and end[0].payload["ok"] is False
    assert reason_part in end[0].payload["reason"]
    failed = [s for s in end[0].payload["steps"] if not s["ok"]]
    assert [s["name"] for s in failed] == [step]
    steps = [e.payload["name"] for e in rows if e.payload.get("event") == "step"]
    assert steps[-1] == step
    assert any(e.payload["what"] == "cycle stopped" for e in bridge.audit.events(kind="fault"))


def assert_valves(sim: SimCell, bridge: Bridge, rep, held: bool) -> None:  # type: ignore[no-untyped-def]
    assert GRASP is not None
    want = tuple(GRASP.active_cups) if held else ()
    assert rep.held == want and bridge.held == want
    assert sim.valve.on == [i in want for i in range(sim.valve.n)]
    if held:
        assert "part held" in rep.stopped_at


@pytest.mark.parametrize("step", STEPS)
def test_estop_at_each_step(cell, step: str) -> None:  # type: ignore[no-untyped-def]
    sim, bridge = cell
    rep = run_with(bridge, step, lambda: bridge.estop("test", source="test"), 0.03)
    assert not rep.ok and "e-stop" in rep.reason
    assert_arm_still(sim)
    assert_valves(sim, bridge, rep, step in HELD_WHEN_HIT)
    assert_records(bridge, step, "e-stop")
    assert bridge.audit.events(kind="estop")


@pytest.mark.parametrize("step", STEPS)
def test_timeout_at_each_step(cell, step: str) -> None:  # type: ignore[no-untyped-def]
    sim, bridge = cell
    who = sim.arm if step in ARM_STEPS else sim.valve

    def drop() -> None:
        who.faults.drop_replies = 1

    rep = run_with(bridge, step, drop, None)
    assert not rep.ok and "did not answer" in rep.reason
    assert_arm_still(sim)
    assert_valves(sim, bridge, rep, step in HELD_WHEN_FINISHED)
    assert_records(bridge, step, "did not answer")
    assert any(e.payload["what"] == "timeout" for e in bridge.audit.events(kind="fault"))


@pytest.mark.parametrize("step", STEPS)
def test_lost_controller_at_each_step(cell, step: str) -> None:  # type: ignore[no-untyped-def]
    sim, bridge = cell
    arm_step = step in ARM_STEPS
    before: dict[str, list[bool]] = {}

    def die() -> None:
        if arm_step:
            sim.arm.die()
        else:
            before["on"] = list(sim.valve.on)
            sim.valve.die()

    rep = run_with(bridge, step, die, 0.03)
    assert not rep.ok and "lost" in rep.reason
    assert any(e.payload["what"] == "controller lost" for e in bridge.audit.events(kind="fault"))
    assert_records(bridge, step, "lost")
    if arm_step:
        # The valves are still there: they follow the rule.
        assert_valves(sim, bridge, rep, step in HELD_WHEN_HIT)
    else:
        # The arm is still there: it was stopped, and nobody could switch the dead valves.
        assert_arm_still(sim)
        assert sim.valve.on == before["on"]
