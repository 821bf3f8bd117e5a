"""multicup robot bridge, in layers (each imports only the ones above it in this list):

* ``errors``, ``transforms``, ``state_dir``, ``sqlite_store``: the foundation;
* ``protocol/``: the contract on the wire (keys, messages, frames, plan messages);
* ``cell_config``, ``audit``: the cell's configuration and the audit log;
* ``network/`` (Zenoh sessions, credentials, the ACL, the e-stop, liveliness),
  ``reachability`` (Pinocchio) and ``controllers/`` (the exactly-once controller base);
* ``cycle/`` (one pick cycle: steps, safe state, recovery) and ``simcell/`` (the simulated
  arm, valve and camera);
* ``bridge`` (:class:`~robot_bridge.bridge.Bridge`) and ``sim``
  (:class:`~robot_bridge.sim.SimCell`);
* ``service/``: the planner as a Zenoh service; ``cli``: the commands.

Heavy pieces (Zenoh, Pinocchio) load when their names are first used, so that importing a
message type stays cheap. Module paths of the flat layout before these sub-packages still
import for one release, with a deprecation warning (:mod:`robot_bridge._moved`)."""

from __future__ import annotations

from importlib import import_module
from typing import Any

from robot_bridge import _moved

_moved.install()

_NAMES = {
    "AuditLog": "robot_bridge.audit",
    "UnfinishedCycle": "robot_bridge.audit",
    "default_audit_path": "robot_bridge.audit",
    "Bridge": "robot_bridge.bridge",
    "Recovery": "robot_bridge.bridge",
    "CycleReport": "robot_bridge.cycle.pick_sequence",
    "StepReport": "robot_bridge.cycle.pick_sequence",
    "PICK_STEPS": "robot_bridge.cycle.pick_sequence",
    "CellConfig": "robot_bridge.cell_config",
    "Reachability": "robot_bridge.reachability",
    "Reach": "robot_bridge.reachability",
    "SimCell": "robot_bridge.sim",
    "SimArm": "robot_bridge.sim",
    "SimValve": "robot_bridge.sim",
    "Faults": "robot_bridge.controllers.controller",
    "CommandServer": "robot_bridge.controllers.controller",
    "Keys": "robot_bridge.protocol.keys",
    "grasp_hash": "robot_bridge.cycle.approval",
    "BridgeError": "robot_bridge.errors",
    "ApprovalError": "robot_bridge.errors",
    "MessageError": "robot_bridge.errors",
    "CellConfigError": "robot_bridge.errors",
}

__all__ = sorted(_NAMES)


def __getattr__(name: str) -> Any:
    if name in _NAMES:
        return getattr(import_module(_NAMES[name]), name)
    raise AttributeError(f"module 'robot_bridge' has no attribute {name!r}")
