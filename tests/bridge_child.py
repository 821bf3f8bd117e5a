"""A bridge in its own process, for the kill -9 tests: ``python tests/bridge_child.py ENDPOINT
DB``. It picks the built-in bin's best two-cup grasp and prints ``STEP <name>`` as each step
starts, so that the test can kill it at a known step."""

from __future__ import annotations

import sys
from dataclasses import replace

from planner import Gripper, PlannerConfig, plan
from planner.sim.builtin import builtin_scene
from robot_bridge.audit import AuditLog
from robot_bridge.bridge import Bridge
from robot_bridge.cell_config import CellConfig


def main() -> int:
    endpoint, db = sys.argv[1], sys.argv[2]
    cell = replace(
        CellConfig.load().with_zenoh(router_endpoint=endpoint), joint_speed=6.0, reply_margin_s=1.0
    )
    grasp = plan(builtin_scene("bin"), Gripper.load("two_cup"), PlannerConfig()).best
    assert grasp is not None
    bridge = Bridge(cell, AuditLog(db))
    if not bridge.wait_ready(10.0):
        print("NOT READY", flush=True)
        return 1
    print("READY", flush=True)
    aid = bridge.approve(grasp, "plan-k", "scene-k", "op-k")

    def started(step: str) -> None:
        print("STEP", step, flush=True)

    rep = bridge.execute(aid, grasp, "plan-k", "scene-k", "op-k", on_step_start=started)
    print("DONE", rep.ok, rep.reason, flush=True)
    bridge.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
