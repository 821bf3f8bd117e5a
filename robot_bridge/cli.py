"""``multicup sim-cell``, ``multicup cell``, ``multicup planner`` and ``multicup audit``
commands."""

from __future__ import annotations

import argparse
import math
import signal
import threading
from pathlib import Path
from typing import Any

from robot_bridge.audit import AuditLog, default_audit_path

__all__ = ["add_parsers", "default_audit_path"]


def _cmd_sim_cell(args: argparse.Namespace) -> int:
    from planner.errors import ConfigError
    from planner.gripper import Gripper
    from robot_bridge.cell_config import CellConfig
    from robot_bridge.controllers.controller import Faults
    from robot_bridge.sim import SimCell

    settle = args.valve_settle
    if not (math.isfinite(settle) and 0.0 <= settle <= 10.0):
        raise ConfigError(f"sim-cell --valve-settle {settle!r}: expected seconds in [0, 10]")
    cell = CellConfig.load(args.config)
    if args.gripper:
        cell = cell.with_gripper(Gripper.load(args.gripper))
    if args.endpoint:
        cell = cell.with_zenoh(router_endpoint=args.endpoint)
    scene, rerender = _scene_and_bin(args.scene)
    arm_f = Faults(
        delay_s=args.fault_delay, drop_replies=args.fault_drop, die_after_s=args.fault_die_after
    )
    valve_f = Faults(delay_s=args.fault_delay, leak_cup=args.fault_leak_cup)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    with SimCell(cell, scene, arm_f, valve_f, camera_hz=args.camera_hz, rerender=rerender) as sim:
        sim.valve.settle_s = settle
        camera = f", camera at {args.camera_hz:g} Hz" if args.camera_hz > 0 else ""
        print(
            f"sim-cell {cell.name}: router on {cell.zenoh.router_endpoint}, simulated arm and "
            f"valve controllers alive (scene {scene.name}, gripper {cell.gripper.name}{camera}); "
            "Ctrl-C to stop",
            flush=True,
        )
        _run_until(stop)
    print("sim-cell stopped", flush=True)
    return 0


def _run_until(stop: threading.Event) -> None:
    """Block until SIGTERM (``stop``) or Ctrl-C."""
    try:
        while not stop.wait(0.2):
            pass
    except KeyboardInterrupt:
        pass


def _scene_and_bin(source: str) -> tuple[Any, Any]:
    """The scene, and for ``generated:SET[:SEED]`` a function that takes picked objects out
    of the MuJoCo bin behind it and renders what is left (else None)."""
    from planner.sources.resolve import GENERATED_PREFIX, parse_generated, resolve_scene
    from robot_bridge.sim import bin_rerender

    if not source.startswith(GENERATED_PREFIX):
        return resolve_scene(source), None
    from planner.sim.bins import generate_bin

    obj_set, seed = parse_generated(source)
    cam_h = 0.8  # the default cell's camera above its tote floor, metres
    scene, sim = generate_bin(obj_set, seed, camera_height=cam_h)
    return scene, bin_rerender(sim, scene.name, cam_h, seed)


def _cmd_planner(args: argparse.Namespace) -> int:
    import subprocess
    import sys

    from robot_bridge.cell_config import CellConfig
    from robot_bridge.service.planner_service import PlannerWorker

    cell = CellConfig.load(args.config)
    if args.cell:
        from dataclasses import replace

        cell = replace(cell, name=args.cell)
    if args.endpoint:
        cell = cell.with_zenoh(router_endpoint=args.endpoint)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    if args.action == "worker" or args.workers == 1:
        name = args.name or f"{cell.name}-w1"
        cells = [c for c in (args.cells or "").split(",") if c] or None
        worker = PlannerWorker(cell, name, cells=cells)
        print(
            f"planner worker {name}: serving multicup/{cell.name}/planner/plan on "
            f"{cell.zenoh.router_endpoint}; Ctrl-C to stop",
            flush=True,
        )
        _run_until(stop)
        worker.close()
        return 0
    # Several workers: one process each (planning is CPU-bound), supervised here.
    procs = []
    for k in range(args.workers):
        cmd = [sys.executable, "-m", "console.cli", "planner", "worker", "--name"]
        cmd += [f"{cell.name}-w{k + 1}", "--config", args.config, "--cell", cell.name]
        cmd += ["--endpoint", cell.zenoh.router_endpoint]
        procs.append(subprocess.Popen(cmd))
    print(f"planner serve: {args.workers} workers for cell {cell.name}; Ctrl-C to stop", flush=True)
    try:
        while not stop.wait(0.5):
            for k, p in enumerate(procs):
                if p.poll() is not None:
                    print(f"planner serve: worker {k + 1} ended (exit {p.returncode})", flush=True)
                    procs[k] = subprocess.Popen(p.args)
    except KeyboardInterrupt:
        pass
    for p in procs:
        p.terminate()
    for p in procs:
        p.wait(10)
    return 0


