"""Versioned, validated messages between the bridge and the controllers (JSON on the wire).

Every message is a JSON object with ``v`` (protocol version), ``type`` and ``ts`` (Unix
seconds). Commands also carry ``id`` (unique command id), ``plan_id``, ``scene_id`` and
``session`` (the approving operator session). See README.md "Controller protocol" for examples.
"""

from __future__ import annotations

import json
import math
import time
import uuid
from dataclasses import asdict, dataclass, field
from typing import Any, ClassVar, Literal

from robot_bridge.errors import MessageError

PROTOCOL_VERSION = 1
ArmStep = Literal["pregrasp", "grasp", "lift", "place", "home", "stop"]
ARM_STEPS: tuple[str, ...] = ("pregrasp", "grasp", "lift", "place", "home", "stop")
ACK_STATUS: tuple[str, ...] = ("done", "rejected", "failed", "stopped")
MAX_DURATION_S = 60.0
MAX_CUPS = 63


def new_id() -> str:
    return uuid.uuid4().hex


def _req(d: dict[str, Any], key: str, kinds: type | tuple[type, ...], where: str) -> Any:
    if key not in d:
        raise MessageError(f"{where}.{key}: missing")
    v = d[key]
    if isinstance(v, bool) and bool not in (kinds if isinstance(kinds, tuple) else (kinds,)):
        raise MessageError(f"{where}.{key}: found {v!r}, expected {kinds}")
    if not isinstance(v, kinds):
        raise MessageError(f"{where}.{key}: found {v!r}, expected {kinds}")
    return v


def _finite(v: Any, where: str) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise MessageError(f"{where}: found {v!r}, expected a finite number")
    return float(v)


def _text(v: Any, where: str, max_len: int = 200) -> str:
    if not isinstance(v, str) or not v or len(v) > max_len:
        raise MessageError(
            f"{where}: found {v!r}, expected a non-empty string of at most {max_len} characters"
        )
    return v


def _command_ids(d: dict[str, Any], where: str) -> tuple[str, str, str, str]:
    """The ids every command carries: id, plan_id, scene_id, session."""
    ids = [
        _text(_req(d, k, str, where), f"{where}.{k}")
        for k in ("id", "plan_id", "scene_id", "session")
    ]
    return ids[0], ids[1], ids[2], ids[3]


@dataclass(frozen=True)
class Message:
    """Base: the envelope fields and JSON encoding."""

    TYPE: ClassVar[str] = ""

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        return {"v": PROTOCOL_VERSION, "type": self.TYPE, **d}

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), separators=(",", ":"))


@dataclass(frozen=True)
class ArmCommand(Message):
    """Move the arm to joint configuration ``q`` (radians) in ``duration_s`` seconds, as step
    ``step`` of a pick; ``stop`` halts motion at once (``q`` ignored)."""

    TYPE: ClassVar[str] = "arm_cmd"
    id: str
    plan_id: str
    scene_id: str
    session: str
    step: str
    q: list[float]
    duration_s: float
    ts: float = field(default_factory=time.time)

    @classmethod
    def parse(cls, d: dict[str, Any], n_joints: int = 6) -> ArmCommand:
        w = "arm_cmd"
        step = _req(d, "step", str, w)
        if step not in ARM_STEPS:
            raise MessageError(f"{w}.step: found {step!r}, expected one of {list(ARM_STEPS)}")
        q = _req(d, "q", list, w)
        if step != "stop" and len(q) != n_joints:
            raise MessageError(f"{w}.q: found {len(q)} values, expected {n_joints} joint angles")
        qf = [_finite(v, f"{w}.q[{i}]") for i, v in enumerate(q)]
        if any(abs(v) > 4 * math.pi for v in qf):
            raise MessageError(f"{w}.q: found {qf}, expected radians within +-4 pi")
        dur = _finite(_req(d, "duration_s", (int, float), w), f"{w}.duration_s")
        if not (0 <= dur <= MAX_DURATION_S):
            raise MessageError(f"{w}.duration_s: found {dur}, expected 0 .. {MAX_DURATION_S} s")
        return cls(
            *_command_ids(d, w),
            step,
            qf,
            dur,
            _finite(d.get("ts", time.time()), f"{w}.ts"),
        )


@dataclass(frozen=True)
class ValveCommand(Message):
    """Switch cups: ``cups`` maps cup index (as a string in JSON) to "on" or "off"; cups not
    named keep their state; an empty map only reports the state."""

    TYPE: ClassVar[str] = "valve_cmd"
    id: str
    plan_id: str
    scene_id: str
    session: str
    cups: dict[str, str]
    ts: float = field(default_factory=time.time)

    @classmethod
    def parse(cls, d: dict[str, Any], n_cups: int = MAX_CUPS) -> ValveCommand:
        w = "valve_cmd"
        cups = _req(d, "cups", dict, w)
        out = {}
        for k, v in cups.items():
            if not (isinstance(k, str) and k.isdigit() and int(k) < n_cups):
                raise MessageError(
                    f"{w}.cups: found cup {k!r}, expected a cup index 0..{n_cups - 1}"
                )
            if v not in ("on", "off"):
                raise MessageError(f"{w}.cups[{k}]: found {v!r}, expected 'on' or 'off'")
            out[str(int(k))] = v
        return cls(
            *_command_ids(d, w),
            out,
            _finite(d.get("ts", time.time()), f"{w}.ts"),
        )


