"""Which cups hold a part: the bridge's memory behind the safe-state rule (issue 13).

A cup is *engaged* while the running sequence has it switched on, and *held* once an engaged
cup has reported *part present*: a fault never switches a held cup off, because that would drop
the part. Valve reports arrive on Zenoh's threads while a sequence runs, hence the lock.
"""

from __future__ import annotations

import threading
from typing import Any


class HeldCups:
    """The engaged and the held cup indices of one gripper; thread-safe."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._engaged: set[int] = set()
        self._held: set[int] = set()

    def held(self) -> tuple[int, ...]:
        """The held cups, sorted."""
        with self._lock:
            return tuple(sorted(self._held))

    def engage(self, cups: list[int]) -> None:
        """``cups`` are being switched on; the held cups stay engaged."""
        with self._lock:
            self._engaged = set(cups) | self._held

    def disengage(self) -> bool:
        """Every cup was switched off on purpose; returns whether any had been held."""
        with self._lock:
            changed = bool(self._held)
            self._engaged.clear()
            self._held.clear()
        return changed

    def note(self, cups: dict[str, Any]) -> tuple[int, ...] | None:
        """A valve report ``{"<i>": {on, part_present, ...}}``: engaged cups reporting a part
        become held. Returns the held cups when that added one, else None."""
        new = False
        with self._lock:
            for i in self._engaged:
                c = cups.get(str(i))
                present = isinstance(c, dict) and c.get("on") and c.get("part_present")
                if present and i not in self._held:
                    self._held.add(i)
                    new = True
            held = tuple(sorted(self._held))
        return held if new else None

    def settle(self, cups: dict[str, Any]) -> set[int]:
        """A fresh valve report after a stop: every engaged cup on with a part joins the held
        cups, a held cup that is off is held no more. Returns the held cups."""
        with self._lock:
            for i, c in cups.items():
                present = isinstance(c, dict) and c.get("on") and c.get("part_present")
                if present and int(i) in self._engaged:
                    self._held.add(int(i))
            self._held = {i for i in self._held if bool(cups.get(str(i), {}).get("on", True))}
            return set(self._held)

    def suspect_all(self, n_cups: int) -> None:
        """Nothing is known of the cups (a dead bridge switched them): any of the ``n_cups``
        that is on with a part is to be held."""
        with self._lock:
            self._held = set()
            self._engaged = set(range(n_cups))

    def keep_held_only(self) -> set[int]:
        """Only the held cups stay engaged; returns them."""
        with self._lock:
            self._engaged = set(self._held)
            return set(self._held)
