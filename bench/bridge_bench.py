"""Benchmark the robot bridge over loopback Zenoh with the simulated cell:

* approval -> valve acknowledgement: the approval is recorded, a valve command goes out as a
  Zenoh query and its acknowledgement comes back (both audited durably), median and p99;
* the bare Zenoh query round trip, for comparison;
* reachability filtering of the top 50 ranked grasps of the built-in bin.

The controllers run where a cell has them, in a process of their own (``multicup sim-cell``);
``--in-process`` also measures them inside the bridge's process, where they compete with the
bridge for one interpreter lock.

Run: ``.venv/bin/python bench/bridge_bench.py [--n 300] [--in-process]``. Not part of the tests.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from planner import Gripper, PlannerConfig, plan
from planner.result import Grasp
from planner.sim.builtin import builtin_scene
from robot_bridge.audit import AuditLog
from robot_bridge.bridge import Bridge
from robot_bridge.cell_config import CellConfig
from robot_bridge.cycle.command_query import ask
from robot_bridge.network.zenoh_session import free_loopback_port
from robot_bridge.protocol.messages import ValveCommand, new_id
from robot_bridge.sim import SimCell


def stats(label: str, ms: list[float]) -> None:
    print(
        f"{label:<42s} median {statistics.median(ms):7.3f} ms   p99 "
        f"{np.percentile(ms, 99):7.3f} ms   (n = {len(ms)})"
    )


@contextlib.contextmanager
def cell_process(cell: CellConfig) -> Iterator[None]:
    """``multicup sim-cell`` in a child process (its router on the cell's endpoint), the
    simulated valve's 50 ms vacuum settling switched off; stopped on exit."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "console.cli", "sim-cell", "--valve-settle", "0"]
        + ["--endpoint", cell.zenoh.router_endpoint],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()  # "sim-cell ...: ... alive ..." once it serves
        if "alive" not in line:
            raise RuntimeError(f"sim-cell did not start: {line!r}")
        yield
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()


def measure(cell: CellConfig, grasp: Grasp, n: int, tmp: str) -> tuple[list[float], list[float]]:
    """Approval -> valve ack and bare round trips (ms) against the controllers on ``cell``."""
    bridge = Bridge(cell, AuditLog(Path(tmp) / f"audit-{new_id()}.db"))
    try:
        bridge.wait_ready(10.0)
        approval_ms, raw_ms = [], []
        for i in range(n):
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
        for _ in range(n):
            cmd = ValveCommand(new_id(), "p", "scene", "bench", {})
            t0 = time.perf_counter()
            list(bridge.session.get(bridge.keys.valve_cmd, payload=cmd.to_json(), timeout=2.0))
            raw_ms.append((time.perf_counter() - t0) * 1000)
    finally:
        bridge.close()
    return approval_ms, raw_ms


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--n", type=int, default=300)
    ap.add_argument(
        "--in-process", action="store_true", help="also with the controllers in this process"
    )
    args = ap.parse_args()
    # The controllers' command records go to a temporary state directory, not the user's (the
    # child process inherits it).
    os.environ.setdefault("MULTICUP_STATE_DIR", tempfile.mkdtemp(prefix="multicup-bench-"))
    cell = CellConfig.load().with_zenoh(router_endpoint=f"tcp/127.0.0.1:{free_loopback_port()}")
    scene = builtin_scene("bin")
    result = plan(scene, Gripper.load("two_cup"), PlannerConfig(nms=True))
    grasp = result.best
    assert grasp is not None
    with tempfile.TemporaryDirectory() as tmp:
        with cell_process(cell):
            approval_ms, raw_ms = measure(cell, grasp, args.n, tmp)
        stats("approval -> valve ack (audited)", approval_ms)
        stats("valve query round trip (bare Zenoh)", raw_ms)
        if args.in_process:
            with SimCell(cell, scene) as sim:
                sim.valve.settle_s = 0.0
                in_ms, in_raw = measure(cell, grasp, args.n, tmp)
            stats("  same, controllers in this process", in_ms)
            stats("  bare round trip, controllers here", in_raw)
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
