"""Benchmark the robot bridge over loopback Zenoh with the simulated cell:

* approval -> valve acknowledgement: the approval is recorded, a valve command goes out as a
  Zenoh query and its acknowledgement comes back (both audited durably), median and p99;
* the bare Zenoh query round trip, for comparison;
* reachability filtering of the top 50 ranked grasps of the built-in bin.

Run: ``.venv/bin/python bench/bridge_bench.py [--n 300]``. Not part of the tests.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from planner import Gripper, PlannerConfig, plan
from planner.scenes import builtin_scene
from robot_bridge.audit import AuditLog
from robot_bridge.bridge import Bridge
from robot_bridge.cell_config import CellConfig
from robot_bridge.command_query import ask
from robot_bridge.messages import ValveCommand, new_id
from robot_bridge.sim import SimCell
from robot_bridge.zenoh_session import free_loopback_port


def stats(label: str, ms: list[float]) -> None:
    print(
        f"{label:<42s} median {statistics.median(ms):7.3f} ms   p99 "
        f"{np.percentile(ms, 99):7.3f} ms   (n = {len(ms)})"
    )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--n", type=int, default=300)
    args = ap.parse_args()
    # The controllers' command records go to a temporary state directory, not the user's.
    os.environ.setdefault("MULTICUP_STATE_DIR", tempfile.mkdtemp(prefix="multicup-bench-"))
    cell = CellConfig.load().with_zenoh(router_endpoint=f"tcp/127.0.0.1:{free_loopback_port()}")
    scene = builtin_scene("bin")
    result = plan(scene, Gripper.load("two_cup"), PlannerConfig(nms=True))
    grasp = result.best
    assert grasp is not None
    with tempfile.TemporaryDirectory() as tmp, SimCell(cell, scene) as sim:
        bridge = Bridge(cell, AuditLog(Path(tmp) / "audit.db"), reach=sim.reach)
        bridge.wait_ready(5.0)
        # The simulated valve waits 50 ms for vacuum to build; take that out of the figure.
        sim.valve.settle_s = 0.0
        approval_ms, raw_ms = [], []
        for i in range(args.n):
            t0 = time.perf_counter()
            bridge.approve(grasp, f"plan-{i}", "scene", "bench")
            cmd = ValveCommand(new_id(), f"plan-{i}", "scene", "bench", {"0": "off", "1": "off"})
            ask(
                bridge.session,
                bridge.audit,
                bridge.keys.valve_cmd,
                cmd,
                2.0,
                "valve",
                f"plan-{i}",
                "bench",
            )
            approval_ms.append((time.perf_counter() - t0) * 1000)
        for _ in range(args.n):
            cmd = ValveCommand(new_id(), "p", "scene", "bench", {})
            t0 = time.perf_counter()
            list(bridge.session.get(bridge.keys.valve_cmd, payload=cmd.to_json(), timeout=2.0))
            raw_ms.append((time.perf_counter() - t0) * 1000)
        bridge.close()
    stats("approval -> valve ack (audited)", approval_ms)
    stats("valve query round trip (bare Zenoh)", raw_ms)
    from robot_bridge.reachability import Reachability

    reach = Reachability(cell)
    top = list(result.grasps[:50])
    reach.filter(top)  # warm up
    runs = []
    for _ in range(5):
        t0 = time.perf_counter()
        checked = reach.filter(top)
        runs.append((time.perf_counter() - t0) * 1000)
    n_ok = sum(r.reachable for _, r in checked)
    print(
        f"{'reachability filter, top 50 grasps':<42s} median {statistics.median(runs):7.1f} ms   "
        f"({statistics.median(runs) / 50:.2f} ms per grasp, {n_ok}/50 reachable)"
    )
    print(
        f"audit overhead ratio (audited / bare): "
        f"{statistics.median(approval_ms) / statistics.median(raw_ms):.1f}x"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
