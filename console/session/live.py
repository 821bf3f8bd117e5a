"""The live camera feed of the console: the newest depth frame of the cell, decoded off
Zenoh's callback thread, handed to the operator session (which re-plans; the newest frame
wins, an older one still being decoded or planned is dropped)."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any

from console.session.latest import Newest
from robot_bridge.protocol.frames import DepthFrame, FrameError, decode_frame
from robot_bridge.protocol.keys import Keys

STALE_S = 2.0
"""Seconds without a new frame after which the console says the camera has gone quiet. Whether
a plan may be approved is the bridge's answer (:meth:`robot_bridge.bridge.Bridge.approvability`:
scene epoch, arm clear of the view, the cell's ``[approval] max_frame_age_s``, no change under
the cups), shown as it is."""


class FrameFeed:
    """Subscribe to ``multicup/<cell>/camera/depth`` on ``session``; ``on_frame(frame)`` runs
    in the feed's own thread for the newest frame (malformed frames are counted, never used).

    Attributes:
        latest: the newest decoded frame (None before the first).
        received, malformed, dropped: counts (dropped: superseded before they were decoded).
    """

    def __init__(self, session: Any, cell: str, on_frame: Callable[[DepthFrame], Any]) -> None:
        self.on_frame = on_frame
        self.latest: DepthFrame | None = None
        self.received = 0
        self.malformed = 0
        self.dropped = 0
        self.last_error = ""
        self._raws: Newest[bytes] = Newest()
        self._sub = session.declare_subscriber(Keys(cell).camera_depth, self._on_sample)
        self._thread = threading.Thread(target=self._run, name="frame feed", daemon=True)
        self._thread.start()

    def _on_sample(self, sample: Any) -> None:
        self.received += 1
        if self._raws.put(sample.payload.to_bytes()):
            self.dropped += 1

    def _run(self) -> None:
        while (raw := self._raws.take()) is not None:
            try:
                frame = decode_frame(raw)
            except FrameError as exc:
                self.malformed += 1
                self.last_error = str(exc)
                continue
            self.latest = frame
            try:
                self.on_frame(frame)
            except Exception as exc:  # the session shows planning errors itself
                self.last_error = f"{type(exc).__name__}: {exc}"

    def age_s(self) -> float | None:
        """Seconds since the newest frame was captured (None before the first)."""
        f = self.latest
        return None if f is None else time.time() - f.ts

    def close(self) -> None:
        self._raws.close()
        try:
            self._sub.undeclare()
        except Exception:
            pass


def freshness_text(frame_age: float | None, plan_age: float | None, refusal: str | None) -> str:
    """One line: the newest frame's age, the plan's frame's age, and whether the bridge would
    approve the plan on screen: ``refusal`` is its reason not to ("" when it would, None when
    there is no plan of a frame)."""
    if frame_age is None:
        return "live: **no frame yet** from the camera"
    line = f"live: frame {frame_age:.1f} s old"
    if plan_age is not None:
        line += f" · plan {plan_age:.1f} s old"
    if frame_age > STALE_S:
        line += f" · **the camera has sent nothing for {frame_age:.1f} s**"
    if refusal:
        line += f" · **NOT APPROVABLE: {refusal}**"
    elif refusal == "":
        line += " · approvable"
    return line