def _cmd_cell(args: argparse.Namespace) -> int:
    """``multicup cell init``: write the cell's credentials and its router's ACL."""
    from robot_bridge.cell_config import CellConfig
    from robot_bridge.network.cell_credentials import CellCredentials

    cell = CellConfig.load(args.cell)
    root = Path(args.dir).expanduser().absolute() if args.dir else Path(cell.zenoh.credentials_dir)
    names = [c for c in (args.cells or "").split(",") if c] or [cell.name]
    report = CellCredentials(root).init(names, force=args.force)
    print(report.line())
    if args.dir and root != Path(cell.zenoh.credentials_dir):
        print(f"set [zenoh] credentials_dir = {str(root)!r} in the cell config to use them")
    return 0


def _cmd_audit(args: argparse.Namespace) -> int:
    path = Path(args.db) if args.db else default_audit_path()
    if not path.is_file():
        from planner.errors import InputFileError

        raise InputFileError(f"audit log {str(path)!r}: not found (set --db or MULTICUP_STATE_DIR)")
    if args.action == "stats":
        _print_stats(path)
        return 0
    # Reading only: this command never archives (the bridge's log does that).
    log = AuditLog(path, keep_days=None)
    try:
        _audit_rows(args, log, path)
    finally:
        log.close()
    return 0


def _audit_rows(args: argparse.Namespace, log: AuditLog, path: Path) -> None:
    from robot_bridge.audit import read_events

    arch = bool(args.archives)
    unfinished = [
        u
        for u in log.unfinished_cycles()
        if (args.plan is None or u.plan_id == args.plan)
        and (args.cycle is None or u.cycle_id == args.cycle)
    ]
    if args.action == "list":
        for e in read_events(
            path, archives=arch, kind=args.kind, plan_id=args.plan, limit=args.limit
        ):
            print(e.line())
        for u in unfinished:
            print("UNFINISHED " + u.line())
        return
    # replay: the pick cycles, step by step, as they happened; a cycle whose process ended
    # before its end row is shown too, up to its last recorded row.
    if args.cycle:
        cycle_rows = read_events(path, archives=arch, kind="cycle", command_id=args.cycle)
    else:
        cycle_rows = read_events(path, archives=arch, kind="cycle", plan_id=args.plan)
    starts = [e for e in cycle_rows if e.payload.get("event") == "start"]
    open_ids = {u.cycle_id: u for u in unfinished}
    for start in starts:
        rows = read_events(path, archives=arch, kind="cycle", command_id=start.command_id)
        end = next((e for e in rows if e.payload.get("event") == "end"), None)
        kind = start.payload.get("kind", "pick")
        head = f"cycle {start.command_id} ({kind}) plan {start.plan_id} by {start.session}: "
        if end is not None:
            ok = end.payload.get("ok")
            print(head + ("completed" if ok else "stopped: " + end.payload.get("reason", "")))
            if end.payload.get("held"):
                print(f"  part held on cups {end.payload['held']}: {end.payload['stopped_at']}")
        else:
            found = open_ids.get(str(start.command_id))
            print(head + (found.line().split(": ", 1)[1] if found else "unfinished"))
        # The cycle's rows and its plan's, from the indexes of both ids (never a scan of the
        # rows after the start), up to its end row.
        mine = {
            e.seq: e
            for e in [
                *read_events(path, archives=arch, command_id=start.command_id, since=start.seq - 1),
                *(
                    read_events(path, archives=arch, plan_id=start.plan_id, since=start.seq - 1)
                    if start.plan_id
                    else []
                ),
            ]
        }
        last = end.seq if end is not None else None
        for seq in sorted(mine):
            if last is not None and seq > last:
                break
            print("  " + mine[seq].line())


