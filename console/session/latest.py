"""A one-item mailbox where the newest item wins: the console's camera feed and its planner
thread both work on the newest thing they were given and drop what it superseded."""

from __future__ import annotations

import threading
from typing import Generic, TypeVar

T = TypeVar("T")


class Newest(Generic[T]):
    """Thread-safe: :meth:`put` replaces an item still waiting; :meth:`take` blocks for one."""

    def __init__(self) -> None:
        self._cv = threading.Condition()
        self._item: T | None = None
        self._closed = False

    def put(self, item: T) -> bool:
        """Leave ``item`` for the taker; True when it replaced one not taken yet."""
        with self._cv:
            replaced = self._item is not None
            self._item = item
            self._cv.notify()
            return replaced

    def take(self) -> T | None:
        """The newest item, waiting for one; None once :meth:`close` was called."""
        with self._cv:
            while self._item is None and not self._closed:
                self._cv.wait()
            if self._closed:
                return None
            item, self._item = self._item, None
            return item

    @property
    def closed(self) -> bool:
        with self._cv:
            return self._closed

    def close(self) -> None:
        """Wake the taker for good; what is still waiting is dropped."""
        with self._cv:
            self._closed = True
            self._cv.notify_all()