@dataclass(frozen=True)
class Ack(Message):
    """A controller's reply to a command. ``status``: done, rejected (malformed, refused or
    e-stopped; nothing was done), failed (started, did not finish), stopped (halted by stop or
    e-stop). ``state`` is the controller state after the command. ``duplicate`` marks a reply
    answered from the record of an earlier command with the same id."""

    TYPE: ClassVar[str] = "ack"
    id: str | None
    ok: bool
    status: str
    reason: str = ""
    state: dict[str, Any] = field(default_factory=dict)
    duplicate: bool = False
    ts: float = field(default_factory=time.time)

    @classmethod
    def parse(cls, d: dict[str, Any]) -> Ack:
        w = "ack"
        status = _req(d, "status", str, w)
        if status not in ACK_STATUS:
            raise MessageError(f"{w}.status: found {status!r}, expected one of {list(ACK_STATUS)}")
        cid = d.get("id")
        if cid is not None and not isinstance(cid, str):
            raise MessageError(f"{w}.id: found {cid!r}, expected a string or null")
        return cls(
            cid,
            bool(_req(d, "ok", bool, w)),
            status,
            str(d.get("reason", "")),
            dict(d.get("state", {})),
            bool(d.get("duplicate", False)),
            _finite(d.get("ts", time.time()), f"{w}.ts"),
        )


@dataclass(frozen=True)
class ArmState(Message):
    """Published by the arm controller: joint positions (radians), phase and the command in
    progress. phase: idle, moving, stopped, estop."""

    TYPE: ClassVar[str] = "arm_state"
    q: list[float]
    phase: str
    command_id: str | None = None
    ts: float = field(default_factory=time.time)

    @classmethod
    def parse(cls, d: dict[str, Any]) -> ArmState:
        q = [_finite(v, "arm_state.q") for v in _req(d, "q", list, "arm_state")]
        return cls(
            q,
            _req(d, "phase", str, "arm_state"),
            d.get("command_id"),
            _finite(d.get("ts", time.time()), "arm_state.ts"),
        )


@dataclass(frozen=True)
class ValveState(Message):
    """Published by the valve controller: per cup {on, vacuum_kpa (gauge), part_present}."""

    TYPE: ClassVar[str] = "valve_state"
    cups: dict[str, dict[str, Any]]
    ts: float = field(default_factory=time.time)

    @classmethod
    def parse(cls, d: dict[str, Any]) -> ValveState:
        cups = _req(d, "cups", dict, "valve_state")
        for k, c in cups.items():
            if not isinstance(c, dict) or not {"on", "vacuum_kpa", "part_present"} <= set(c):
                raise MessageError(
                    f"valve_state.cups[{k}]: found {c!r}, expected on, vacuum_kpa, part_present"
                )
        return cls(cups, _finite(d.get("ts", time.time()), "valve_state.ts"))


@dataclass(frozen=True)
class EStop(Message):
    """Stop everything now (``active`` true), or release the stop (``active`` false)."""

    TYPE: ClassVar[str] = "estop"
    active: bool
    source: str
    reason: str = ""
    ts: float = field(default_factory=time.time)

    @classmethod
    def parse(cls, d: dict[str, Any]) -> EStop:
        return cls(
            bool(_req(d, "active", bool, "estop")),
            str(d.get("source", "?")),
            str(d.get("reason", "")),
            _finite(d.get("ts", time.time()), "estop.ts"),
        )


TYPES: dict[str, type[Message]] = {
    c.TYPE: c for c in (ArmCommand, ValveCommand, Ack, ArmState, ValveState, EStop)
}


def decode(raw: bytes | str, expect: type[Message] | None = None, **limits: int) -> Any:
    """Parse and validate one message; raises :class:`MessageError` saying what was wrong."""
    try:
        d = json.loads(raw)
    except (ValueError, UnicodeDecodeError) as exc:
        raise MessageError(f"message: not JSON ({exc})") from exc
    if not isinstance(d, dict):
        raise MessageError(f"message: found {type(d).__name__}, expected a JSON object")
    v = d.get("v")
    if v != PROTOCOL_VERSION:
        raise MessageError(f"message.v: found {v!r}, expected protocol version {PROTOCOL_VERSION}")
    t = d.get("type")
    if t not in TYPES:
        raise MessageError(f"message.type: found {t!r}, expected one of {sorted(TYPES)}")
    cls = TYPES[t]
    if expect is not None and cls is not expect:
        raise MessageError(f"message.type: found {t!r}, expected {expect.TYPE!r}")
    return cls.parse(d, **limits)  # type: ignore[attr-defined]


def command_id_of(raw: bytes | str) -> str | None:
    """Best-effort id of a (possibly malformed) command, for the error reply."""
    try:
        d = json.loads(raw)
        cid = d.get("id") if isinstance(d, dict) else None
        return cid if isinstance(cid, str) and len(cid) <= 200 else None
    except (ValueError, UnicodeDecodeError):
        return None
