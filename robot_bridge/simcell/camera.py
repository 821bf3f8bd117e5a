"""A camera that publishes depth frames of a scene on ``multicup/<cell>/camera/depth`` at a
fixed rate (the simulated cell's camera; a real driver publishes the same bytes), and a small
JSON note of the newest frame on ``multicup/<cell>/camera/info``."""

from __future__ import annotations

import json
import threading
from collections.abc import Callable
from typing import Any

from robot_bridge.protocol.frames import encode_frame, frame_from_scene, new_frame_id
from robot_bridge.protocol.keys import Keys


class CameraPublisher:
    """Publish ``scene_fn()`` as a frame every ``1 / rate_hz`` seconds on ``session``.

    Attributes:
        last_frame_id: the id of the newest published frame ("" before the first).
        published: how many frames went out.
    """

    def __init__(
        self, session: Any, cell: str, scene_fn: Callable[[], Any], rate_hz: float
    ) -> None:
        if not rate_hz > 0:
            raise ValueError(f"camera rate: found {rate_hz!r}, expected > 0 frames per second")
        self.keys = Keys(cell)
        self.cell = cell
        self.scene_fn = scene_fn
        self.period = 1.0 / rate_hz
        self.last_frame_id = ""
        self.published = 0
        self._pub = session.declare_publisher(self.keys.camera_depth)
        self._info = session.declare_publisher(self.keys.camera_info)
        self._closed = threading.Event()
        self._thread = threading.Thread(target=self._loop, name=f"camera {cell}", daemon=True)
        self._thread.start()

    def publish_now(self) -> str:
        """Publish one frame of the current scene at once; returns its id."""
        frame = frame_from_scene(self.scene_fn(), self.cell, new_frame_id())
        self._pub.put(encode_frame(frame))
        info = {"v": 1, "type": "frame_info", "frame_id": frame.frame_id, "ts": frame.ts}
        self._info.put(json.dumps(info))
        self.last_frame_id = frame.frame_id
        self.published += 1
        return frame.frame_id

    def _loop(self) -> None:
        while not self._closed.is_set():
            try:
                self.publish_now()
            except Exception:  # the session closed under us, or the scene is being replaced
                if self._closed.is_set():
                    return
            self._closed.wait(self.period)

    def close(self) -> None:
        self._closed.set()
        self._thread.join(2.0)
