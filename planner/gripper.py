"""The multiple-suction-cup gripper: cup layout in the TCP frame, cup radius, valve channels."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from planner.errors import GripperError
from planner.tomlio import read_toml
from static import static_path

MAX_CUPS = 63
"""The sparse engine's bitmask holds one bit per cup in a signed 64-bit integer."""


def preset_names() -> list[str]:
    """Names of the gripper presets shipped in ``static/grippers``."""
    return sorted(p.stem for p in static_path("grippers").glob("*.toml"))


@dataclass(frozen=True)
class Gripper:
    """A vacuum gripper with several suction cups.

    Attributes:
        name: human-readable name (the preset name for presets).
        cup_positions: (n, 3) float64, metres, TCP frame; every cup centre has z = 0 (the
            cups and the TCP lie in one plane, condition 2 of the method).
        cup_radius: metres, the same for every cup.
        valve_channels: (n,) valve channel that switches each cup, unique and non-negative.
    """

    name: str
    cup_positions: np.ndarray
    cup_radius: float
    valve_channels: tuple[int, ...] = field(default=())

    def __post_init__(self) -> None:
        pos = np.asarray(self.cup_positions, dtype=np.float64)
        if pos.ndim != 2 or pos.shape[1] != 3 or pos.shape[0] == 0:
            raise GripperError(
                f"gripper {self.name!r} cup_positions: found shape {pos.shape}, "
                "expected (n, 3) with n >= 1"
            )
        n = pos.shape[0]
        if n > MAX_CUPS:
            raise GripperError(
                f"gripper {self.name!r} cups: found {n}, expected at most {MAX_CUPS}"
            )
        if not np.all(np.isfinite(pos)):
            raise GripperError(f"gripper {self.name!r} cup_positions: found non-finite values")
        if np.any(np.abs(pos[:, 2]) > 1e-9):
            raise GripperError(
                f"gripper {self.name!r} cup_positions: found z = {pos[:, 2].tolist()}, "
                "expected every cup centre in the TCP z = 0 plane"
            )
        if not (np.isfinite(self.cup_radius) and self.cup_radius > 0):
            raise GripperError(
                f"gripper {self.name!r} cup_radius: found {self.cup_radius}, "
                "expected a positive number of metres"
            )
        channels = tuple(int(c) for c in self.valve_channels) or tuple(range(n))
        if len(channels) != n or len(set(channels)) != n or min(channels) < 0:
            raise GripperError(
                f"gripper {self.name!r} valve_channels: found {list(channels)}, "
                f"expected {n} unique non-negative integers"
            )
        if n > 1:
            d = np.linalg.norm(pos[:, None, :] - pos[None, :, :], axis=-1)
            d[np.diag_indices(n)] = np.inf
            i, j = np.unravel_index(np.argmin(d), d.shape)
            if d[i, j] < 2 * self.cup_radius:
                raise GripperError(
                    f"gripper {self.name!r} cups {i} and {j}: found centres "
                    f"{d[i, j] * 1000:.1f} mm apart, expected at least two cup radii "
                    f"({2 * self.cup_radius * 1000:.1f} mm) so that the cups do not overlap"
                )
        pos.setflags(write=False)
        object.__setattr__(self, "cup_positions", pos)
        object.__setattr__(self, "valve_channels", channels)

    @property
    def n_cups(self) -> int:
        return int(self.cup_positions.shape[0])

    @property
    def reach(self) -> float:
        """Largest cup-centre distance from the TCP, metres."""
        return float(np.max(np.linalg.norm(self.cup_positions, axis=1)))

    @classmethod
    def from_dict(cls, data: dict[str, Any], source: str = "<dict>") -> Gripper:
        """Build from the TOML layout: ``name``, ``cup_radius_m``, ``[[cups]]`` with
        ``position_m = [x, y, z]`` and ``valve_channel``."""
        cups = data.get("cups")
        if not isinstance(cups, list) or not cups:
            raise GripperError(
                f"{source} cups: found {cups!r}, expected a non-empty [[cups]] array"
            )
        positions = []
        channels = []
        for k, cup in enumerate(cups):
            p = cup.get("position_m") if isinstance(cup, dict) else None
            if not (
                isinstance(p, list) and len(p) == 3 and all(isinstance(v, int | float) for v in p)
            ):
                raise GripperError(
                    f"{source} cups[{k}].position_m: found {p!r}, expected [x, y, z] in metres"
                )
            ch = cup.get("valve_channel", k)
            if not isinstance(ch, int) or isinstance(ch, bool):
                raise GripperError(
                    f"{source} cups[{k}].valve_channel: found {ch!r}, expected an integer"
                )
            positions.append([float(v) for v in p])
            channels.append(ch)
        radius = data.get("cup_radius_m")
        if not isinstance(radius, int | float) or isinstance(radius, bool):
            raise GripperError(
                f"{source} cup_radius_m: found {radius!r}, expected a positive number of metres"
            )
        return cls(
            name=str(data.get("name", Path(source).stem)),
            cup_positions=np.array(positions),
            cup_radius=float(radius),
            valve_channels=tuple(channels),
        )

    @classmethod
    def load(cls, name_or_path: str | Path) -> Gripper:
        """Load a preset by name (``two_cup``, ``four_cup``, ``array_4x4``) or a TOML file."""
        text = str(name_or_path)
        path = Path(text)
        if path.suffix == ".toml" or path.exists():
            return cls.from_dict(read_toml(path, "gripper"), source=str(path))
        presets = preset_names()
        if text not in presets:
            raise GripperError(
                f"gripper {text!r}: not a preset or a TOML file, expected one of {presets} "
                "or a path to a .toml file"
            )
        return cls.from_dict(read_toml(static_path("grippers", f"{text}.toml"), "gripper"), text)

    def to_dict(self) -> dict[str, Any]:
        """The TOML layout, for JSON output and round trips."""
        return {
            "name": self.name,
            "cup_radius_m": self.cup_radius,
            "cups": [
                {"position_m": p.tolist(), "valve_channel": c}
                for p, c in zip(self.cup_positions, self.valve_channels, strict=True)
            ],
        }
