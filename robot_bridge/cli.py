"""``multicup sim-cell`` and ``multicup audit`` commands."""

from __future__ import annotations

import argparse
import os
import signal
import threading
from pathlib import Path

from robot_bridge.audit import AuditLog


def default_audit_path() -> Path:
    """``$MULTICUP_STATE_DIR/audit.db``, by default ``~/.local/state/multicup/audit.db``."""
    base = os.environ.get("MULTICUP_STATE_DIR") or str(Path.home() / ".local/state/multicup")
    return Path(base) / "audit.db"


def _cmd_sim_cell(args: argparse.Namespace) -> int:
    from planner.cli import resolve_scene
    from planner.gripper import Gripper
    from robot_bridge.cell_config import CellConfig
    from robot_bridge.controller import Faults
    from robot_bridge.sim import SimCell

    cell = CellConfig.load(args.config)
    if args.gripper:
        cell = cell.with_gripper(Gripper.load(args.gripper))
    if args.endpoint:
        cell = cell.with_zenoh(router_endpoint=args.endpoint)
    scene = resolve_scene(args.scene)
    arm_f = Faults(
        delay_s=args.fault_delay, drop_replies=args.fault_drop, die_after_s=args.fault_die_after
    )
    valve_f = Faults(delay_s=args.fault_delay, leak_cup=args.fault_leak_cup)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    with SimCell(cell, scene, arm_f, valve_f):
        print(
            f"sim-cell {cell.name}: router on {cell.zenoh.router_endpoint}, simulated arm and "
            f"valve controllers alive (scene {scene.name}, gripper {cell.gripper.name}); "
            "Ctrl-C to stop",
            flush=True,
        )
        try:
            while not stop.wait(0.2):
                pass
        except KeyboardInterrupt:
            pass
    print("sim-cell stopped", flush=True)
    return 0


def _cmd_audit(args: argparse.Namespace) -> int:
    path = Path(args.db) if args.db else default_audit_path()
    if not path.is_file():
        from planner.errors import InputFileError

        raise InputFileError(f"audit log {str(path)!r}: not found (set --db or MULTICUP_STATE_DIR)")
    log = AuditLog(path)
    if args.action == "list":
        for e in log.events(kind=args.kind, plan_id=args.plan, limit=args.limit):
            print(e.line())
        return 0
    # replay: the pick cycles, step by step, as they happened.
    cycles = [
        e for e in log.events(kind="cycle", plan_id=args.plan) if e.payload.get("event") == "end"
    ]
    if args.cycle:
        cycles = [e for e in cycles if e.command_id == args.cycle]
    for c in cycles:
        start = log.events(kind="cycle", command_id=c.command_id)[0]
        print(
            f"cycle {c.command_id} plan {c.plan_id} by {c.session}: "
            f"{'completed' if c.payload.get('ok') else 'stopped: ' + c.payload.get('reason', '')}"
        )
        for e in log.events(plan_id=c.plan_id, since=start.seq - 1):
            if e.seq > c.seq:
                break
            print("  " + e.line())
    return 0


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
    p.set_defaults(func=_cmd_sim_cell)
    a = sub.add_parser("audit", help="list or replay the audit log")
    a.add_argument("action", choices=["list", "replay"])
    a.add_argument("--db", help="audit database (default: $MULTICUP_STATE_DIR/audit.db)")
    a.add_argument("--kind", help="list only this kind (plan, approval, command, ack, fault, ...)")
    a.add_argument("--plan", help="only this plan id")
    a.add_argument("--cycle", help="replay only this cycle (approval) id")
    a.add_argument("--limit", type=int, default=None)
    a.set_defaults(func=_cmd_audit)
