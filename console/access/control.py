"""Who may act: one browser holds control at a time; the others watch and can ask for it."""

from __future__ import annotations

import threading
from dataclasses import dataclass

from planner.errors import MulticupError


class ControlError(MulticupError):
    """A browser without control tried to act."""


@dataclass(frozen=True)
class ControlState:
    """holder: client id with control (None: nobody); waiting: client ids that asked."""

    holder: int | None
    waiting: tuple[int, ...]


class ControlArbiter:
    """Thread-safe control token among connected browsers."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._holder: int | None = None
        self._waiting: list[int] = []

    @property
    def state(self) -> ControlState:
        with self._lock:
            return ControlState(self._holder, tuple(self._waiting))

    def request(self, client: int) -> bool:
        """Take control if free (True), else queue the request (False)."""
        with self._lock:
            if self._holder is None or self._holder == client:
                self._holder = client
                if client in self._waiting:
                    self._waiting.remove(client)
                return True
            if client not in self._waiting:
                self._waiting.append(client)
            return False

    def release(self, client: int) -> int | None:
        """The holder gives control away, to the first who asked; returns the new holder."""
        with self._lock:
            if self._holder != client:
                return self._holder
            self._holder = self._waiting.pop(0) if self._waiting else None
            return self._holder

    def disconnect(self, client: int) -> int | None:
        with self._lock:
            if client in self._waiting:
                self._waiting.remove(client)
        return self.release(client)

    def holds(self, client: int) -> bool:
        with self._lock:
            return self._holder == client

    def check(self, client: int, action: str) -> None:
        """Raise :class:`ControlError` unless ``client`` holds control."""
        with self._lock:
            holder = self._holder
        if holder != client:
            who = "nobody holds control" if holder is None else f"browser {holder} holds control"
            raise ControlError(
                f"{action}: refused, {who}; press 'Take control' (the holder is asked to hand over)"
            )
