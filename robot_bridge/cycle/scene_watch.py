"""When a plan of a camera frame may be approved: the scene epoch (the last time the bin
changed), the arm's recent states and the camera's recent frames, as the bridge hears them.

A plan of frame F is approvable while all of these hold (docs/robot-cell.md, Approval):

1. F was captured after the scene epoch: the end of the last cycle that moved something (a
   pick's place, a stopped pick, a held part's place or release), an e-stop during a cycle,
   or the bridge's start (what happened before it is unknown to it);
2. the arm was clear of the camera's view at F's capture: its last state at or before the
   capture, and its first state after it when one came, are each at home or at the place
   pose (every joint within :data:`AT_POSE_RAD`), or have the flange and the TCP outside the
   view volume (:func:`view_volume`);
3. F is younger than ``max_frame_age_s`` (a dead camera's last frame goes stale);
4. no newer frame the bridge holds shows the depth under an active cup's disc, at the grasp
   or along its approach from the pregrasp, changed by more than ``depth_change_mm`` (the
   median absolute change over the disc's pixels, readings in both frames). It needs the
   plan's frame's pixels (``camera/depth``); a frame the bridge knows only from its note on
   ``camera/info`` is judged by 1-3 alone.

Times: a frame's capture time is the camera's clock, an arm state's the arm controller's,
the epoch and the age the bridge's; they must agree (NTP), as for the command window.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from robot_bridge.cell_config import CellConfig

if TYPE_CHECKING:
    from planner.result import Grasp
    from robot_bridge.protocol.messages import ArmState

AT_POSE_RAD = 0.05
"""Radians: an arm within this of home or the place pose on every joint is clear of the view."""

APPROACH_SAMPLES = 4
"""Discs per cup checked for a depth change: at the grasp and back along the approach."""


def clock(ts: float) -> str:
    """A Unix time as the bridge's local wall-clock time, to the millisecond."""
    return time.strftime("%H:%M:%S", time.localtime(ts)) + f".{int(ts % 1 * 1000):03d}"


def view_volume(cell: CellConfig) -> tuple[np.ndarray, np.ndarray] | None:
    """The box (lower (3,), upper (3,), metres, base frame) that holds the camera's view of
    the tote: the bin walls' bounding box together with the camera's position, from the walls'
    bottom up to the camera, grown by half the gripper body's largest side. It holds every ray
    from the camera to the tote (a convex hull of points inside it). None without bin walls."""
    if not cell.walls:
        return None
    lo = np.min([w.center - w.size / 2 for w in cell.walls], axis=0)
    hi = np.max([w.center + w.size / 2 for w in cell.walls], axis=0)
    cam = cell.T_base_camera[:3, 3]
    lo, hi = np.minimum(lo, cam), np.maximum(hi, cam)
    margin = float(np.max(cell.body_size)) / 2
    return lo - margin, hi + margin


@dataclass(frozen=True)
class FrameNote:
    """A frame as the bridge keeps it.

    Attributes:
        frame_id: the camera's id.
        ts: capture time, Unix seconds (camera clock).
        depth: (h, w) uint16, 0.1 mm counts (0 = no reading), decimated; None without pixels.
        K: (3, 3) float64 intrinsics of ``depth``'s pixels, or None.
    """

    frame_id: str
    ts: float
    depth: np.ndarray | None = None
    K: np.ndarray | None = None


