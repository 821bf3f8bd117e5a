"""Benchmark the console's update to the screen.

``--mode replan`` (the default): on the real scene at the defaults, from the re-plan request (a
parameter change) to the layers handed to viser, with planning in the worker thread; a headless
browser may be attached with --browser. ``--mode live``: on the live cell (the embedded
camera publishing ``generated:boxes``, the scene of ``make run``), from a frame's capture to its
plan's layers handed to viser, planned in-process or (``--planner zenoh``) by one planner
worker process on the cell's router. Medians over repeated updates.

Run: ``.venv/bin/python bench/console_bench.py [--mode live] [--planner zenoh] [--n 20]``.
Not part of the tests.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from planner import PlannerConfig
from robot_bridge.network.zenoh_session import free_loopback_port

REAL = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "suction_fcn_demo"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--n", type=int, default=20)
    ap.add_argument("--scene", default=str(REAL))
    ap.add_argument("--browser", action="store_true", help="attach a headless Chromium client")
    ap.add_argument("--mode", choices=["replan", "live"], default="replan")
    ap.add_argument("--planner", choices=["inprocess", "zenoh"], default="inprocess")
    ap.add_argument(
        "--live-scene", default="generated:boxes", help="the camera's bin (--mode live)"
    )
    ap.add_argument("--camera-hz", type=float, default=2.0, help="frames per second (--mode live)")
    args = ap.parse_args()
    if args.mode == "live":
        return live(args)
    from console.headless import CHROMIUM, FLAGS

    with tempfile.TemporaryDirectory() as tmp:
        app = console_app(args.scene, loopback_cell(), Path(tmp))
        pw = browser = None
        try:
            if args.browser:
                from playwright.sync_api import sync_playwright

                pw = sync_playwright().start()
                browser = pw.chromium.launch(executable_path=CHROMIUM, args=FLAGS)
                page = browser.new_page()
                page.goto(f"http://127.0.0.1:{app.server.get_port()}")
                page.wait_for_selector("canvas", timeout=60000)
            deadline = time.monotonic() + 60
            while not app.plan_times and time.monotonic() < deadline:
                time.sleep(0.01)
            totals, plans, draws = [], [], []
            for _ in range(args.n):
                before = len(app.plan_times)
                app.replan()
                while len(app.plan_times) == before:
                    time.sleep(0.001)
                v = app.view
                assert v is not None
                totals.append(app.plan_times[-1])
                plans.append(v.plan_ms)
                draws.append(v.draw_ms)
                time.sleep(0.05)
        finally:
            if browser is not None:
                browser.close()
            if pw is not None:
                pw.stop()
            app.close()
    kind = app.view.result.kind if app.view else None
    print(
        f"scene {app.scene.name}, best {kind}, {args.n} updates"
        f"{' with a browser attached' if args.browser else ''}"
    )
    for label, xs in (
        ("request -> plan result", plans),
        ("drawing the layers", draws),
        ("plan-to-screen total", totals),
    ):
        print(
            f"  {label:<24s} median {statistics.median(xs):7.1f} ms   p90 "
            f"{np.percentile(xs, 90):7.1f} ms"
        )
    print(
        f"plan-to-screen budget 100 ms: median uses {statistics.median(totals):.0f} ms "
        f"({statistics.median(totals) / 100:.2f}x)"
    )
    return 0


def loopback_cell() -> Any:
    """The default cell on a free loopback port."""
    from robot_bridge.cell_config import CellConfig

    return CellConfig.load().with_zenoh(router_endpoint=f"tcp/127.0.0.1:{free_loopback_port()}")


def console_app(scene: str, cell: Any, tmp: Path, **options: Any) -> Any:
    """A console on ``scene`` with the embedded ``cell``, NMS on (as ``make run``), its audit
    log in ``tmp``."""
    from console.app import ConsoleApp

    return ConsoleApp(
        scene,
        cell,
        port=free_loopback_port(),
        audit_path=tmp / "a.db",
        config=PlannerConfig(nms=True),
        **options,
    )


def live(args: Any) -> int:
    """Frame capture to screen, on the live cell, in-process or through the planner service."""
    with tempfile.TemporaryDirectory() as tmp:
        os.environ["MULTICUP_STATE_DIR"] = tmp
        cell = loopback_cell()
        app = console_app(
            args.live_scene,
            cell,
            Path(tmp),
            live=True,
            camera_hz=args.camera_hz,
            planner=args.planner,
        )
        worker = None
        if args.planner == "zenoh":
            # A separate process, as `multicup planner serve` runs it; the router is the
            # embedded cell's, so the worker starts after the console.
            cmd = [sys.executable, "-m", "console.cli", "planner", "worker", "--name", "bench-w1"]
            cmd += ["--cell", cell.name, "--endpoint", cell.zenoh.router_endpoint]
            worker = subprocess.Popen(cmd, stdout=subprocess.DEVNULL)
        samples: list[tuple[float, float, float, float]] = []
        shown = app.plan_timed

        def timed(view: Any) -> None:
            shown(view)
            if view.frame_ts is not None:
                age = (time.time() - view.frame_ts) * 1000
                samples.append((age, view.plan_ms, view.draw_ms, view.result.total_ms))

        app.plan_timed = timed
        try:
            deadline = time.monotonic() + 120
            while len(samples) < args.n + 2 and time.monotonic() < deadline:
                time.sleep(0.05)
        finally:
            if worker is not None:
                worker.terminate()
                worker.wait(10)
            app.close()
    got = samples[2:]  # the first plans pay for imports and caches
    if not got:
        print("no plan reached the screen (is the planner worker starting?)")
        return 1
    print(
        f"live {args.live_scene}, planner {args.planner}, camera {args.camera_hz:g} Hz, "
        f"{len(got)} frames"
    )
    for label, k in (
        ("planner stages", 3),
        ("request -> plan result", 1),
        ("drawing the layers", 2),
        ("frame-to-screen total", 0),
    ):
        xs = [s[k] for s in got]
        print(
            f"  {label:<24s} median {statistics.median(xs):7.1f} ms   p90 "
            f"{np.percentile(xs, 90):7.1f} ms"
        )
    med = statistics.median(s[0] for s in got)
    print(f"frame-to-screen target 150 ms: median {med:.0f} ms ({med / 150:.2f}x)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
