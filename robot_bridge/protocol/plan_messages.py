"""The planner service's messages: a ``plan_request`` and its ``plan_reply``, parsed and built
here (the service itself is :mod:`robot_bridge.service.planner_service`).

Request (JSON payload; a frame may ride along as the query's attachment, in the encoding of
:mod:`robot_bridge.protocol.frames`)::

    {"v": 1, "type": "plan_request", "id": str, "frame_id": str | "latest",
     "gripper": preset name, "config": {PlannerConfig field: value}, "max_grasps": int}

Reply::

    {"v": 1, "type": "plan_reply", "id": ..., "ok": bool, "reason": str, "frame_id": ...,
     "frame_ts": ..., "worker": ..., "duplicate": bool, "plan_ms": ...,
     "best": ..., "grasps": [...], "trace": [...], "kind": ..., "n_grasps": ..., "gripper": ...}

``best``, ``grasps``, ``trace``, ``kind``, ``n_grasps`` and ``gripper`` are exactly as ``multicup
plan --json`` writes them; ``reason`` is the planner's why-line when ``ok`` and what was wrong
with the request when not. Two optional fields, which older clients ignore: ``contact``
(``{"seal": [[...]], "lip_height_m": [[...]]}``, the contact stage's per-cup seal estimate and
lip height, row for row with ``grasps``; absent when the stage did not run) so that a console
can draw the contact discs, and ``frame_unknown: true`` on the rejection of a request that
named a frame this worker does not hold (send the frame along instead).
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from robot_bridge.errors import MessageError
from robot_bridge.protocol.messages import MAX_ID_CHARS, _load

MAX_GRASPS = 200
"""The most grasps a reply lists (``max_grasps``)."""


class UnknownFrameError(MessageError):
    """A request named a frame this worker has not seen (or no longer keeps)."""


@dataclass(frozen=True)
class PlanRequest:
    """A validated ``plan_request``."""

    id: str
    frame_id: str
    gripper: str
    config: dict[str, Any] = field(default_factory=dict)
    max_grasps: int = 20

    def to_json(self) -> str:
        return json.dumps(
            {
                "v": 1,
                "type": "plan_request",
                "id": self.id,
                "frame_id": self.frame_id,
                "gripper": self.gripper,
                "config": self.config,
                "max_grasps": self.max_grasps,
                "ts": time.time(),
            },
            separators=(",", ":"),
            allow_nan=False,
        )

    @classmethod
    def parse(cls, raw: bytes | str) -> PlanRequest:
        """Raises :class:`MessageError` saying what was wrong."""
        d = _load(raw)
        if not isinstance(d, dict):
            raise MessageError("plan_request: expected a JSON object")
        if type(d.get("v")) is not int or d["v"] != 1:
            raise MessageError(f"plan_request.v: found {d.get('v')!r}, expected 1")
        if d.get("type") != "plan_request":
            raise MessageError(f"plan_request.type: found {d.get('type')!r}, expected it")
        out: dict[str, Any] = {}
        for k in ("id", "frame_id", "gripper"):
            v = d.get(k, "latest" if k == "frame_id" else None)
            if not isinstance(v, str) or not 0 < len(v) <= MAX_ID_CHARS:
                raise MessageError(f"plan_request.{k}: found {v!r}, expected a non-empty string")
            out[k] = v
        cfg = d.get("config", {})
        if not isinstance(cfg, dict) or len(cfg) > 64:
            raise MessageError("plan_request.config: expected an object of PlannerConfig fields")
        mg = d.get("max_grasps", 20)
        if type(mg) is not int or not 0 <= mg <= MAX_GRASPS:
            raise MessageError(f"plan_request.max_grasps: found {mg!r}, expected 0..{MAX_GRASPS}")
        return cls(out["id"], out["frame_id"], out["gripper"], dict(cfg), mg)


def error_reply(rid: str | None, reason: str, worker: str, frame_id: str = "") -> dict[str, Any]:
    return {
        "v": 1,
        "type": "plan_reply",
        "id": rid,
        "ok": False,
        "reason": reason,
        "frame_id": frame_id,
        "worker": worker,
        "duplicate": False,
        "best": None,
        "grasps": [],
        "trace": [],
    }


def contact_rows(artifacts: Any, max_grasps: int) -> dict[str, Any] | None:
    """The reply's optional ``contact`` field: the first ``max_grasps`` rows of the contact
    stage's (C, n) seal estimates (0..1) and lip heights (metres), or None without the stage."""
    contact = getattr(artifacts, "contact", None)
    if contact is None:
        return None

    def rows(a: Any) -> Any:
        a = np.asarray(a, dtype=float)[:max_grasps]
        return np.where(np.isfinite(a), a, 0.0).tolist()  # strict JSON: no NaN

    return {"seal": rows(contact.seal), "lip_height_m": rows(contact.lip_height)}
