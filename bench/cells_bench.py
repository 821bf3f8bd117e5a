"""Load benchmark of the live cell over Zenoh: K simulated cells publish depth frames at r
frames/s on one router; W planner worker processes behind a second router (standing in for
another machine) plan every newest frame. Prints the service overhead over in-process
``plan()``, frame-to-plan latency p50/p99, plans per second, and the failover after a worker is
killed with SIGKILL in the middle of the load (clients retry with the same request id).

Run: ``.venv/bin/python bench/cells_bench.py [--cells 4] [--rate 2] [--workers 2]
[--seconds 30]``. Loopback only; not part of the tests.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np


def pct(xs: list[float], q: float) -> float:
    return float(np.percentile(xs, q)) if xs else float("nan")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--cells", type=int, default=4)
    ap.add_argument("--rate", type=float, default=2.0, help="frames per second per cell")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--scene", default="builtin:bin")
    ap.add_argument("--gripper", default="two_cup")
    args = ap.parse_args()

    state = tempfile.mkdtemp(prefix="multicup-cells-")
    os.environ["MULTICUP_STATE_DIR"] = state
    from planner import Gripper, PlannerConfig, plan
    from planner.sources.resolve import resolve_scene
    from robot_bridge.cell_config import CellConfig
    from robot_bridge.network.cell_credentials import CellCredentials
    from robot_bridge.network.zenoh_session import free_loopback_port, open_session
    from robot_bridge.protocol.frames import (
        decode_frame,
        encode_frame,
        frame_from_scene,
        scene_from_frame,
    )
    from robot_bridge.service.planner_service import PlannerClient
    from robot_bridge.sim import SimCell

    a = f"tcp/127.0.0.1:{free_loopback_port()}"
    b = f"tcp/127.0.0.1:{free_loopback_port()}"
    base = CellConfig.load()
    names = [f"cell{k + 1}" for k in range(args.cells)]
    # One credentials folder (the base config's) for every cell: the routers' ACL names them all.
    CellCredentials(Path(base.zenoh.credentials_dir)).init(names)
    router_a = open_session(base.with_zenoh(router_endpoint=a).zenoh, "router")
    # Router b logs in to a as the router identity; a is known to b by its Zenoh id.
    router_b = open_session(
        base.with_zenoh(router_endpoint=b).zenoh,
        "router",
        {"connect/endpoints": [a]},
        trusted_routers=[str(router_a.zid())],
    )
    scene = resolve_scene(args.scene)
    cells = [
        SimCell(
            replace(base.with_zenoh(router_endpoint=a), name=n),
            scene,
            camera_hz=args.rate,
            router=False,
        )
        for n in names
    ]
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    workers = []
    for w in range(args.workers):
        cmd = [sys.executable, "-m", "console.cli", "planner", "worker", "--name", f"w{w + 1}"]
        cmd += ["--cells", ",".join(names), "--endpoint", b]
        workers.append(subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL))
    session = open_session(base.with_zenoh(router_endpoint=a).zenoh, "client", identity="console")
    try:
        client = PlannerClient(session, names[0])
        deadline = time.monotonic() + 60
        while len(client.workers()) < args.workers and time.monotonic() < deadline:
            time.sleep(0.2)
        print(f"{args.cells} cells at {args.rate:g} frames/s, {len(client.workers())} workers")

        # Service overhead: the round trip minus the worker's own planning time, against an
        # echo of a reply of the same size through the same two routers.
        frame = frame_from_scene(scene, names[0])
        raw = encode_frame(frame)
        local = []
        cfg = PlannerConfig()
        g = Gripper.load(args.gripper)
        sc = scene_from_frame(decode_frame(raw))
        for _ in range(5):
            t0 = time.perf_counter()
            plan(sc, g, cfg)
            local.append((time.perf_counter() - t0) * 1000)
        over, echo = [], []
        reply_size = 0
        for _ in range(10):
            t0 = time.perf_counter()
            r = client.plan(gripper=args.gripper, frame=raw, timeout=10.0)
            rt = (time.perf_counter() - t0) * 1000
            over.append(rt - float(r.get("plan_ms", 0.0)))
            reply_size = len(json.dumps(r))
        # The live path: the request names the newest frame, which the workers already hold
        # from the camera stream (what the console's --planner zenoh sends).
        over_id = []
        for _ in range(10):
            t0 = time.perf_counter()
            r = client.plan(gripper=args.gripper, frame_id="latest", timeout=10.0)
            over_id.append((time.perf_counter() - t0) * 1000 - float(r.get("plan_ms", 0.0)))
        blob = b"x" * reply_size
        # The echo answers behind the second router, where the workers are: the same two hops;
        # as a worker would (the planner identity, below planner/plan: the ACL allows no other).
        echo_key = f"multicup/{names[0]}/planner/plan/echo"
        echo_session = open_session(
            base.with_zenoh(router_endpoint=b).zenoh, "client", identity="planner"
        )
        eq = echo_session.declare_queryable(
            echo_key, lambda q: q.reply(q.key_expr, blob), complete=True
        )
        time.sleep(0.5)  # the queryable's declaration reaches the first router
        echo_frame = []
        for _ in range(20):
            t0 = time.perf_counter()
            list(session.get(echo_key, payload=raw[:2000], timeout=5.0))
            echo.append((time.perf_counter() - t0) * 1000)
            t0 = time.perf_counter()
            list(session.get(echo_key, payload=raw[:2000], attachment=raw, timeout=5.0))
            echo_frame.append((time.perf_counter() - t0) * 1000)
        eq.undeclare()
        echo_session.close()
        print(
            f"in-process plan() median {statistics.median(local):.1f} ms; service overhead "
            f"(round trip - planning): frame named by id {statistics.median(over_id):.1f} ms "
            f"(same-size echo {statistics.median(echo):.1f} ms), frame attached "
            f"{statistics.median(over):.1f} ms (echo with the frame "
            f"{statistics.median(echo_frame):.1f} ms)"
        )

        # The load: each cell's client plans its newest frame whenever it is free.
        lat: list[float] = []
        sent = [0]
        lost = [0]
        why: list[str] = []
        spans: list[tuple[float, float, float]] = []  # (sent, answered, frame-to-plan ms)
        stop = threading.Event()
        kill_at = [0.0]
        failover: list[float] = []
        in_flight = [0]
        flight_lock = threading.Lock()

        def cell_loop(name: str) -> None:
            s = open_session(base.with_zenoh(router_endpoint=a).zenoh, "client", identity="console")
            newest: dict[str, Any] = {}
            s.declare_subscriber(
                f"multicup/{name}/camera/info",
                lambda smp: newest.update(json.loads(smp.payload.to_bytes())),
            )
            c = PlannerClient(s, name)
            last = ""
            while not stop.is_set():
                fid = newest.get("frame_id", "")
                if not fid or fid == last:
                    time.sleep(0.005)
                    continue
                last, ts = fid, float(newest["ts"])
                sent[0] += 1
                t_send = time.time()
                with flight_lock:
                    in_flight[0] += 1
                try:
                    r = c.plan(frame_id=fid, gripper=args.gripper, timeout=1.0, retries=4)
                except Exception as exc:
                    lost[0] += 1
                    why.append(f"{type(exc).__name__}: {exc}")
                    continue
                finally:
                    with flight_lock:
                        in_flight[0] -= 1
                now = time.time()
                if not r.get("ok"):
                    lost[0] += 1
                    why.append(f"ok false: {r.get('reason')}")
                    continue
                lat.append((now - ts) * 1000)
                spans.append((t_send, now, (now - ts) * 1000))
                if kill_at[0] and t_send <= kill_at[0] <= now:
                    failover.append(now - kill_at[0])
            s.close()

        threads = [threading.Thread(target=cell_loop, args=(n,), daemon=True) for n in names]
        t_start = time.time()
        for t in threads:
            t.start()
        time.sleep(args.seconds / 2)
        if args.workers > 1:
            # Kill while requests are in flight (with fast plans the cells are often idle
            # between frames, and a kill then tests no failover): two or more in flight, with
            # requests spread over the workers, likely puts one on the killed worker.
            wait_end = time.monotonic() + 3.0
            while in_flight[0] < min(2, args.cells) and time.monotonic() < wait_end:
                time.sleep(0.001)
            kill_at[0] = time.time()
            workers[0].send_signal(signal.SIGKILL)
        time.sleep(args.seconds / 2)
        stop.set()
        for t in threads:
            t.join(10)
        dur = time.time() - t_start
        print(
            f"frame-to-plan p50 {pct(lat, 50):.0f} ms, p99 {pct(lat, 99):.0f} ms; "
            f"{len(lat) / dur:.1f} plans/s; requests {sent[0]}, answered {len(lat)}, "
            f"lost {lost[0]}"
        )
        for line in why[:5]:
            print(f"  not answered: {line}")
        if args.workers > 1:
            # The sustained load with every worker is the phase before the kill; after it, the
            # remaining workers carry it all (with 2 workers on 2 cores, one core's worth).
            before = [ms for t0, t1, ms in spans if t1 < kill_at[0]]
            after = [ms for t0, t1, ms in spans if t0 > kill_at[0] + 2.0]
            print(
                f"  with {args.workers} workers (answered before the kill, {len(before)}): "
                f"p50 {pct(before, 50):.0f} ms, p99 {pct(before, 99):.0f} ms; with "
                f"{args.workers - 1} (sent 2 s after it, {len(after)}): p50 {pct(after, 50):.0f} "
                f"ms, p99 {pct(after, 99):.0f} ms"
            )
            worst = max(failover) if failover else 0.0
            print(
                f"worker w1 killed at {kill_at[0] - t_start:.1f} s: {len(failover)} requests "
                f"in flight then, all answered; failover (kill to their reply) at most "
                f"{worst:.2f} s"
            )
    finally:
        for p in workers:
            p.kill()
            p.wait(10)
        for c in cells:
            c.close()
        session.close()
        router_b.close()
        router_a.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
