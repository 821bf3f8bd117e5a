"""The key expressions: the contract outside controllers are written against."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any


class _Key:
    """A key expression below the cell's prefix, read as an attribute of :class:`Keys`
    (``Keys("a").arm_cmd == "multicup/a/arm/cmd"``): one line per key instead of a property
    each."""

    def __init__(self, tail: str, doc: str = "") -> None:
        self.tail = tail
        self.__doc__ = doc or f"``multicup/<cell>/{tail}``."

    def __get__(self, keys: Any, owner: type | None = None) -> str:
        if keys is None:
            return f"multicup/<cell>/{self.tail}"
        return f"{keys.prefix}/{self.tail}"


@dataclass(frozen=True)
class Keys:
    """Key expressions of one cell."""

    cell: str

    arm_cmd = _Key("arm/cmd")
    valve_cmd = _Key("valve/cmd")
    arm_state = _Key("arm/state")
    valve_state = _Key("valve/state")
    estop = _Key(
        "estop",
        "E-stop trigger, any identity "
        "(a release here is ignored: :mod:`robot_bridge.network.estop`).",
    )
    estop_release = _Key(
        "estop/release", "E-stop release, the bridge only (:mod:`robot_bridge.network.estop`)."
    )
    camera_depth = _Key(
        "camera/depth", "Depth frames, binary (:mod:`robot_bridge.protocol.frames`)."
    )
    camera_info = _Key(
        "camera/info", "The newest frame's id and time, JSON (small, for who needs no pixels)."
    )
    planner_plan = _Key(
        "planner/plan",
        "The planner service's queryable (:mod:`robot_bridge.service.planner_service`).",
    )

    @property
    def prefix(self) -> str:
        return f"multicup/{self.cell}"

    def alive(self, who: str) -> str:
        return f"{self.prefix}/alive/{who}"

    def alive_planner(self, worker: str) -> str:
        return f"{self.prefix}/alive/planner/{worker}"