def _print_stats(path: Path) -> None:
    """``multicup audit stats``: per file (the log, then each archive) its size, its WAL's and
    its rows per kind; then the totals."""
    from robot_bridge.audit import archive_files, file_stats

    total: dict[str, int] = {}
    size = 0
    files = [path, *archive_files(path)]
    for f in files:
        st = file_stats(f)
        size += st.size + st.wal_size
        for k, n in st.rows.items():
            total[k] = total.get(k, 0) + n
        rows = ", ".join(f"{k} {n}" for k, n in sorted(st.rows.items())) or "no rows"
        print(
            f"{f}: {_mib(st.size)}, wal {_mib(st.wal_size)}; {sum(st.rows.values())} rows: {rows}"
        )
    rows = ", ".join(f"{k} {n}" for k, n in sorted(total.items())) or "no rows"
    print(f"total: {_mib(size)} in {len(files)} file(s); {sum(total.values())} rows: {rows}")


def _mib(n: int) -> str:
    return f"{n / 2**20:.1f} MiB" if n >= 2**20 else f"{n / 1024:.1f} KiB"


def add_parsers(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sim-cell", help="run the simulated arm and valve controllers (foreground)")
    p.add_argument("--config", default="default", help="cell TOML (name in static/cells or path)")
    p.add_argument("--scene", default="builtin:bin", help="what the valves touch (as for plan)")
    p.add_argument("--gripper", help="override the cell's gripper preset")
    p.add_argument("--endpoint", help="override the router endpoint, e.g. tcp/127.0.0.1:7447")
    p.add_argument("--fault-delay", type=float, default=0.0, help="seconds before every reply")
    p.add_argument("--fault-drop", type=int, default=0, help="drop the next N arm replies")
    p.add_argument(
        "--fault-die-after",
        type=float,
        default=None,
        help="the arm dies this many seconds into its next command",
    )
    p.add_argument("--fault-leak-cup", type=int, default=None, help="this cup never seals")
    p.add_argument(
        "--valve-settle",
        type=float,
        default=0.05,
        help="seconds the simulated valve waits for vacuum to build on each command",
    )
    p.add_argument(
        "--camera-hz",
        type=float,
        default=0.0,
        help="publish depth frames on multicup/<cell>/camera/depth at this rate (0: no camera)",
    )
    p.set_defaults(func=_cmd_sim_cell)
    pl = sub.add_parser("planner", help="the planner as a Zenoh service (plan_request queries)")
    pl.add_argument("action", choices=["serve", "worker"], help="serve: N workers; worker: one")
    pl.add_argument("--cell", help="cell name (default: the cell config's)")
    pl.add_argument("--config", default="default", help="cell TOML (name in static/cells or path)")
    pl.add_argument("--workers", type=int, default=1, help="worker processes (serve)")
    pl.add_argument("--name", help="this worker's name (worker)")
    pl.add_argument("--endpoint", help="router endpoint, e.g. tcp/127.0.0.1:7447")
    pl.add_argument("--cells", help="worker: serve these cells (comma-separated) instead")
    pl.set_defaults(func=_cmd_planner)
    c = sub.add_parser("cell", help="the cell's Zenoh identities and access control")
    c.add_argument("action", choices=["init"], help="init: write what is missing")
    c.add_argument("--cell", default="default", help="cell TOML (name in static/cells or path)")
    c.add_argument(
        "--dir",
        help="credentials folder (default: the config's credentials_dir, by default "
        "$MULTICUP_STATE_DIR/cells/<cell name>)",
    )
    c.add_argument(
        "--force", action="store_true", help="new passwords for every identity, and a new ACL"
    )
    c.add_argument(
        "--cells",
        help="the router's ACL covers these cell names (comma-separated; default: "
        "the config's), for several cells on one router",
    )
    c.set_defaults(func=_cmd_cell)
    a = sub.add_parser("audit", help="list, replay or size up the audit log")
    a.add_argument(
        "action",
        choices=["list", "replay", "stats"],
        help="list rows, replay pick cycles, or print file sizes and rows per kind",
    )
    a.add_argument("--db", help="audit database (default: $MULTICUP_STATE_DIR/audit.db)")
    a.add_argument("--kind", help="list only this kind (plan, approval, command, ack, fault, ...)")
    a.add_argument("--plan", help="only this plan id")
    a.add_argument("--cycle", help="replay only this cycle (approval) id")
    a.add_argument("--limit", type=int, default=None)
    a.add_argument(
        "--archives",
        action="store_true",
        help="list and replay: read the archive files (audit-YYYY-MM-DD.db) too",
    )
    a.set_defaults(func=_cmd_audit)
