"""The simulated cell: a router plus the simulated arm and valve controllers
(:mod:`robot_bridge.simcell.sim_arm`, :mod:`robot_bridge.simcell.sim_valve`), each speaking the
real protocol over a real Zenoh session, and optionally a camera
(:mod:`robot_bridge.simcell.camera`): the embedded default of multicup."""

from __future__ import annotations

import sys
import threading
from collections.abc import Callable
from typing import Any

import numpy as np

from planner.scene import Scene
from robot_bridge.cell_config import CellConfig
from robot_bridge.controllers.controller import Faults
from robot_bridge.network.zenoh_session import credentials, open_session
from robot_bridge.reachability import Reachability
from robot_bridge.simcell.sim_arm import SimArm
from robot_bridge.simcell.sim_controller import STATE_HZ_IDLE, STATE_HZ_MOVING
from robot_bridge.simcell.sim_valve import SimValve

__all__ = [
    "STATE_HZ_IDLE",
    "STATE_HZ_MOVING",
    "SimArm",
    "SimCell",
    "SimValve",
    "bin_rerender",
    "ensure_credentials",
]


def bin_rerender(
    bin_sim: Any, name: str, camera_height: float, seed: int = 0
) -> Callable[[list[int]], Scene]:
    """For a MuJoCo bin (:class:`planner.sim.bin_sim.BinSim`): a function that takes the given
    ground-truth object ids (1-based) out of the bin, lets the rest resettle and renders it
    again from the same camera (for :class:`SimCell`'s ``rerender``)."""
    from planner.sim.bins import render_bin

    rng = np.random.default_rng(seed + 1)

    def rerender(object_ids: list[int]) -> Scene:
        bin_sim.remove([k - 1 for k in object_ids])
        return render_bin(
            bin_sim.items,
            bin_sim.poses(),
            bin_sim.present,
            bin_sim.tote,
            rng,
            camera_height=camera_height,
            name=name,
        )

    return rerender


def ensure_credentials(cell: CellConfig) -> None:
    """Make the cell's credentials if any are missing, or its router's ACL if it is for other
    cells (as ``multicup cell init`` would), saying so on stderr, so that a first ``make run``
    needs no step before it."""
    creds = credentials(cell.zenoh)
    if not creds.complete() or cell.name not in creds.cells():
        report = creds.init([cell.name])
        if report.created:  # else another process made them first
            print(f"multicup: made the Zenoh credentials: {report.line()}", file=sys.stderr)


def warn_of_peers(router: Any) -> Any:
    """Say on stderr when a peer-mode session connects to ``router`` (it cannot be refused
    there: Zenoh's access control has no subject for a mode). Its identity's rights still bound
    it, but the router does not route between peers, so such a controller or bridge seems
    dead to the others; it must connect as a client. Returns the listener (keep it)."""
    import zenoh

    def on_event(event: Any) -> None:
        t = event.transport
        if event.kind == zenoh.SampleKind.PUT and t.whatami == zenoh.WhatAmI.PEER:
            print(
                f"multicup: a peer-mode session (zenoh id {t.zid}) connected to the cell's "
                "router; it will not reach other peers through it: connect as a client "
                "(docs/security-cell.md)",
                file=sys.stderr,
                flush=True,
            )

    return router.info.declare_transport_events_listener(on_event, history=False)


class SimCell:
    """A Zenoh router plus the simulated arm and valve controllers (each its own session) and,
    with ``camera_hz`` > 0, a camera publishing depth frames of the bin as it is.

    ``rerender(object_ids) -> Scene``, when given, is the bin behind the scene: objects let go
    at the place pose leave it (the rest resettle) and the cups and the camera see the new
    scene; the ids are the ground-truth object ids (1-based) of ``scene.truth["object_id"]``.
    """

    def __init__(
        self,
        cell: CellConfig,
        scene: Scene,
        arm_faults: Faults | None = None,
        valve_faults: Faults | None = None,
        camera_hz: float = 0.0,
        rerender: Callable[[list[int]], Scene] | None = None,
        router: bool = True,
    ) -> None:
        self.cell = cell
        # router=False: join a router that already runs (several cells on one router).
        self.router = None
        self._peer_watch: Any = None
        if router:
            ensure_credentials(cell)
            self.router = open_session(cell.zenoh, "router")
            self._peer_watch = warn_of_peers(self.router)
        self.reach = Reachability(cell)
        # The valve model does FK in its own thread: give it its own Pinocchio data.
        self.arm = SimArm(cell, self.reach, arm_faults)
        self.valve = SimValve(cell, Reachability(cell), scene, valve_faults)
        self.rerender = rerender
        self.picked: list[int] = []
        self.valve.on_release = self._released
        self.camera: Any = None
        self._camera_session: Any = None
        if camera_hz > 0:
            from robot_bridge.simcell.camera import CameraPublisher

            self._camera_session = open_session(cell.zenoh, "client", identity="camera")
            self.camera = CameraPublisher(
                self._camera_session, cell.name, lambda: self.valve.scene, camera_hz
            )

    @property
    def scene(self) -> Scene:
        """The bin as the cups and the camera see it now."""
        return self.valve.scene

    def set_scene(self, scene: Scene) -> None:
        self.valve.set_scene(scene)

    def _released(self, objects: list[int], q: np.ndarray) -> None:
        # Let go at the place pose: those objects are out of the bin. Elsewhere they stay.
        if self.rerender is None or float(np.max(np.abs(q - self.cell.place_q))) > 0.05:
            return
        self.picked += objects
        rerender = self.rerender
        # Resettling takes seconds: never inside the valve's reply.
        threading.Thread(
            target=lambda: self.valve.set_scene(rerender(objects)), name="rerender", daemon=True
        ).start()

    def set_gripper(self, gripper: Any) -> None:
        """Mount another gripper on the simulated cell (the valve block follows its cups)."""
        self.cell = self.cell.with_gripper(gripper)
        self.valve.set_gripper(self.cell)

    def close(self) -> None:
        if self.camera is not None:
            self.camera.close()
            try:
                self._camera_session.close()
            except Exception:
                pass
        self.arm.close()
        self.valve.close()
        try:
            if self.router is not None:
                self.router.close()
        except Exception:
            pass

    def __enter__(self) -> SimCell:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