class SceneWatch:
    """The bridge's memory for approvals: the scene epoch, arm states and recent frames.

    ``fk(q) -> (T_base_flange, T_base_tcp)`` gives the arm's flange and TCP poses (4, 4) for
    joints ``q`` (radians); it runs under this object's lock. Thread-safe."""

    def __init__(
        self,
        cell: CellConfig,
        fk: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]],
        now: float | None = None,
    ) -> None:
        self.cell = cell
        self.fk = fk
        self.max_age = cell.approval.max_frame_age_s
        self.volume = view_volume(cell)
        self._lock = threading.Lock()
        self._epoch = time.time() if now is None else now
        self._cause = "the bridge's start"
        self._frames: dict[str, FrameNote] = {}
        # Enough for the age limit at the arm's moving rate (50 Hz) with room to spare.
        self._arm: deque[tuple[float, np.ndarray, str]] = deque(
            maxlen=int(60 * max(10.0, self.max_age + 5.0))
        )

    # -- what the bridge hears ------------------------------------------------------------
    def changed(self, cause: str, ts: float | None = None) -> float:
        """The bin changed at ``ts`` (now by default) because of ``cause`` ("the last pick's
        place"); returns the new epoch. The epoch never goes back."""
        t = time.time() if ts is None else ts
        with self._lock:
            if t >= self._epoch:
                self._epoch, self._cause = t, cause
            return self._epoch

    @property
    def epoch(self) -> tuple[float, str]:
        """The scene epoch (Unix seconds) and what set it."""
        with self._lock:
            return self._epoch, self._cause

    def note_arm(self, state: ArmState) -> None:
        with self._lock:
            self._arm.append((float(state.ts), np.asarray(state.q, dtype=np.float64), state.phase))

    def note_frame(self, note: FrameNote) -> None:
        """A frame (id and time, from ``camera/info``) or its pixels (from ``camera/depth``):
        merged by id; frames past the age limit are forgotten."""
        with self._lock:
            old = self._frames.get(note.frame_id)
            if old is not None and note.depth is None:
                note = old
            self._frames[note.frame_id] = note
            cutoff = time.time() - self.max_age - 1.0
            for fid in [f for f, n in self._frames.items() if n.ts < cutoff]:
                del self._frames[fid]

    def frame(self, frame_id: str) -> FrameNote | None:
        with self._lock:
            return self._frames.get(frame_id)

    # -- the rule ---------------------------------------------------------------------------
    def refusal(self, frame_id: str, grasp: Grasp | None = None, now: float | None = None) -> str:
        """Why a plan of frame ``frame_id`` (and ``grasp`` on it, camera frame) may not be
        approved now, naming the condition that failed; "" when it may."""
        t_now = time.time() if now is None else now
        with self._lock:
            note = self._frames.get(frame_id)
            epoch, cause = self._epoch, self._cause
            if note is None:
                return (
                    f"plan's frame {frame_id} is not one the bridge has seen in the last "
                    f"{self.max_age:.1f} s; plan again on a new frame"
                )
            if note.ts <= epoch:
                return (
                    f"plan's frame {frame_id} was captured at {clock(note.ts)}, before "
                    f"{cause} at {clock(epoch)}; plan again"
                )
            arm = self._arm_refusal(note.ts)
            if arm:
                return f"plan's frame {frame_id} was captured at {clock(note.ts)} {arm}; plan again"
            age = t_now - note.ts
            if age > self.max_age:
                return (
                    f"plan's frame {frame_id} is {age:.1f} s old, beyond the "
                    f"{self.max_age:.1f} s limit ([approval] max_frame_age_s; has the camera "
                    "stopped?); plan again on a new frame"
                )
            if grasp is None or note.depth is None:
                return ""
            newer = sorted(
                (n for n in self._frames.values() if n.ts > note.ts and n.depth is not None),
                key=lambda n: n.ts,
            )
        return self._depth_refusal(note, newer, grasp)

    def _arm_refusal(self, ts: float) -> str:
        """'' when the arm was clear of the view at ``ts``, else why not (the lock is held)."""
        before = after = None
        for s in reversed(self._arm):
            if s[0] <= ts:
                before = s
                break
            after = s
        if before is None:
            return "with no arm state known from before it (the arm's position is unknown)"
        for s in (before, after):
            if s is not None:
                why = self._over_bin(s[1])
                if why:
                    return f"while the arm was in the camera's view ({why}, state of {clock(s[0])})"
        return ""

    def _over_bin(self, q: np.ndarray) -> str:
        cell = self.cell
        for pose in (cell.home_q, cell.place_q):
            if q.shape == pose.shape and float(np.max(np.abs(q - pose))) <= AT_POSE_RAD:
                return ""
        if self.volume is None:
            return "away from home and place, and the cell has no bin walls to bound the view"
        lo, hi = self.volume
        for name, T in zip(("flange", "TCP"), self.fk(q), strict=True):
            p = T[:3, 3]
            if np.all(p >= lo) and np.all(p <= hi):
                return f"the {name} at ({p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f}) m is over the tote"
        return ""

    def _depth_refusal(self, plan: FrameNote, newer: list[FrameNote], grasp: Grasp) -> str:
        limit = self.cell.approval.depth_change_mm
        assert plan.depth is not None and plan.K is not None
        discs = cup_discs(grasp, self.cell, plan.K, plan.depth.shape)
        for n in newer:
            assert n.depth is not None
            if n.depth.shape != plan.depth.shape:
                return (
                    f"frame {n.frame_id} has another size than the plan's frame "
                    f"{plan.frame_id}; plan again"
                )
            for cup, where, (rows, cols) in discs:
                a = plan.depth[rows, cols].astype(np.float64)
                b = n.depth[rows, cols].astype(np.float64)
                both = (a > 0) & (b > 0)
                if np.count_nonzero(a > 0) >= 3 and np.count_nonzero(both) * 2 < np.count_nonzero(
                    a > 0
                ):
                    return (
                        f"the bin changed under the grasp since the plan's frame "
                        f"{plan.frame_id}: frame {n.frame_id} has lost the depth readings "
                        f"under cup {cup} ({where}); plan again"
                    )
                if not np.any(both):
                    continue
                mm = float(np.median(np.abs(a[both] - b[both]))) / 10.0
                if mm > limit:
                    return (
                        f"the bin changed under the grasp since the plan's frame "
                        f"{plan.frame_id}: frame {n.frame_id} shows the depth under cup {cup} "
                        f"({where}) changed by {mm:.1f} mm (median), beyond "
                        f"{limit:.1f} mm ([approval] depth_change_mm); plan again"
                    )
        return ""


def cup_discs(
    grasp: Grasp, cell: CellConfig, K: np.ndarray, shape: tuple[int, ...]
) -> list[tuple[int, str, tuple[np.ndarray, np.ndarray]]]:
    """The pixels (rows, cols) of each active cup's disc at the grasp and at
    :data:`APPROACH_SAMPLES` - 1 points back along the approach to the pregrasp, in an image
    of ``shape`` (h, w) with intrinsics ``K``; the grasp is camera frame (z away from the
    camera). Returns (cup, where, pixels) for the discs that fall in the image."""
    h, w = int(shape[0]), int(shape[1])
    centers = np.asarray(grasp.cup_centers, dtype=np.float64)
    approach = np.asarray(grasp.rotation, dtype=np.float64)[:, 2]
    radius = float(cell.gripper.cup_radius)
    out = []
    for cup in (int(i) for i in np.flatnonzero(grasp.active)):
        for k in range(APPROACH_SAMPLES):
            back = cell.pregrasp_offset * k / max(1, APPROACH_SAMPLES - 1)
            x, y, z = centers[cup] - back * approach
            if not z > 1e-3:
                continue
            u, v = K[0, 0] * x / z + K[0, 2], K[1, 1] * y / z + K[1, 2]
            r = max(1.0, K[0, 0] * radius / z)
            c0, c1 = max(0, math.floor(u - r)), min(w - 1, math.ceil(u + r))
            r0, r1 = max(0, math.floor(v - r)), min(h - 1, math.ceil(v + r))
            if c0 > c1 or r0 > r1:
                continue
            rr, cc = np.mgrid[r0 : r1 + 1, c0 : c1 + 1]
            inside = (cc - u) ** 2 + (rr - v) ** 2 <= r * r
            if not np.any(inside):
                continue
            where = "at the grasp" if k == 0 else f"{back * 1000:.0f} mm back along the approach"
            out.append((cup, where, (rr[inside], cc[inside])))
    return out
