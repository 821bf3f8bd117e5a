"""The 3D layers: what the planner saw and decided, drawn in viser in the robot base frame.

The planner works in the camera frame; everything here is mapped by the cell's camera-to-base
transform so that the tote, the arm and the grasps share one z-up world. The shapes and
colours are in :mod:`console.screen.geometry` (re-exported here).
"""

from __future__ import annotations

import functools
import threading
from collections.abc import Callable
from typing import Any

import numpy as np

from console.screen.geometry import (
    affordance_colors,
    circle_segments,
    disc_mesh,
    geometry_mesh,
    icosphere,
    most_cups_per_cell,
    seal_colors,
    unit_box,
    wxyz,
)
from planner import Gripper, PlanResult, Scene
from planner.geometry.camera import point_map
from planner.stages.normal_check import cup_centers
from robot_bridge.cell_config import CellConfig

__all__ = [
    "FAILED",
    "LAYERS",
    "OFF",
    "ON",
    "Layers",
    "affordance_colors",
    "circle_segments",
    "disc_mesh",
    "seal_colors",
    "wxyz",
]

LAYERS = ("points", "voxels", "kernel hits", "dropped", "candidates", "selected", "arm", "bin")
ON = (40, 200, 90)
OFF = (150, 150, 150)
FAILED = (230, 40, 40)


def _locked(method: Callable[..., Any]) -> Callable[..., Any]:
    """Run a drawing method under the layers' lock: the planner thread draws a new plan while
    a browser's callback draws a selection, and viser removes a node that another adds under
    the same name, so two drawings at once leave one holding a removed handle."""

    @functools.wraps(method)
    def run(self: Layers, *args: Any, **kwargs: Any) -> Any:
        with self._lock:
            return method(self, *args, **kwargs)

    return run


class Layers:
    """Draws and toggles the layers; ``api`` is a viser SceneApi. Thread-safe: every public
    drawing method holds one lock."""

    def __init__(self, api: Any, cell: CellConfig, on_pick: Callable[[int], None] | None = None):
        self.api = api
        self.cell = cell
        self.T = cell.T_base_camera
        self.on_pick = on_pick
        self.visible = dict.fromkeys(LAYERS, True)
        self.visible["dropped"] = False
        self.handles: dict[str, list[Any]] = {k: [] for k in LAYERS}
        self.arm_links: list[tuple[int, Any]] = []
        self.max_candidates = 20
        self._arm_model: Any = None
        self._lock = threading.RLock()
        # The plan the hidden "dropped" layer belongs to, drawn when the layer is shown.
        self._dropped_of: tuple[PlanResult, Gripper] | None = None

    # -- helpers --------------------------------------------------------------------------
    def to_base(self, p: np.ndarray) -> np.ndarray:
        return p @ self.T[:3, :3].T + self.T[:3, 3]

    def _clear(self, layer: str) -> None:
        for h in self.handles[layer]:
            try:
                h.remove()
            except Exception:
                pass
        self.handles[layer] = []

    def _add(self, layer: str, handle: Any) -> None:
        handle.visible = self.visible[layer]
        self.handles[layer].append(handle)

    def _add_points(
        self, layer: str, name: str, points: np.ndarray, colors: Any, size: float
    ) -> None:
        """A point cloud on ``layer``: (N, 3) metres, base frame; (N, 3) uint8 or one colour."""
        self._add(
            layer,
            self.api.add_point_cloud(name, points.astype(np.float32), colors, point_size=size),
        )

    @_locked
    def set_visible(self, layer: str, on: bool) -> None:
        self.visible[layer] = on
        if layer == "dropped" and on and not self.handles[layer] and self._dropped_of:
            self._draw_dropped(*self._dropped_of)
        for h in self.handles[layer]:
            h.visible = on
        if layer == "arm":
            for _, h in self.arm_links:
                h.visible = on

    # -- static: tote and camera ----------------------------------------------------------
    @_locked
    def draw_cell(self) -> None:
        self._clear("bin")
        for k, w in enumerate(self.cell.walls):
            self._add(
                "bin",
                self.api.add_box(
                    f"/bin/wall{k}",
                    color=(120, 110, 100),
                    dimensions=tuple(w.size),
                    position=tuple(w.center),
                    opacity=0.5,
                ),
            )
        self._add(
            "bin",
            self.api.add_camera_frustum(
                "/bin/camera",
                fov=np.radians(50),
                aspect=4 / 3,
                scale=0.08,
                color=(30, 30, 30),
                wxyz=wxyz(self.T[:3, :3]),
                position=self.T[:3, 3],
            ),
        )
        self._add("bin", self.api.add_frame("/bin/base", axes_length=0.15, axes_radius=0.004))

    # -- the plan -------------------------------------------------------------------------
    @_locked
    def draw_scene(self, scene: Scene, stride: int = 3) -> None:
        self._clear("points")
        d = scene.depth[::stride, ::stride]
        K = scene.K.copy()
        K[:2] /= stride
        p = point_map(d, K)
        valid = d > 0
        pts = self.to_base(p[valid])
        aff = scene.affordance[::stride, ::stride][valid]
        cols = affordance_colors(aff)
        # Where there is no affordance, show the camera colour (dimmed), or light grey.
        low = aff < 0.05
        if scene.color is not None:
            cols[low] = (scene.color[::stride, ::stride][valid][low] * 0.6).astype(np.uint8)
        else:
            cols[low] = (185, 185, 185)
        self._add_points("points", "/points", pts, cols, 0.003 * stride / 2)

    @_locked
    def draw_plan(
        self, result: PlanResult, gripper: Gripper, hits_orientation: int | None = None
    ) -> None:
        art = result.artifacts
        for layer in ("voxels", "kernel hits", "dropped", "candidates"):
            self._clear(layer)
        grid = art.grid
        if grid is not None and grid.n_occupied:
            size = grid.voxel_size
            box_v, box_f = unit_box()
            centers = self.to_base(grid.centers(grid.occupied))
            q = np.tile(wxyz(self.T[:3, :3]), (len(centers), 1))
            self._add(
                "voxels",
                self.api.add_batched_meshes_simple(
                    "/voxels",
                    box_v * size * 0.92,
                    box_f,
                    batched_wxyzs=q,
                    batched_positions=centers,
                    batched_colors=(90, 160, 255),
                    opacity=0.35,
                ),
            )
        cands = art.candidates
        if cands is not None and cands.count:
            sel = (
                np.ones(cands.count, bool)
                if hits_orientation is None
                else (cands.orientation == hits_orientation)
            )
            cells, counts = most_cups_per_cell(
                cands.cell[sel], np.bitwise_count(cands.mask[sel]).astype(np.int64)
            )
            pos = self.to_base(grid.centers(cells))
            if len(pos):
                cols = np.array(
                    [[250, 220, 60], [250, 140, 40], [230, 60, 60], [160, 40, 160]], np.uint8
                )[np.clip(counts - 2, 0, 3)]
                self._add_points("kernel hits", "/kernel_hits", pos, cols, grid.voxel_size * 0.5)
        self._dropped_of = (result, gripper)
        # Hidden by default and the largest layer (every hit the normal check dropped, and
        # its failing cups): drawn when shown, not on every plan.
        if self.visible["dropped"]:
            self._draw_dropped(result, gripper)
        self.draw_candidates(result, gripper)

    def _draw_dropped(self, result: PlanResult, gripper: Gripper) -> None:
        art = result.artifacts
        grid, cands, checked = art.grid, art.candidates, art.checked
        if grid is None or cands is None or checked is None or art.orientations is None:
            return
        bad = ~checked.passed
        if bad.any():
            tcp = grid.centers(cands.cell[bad])
            dropped = self.to_base(tcp)
            # The failing cups themselves, where the normal check looked.
            rot = art.orientations.rotations[cands.orientation[bad]]
            failed = cup_centers(rot, tcp, gripper.cup_positions)[checked.cup_failed[bad]]
            if len(failed):
                dropped = np.concatenate([dropped, self.to_base(failed)])
            self._add_points("dropped", "/dropped", dropped, FAILED, grid.voxel_size * 0.5)

    @_locked
    def draw_candidates(self, result: PlanResult, gripper: Gripper) -> None:
        self._clear("candidates")
        rk = result.ranked
        if rk is None or rk.count == 0:
            return
        n = min(self.max_candidates, rk.count)
        tcp = self.to_base(rk.positions[:n])
        cups = self.to_base(rk.cup_centers[:n].reshape(-1, 3)).reshape(n, -1, 3)
        axes = (self.T[:3, :3] @ rk.rotations[:n, :, 2].T).T
        segs, cols = [], []
        for k in range(n):
            for i in range(cups.shape[1]):
                segs.append([tcp[k], cups[k, i]])
                cols.append(ON if rk.active[k, i] else OFF)
        rims = circle_segments(
            cups.reshape(-1, 3), np.repeat(axes, cups.shape[1], 0), gripper.cup_radius, 12
        )
        rim_cols = np.repeat([ON if a else OFF for a in rk.active[:n].reshape(-1)], 12, axis=0)
        all_segs = np.concatenate([np.array(segs), rims]).astype(np.float32)
        all_cols = np.concatenate([np.array(cols), rim_cols]).astype(np.uint8)
        self._add(
            "candidates",
            self.api.add_line_segments(
                "/candidates/outlines",
                all_segs,
                np.repeat(all_cols[:, None], 2, axis=1),
                thickness=2.0,
                thickness_units="screen",
            ),
        )
        ico_v, ico_f = icosphere()
        handle = self.api.add_batched_meshes_simple(
            "/candidates/tcp",
            ico_v * 0.006,
            ico_f,
            batched_wxyzs=np.tile([1.0, 0, 0, 0], (n, 1)),
            batched_positions=tcp,
            batched_colors=(255, 255, 255),
        )
        if self.on_pick is not None:
            pick = self.on_pick

            @handle.on_click
            def _(event: Any) -> None:
                idx = getattr(event, "instance_index", None)
                if idx is not None:
                    pick(int(idx))

        self._add("candidates", handle)

    @_locked
    def draw_selected(self, result: PlanResult, gripper: Gripper, index: int) -> None:
        self._clear("selected")
        rk = result.ranked
        if rk is None or not (0 <= index < rk.count):
            return
        g = rk.grasp(index, gripper.valve_channels)
        tcp = self.to_base(g.position[None])[0]
        a = self.T[:3, :3] @ g.approach
        cups = self.to_base(g.cup_centers)
        self._add(
            "selected",
            self.api.add_line_segments(
                "/selected/approach",
                np.array([[tcp - 0.12 * a, tcp]], np.float32),
                np.array([[[255, 80, 200], [255, 80, 200]]], np.uint8),
                thickness=5.0,
                thickness_units="screen",
            ),
        )
        rims = circle_segments(cups, np.repeat(a[None], len(cups), 0), gripper.cup_radius, 24)
        rc = np.repeat([ON if on else OFF for on in g.active], 24, axis=0).astype(np.uint8)
        self._add(
            "selected",
            self.api.add_line_segments(
                "/selected/cups",
                rims.astype(np.float32),
                np.repeat(rc[:, None], 2, axis=1),
                thickness=4.0,
                thickness_units="screen",
            ),
        )
        seal = self._draw_contacts(result, gripper, index, g.active, cups, a)
        for i, c in enumerate(cups):
            state = "ON" if g.active[i] else "off"
            est = f" · seal {seal[i]:.2f}" if seal is not None and g.active[i] else ""
            self._add(
                "selected",
                self.api.add_label(
                    f"/selected/label{i}",
                    f"cup {i} · valve {g.valve_channels[i]} · {state}{est}",
                    position=tuple(c - 0.03 * a),
                ),
            )

    def _draw_contacts(
        self,
        result: PlanResult,
        gripper: Gripper,
        index: int,
        active: np.ndarray,
        cups: np.ndarray,
        approach: np.ndarray,
    ) -> np.ndarray | None:
        """Each active cup's contact disc, where its lip meets the surface (the cup centre plus
        its bellows travel), coloured by the contact stage's seal estimate; returns the (n,)
        estimates, or None when the stage did not run."""
        contact = getattr(result.artifacts, "contact", None)
        if contact is None or not (0 <= index < contact.count):
            return None
        seal = contact.seal[index]
        cols = seal_colors(seal)
        for i in np.flatnonzero(active):
            centre = cups[i] + approach * float(contact.lip_height[index, i])
            verts, faces = disc_mesh(centre, approach, gripper.cup_radius)
            self._add(
                "selected",
                self.api.add_mesh_simple(
                    f"/selected/contact{i}",
                    verts,
                    faces,
                    color=tuple(int(c) for c in cols[i]),
                    opacity=0.7,
                    side="double",
                ),
            )
        return np.asarray(seal)

    # -- the arm --------------------------------------------------------------------------
    @_locked
    def draw_arm(self, q: np.ndarray) -> None:
        """The UR5 collision meshes at joints ``q`` (Pinocchio forward kinematics)."""
        import pinocchio as pin

        if self._arm_model is None:
            model, geom = pin.buildModelsFromUrdf(
                str(self.cell.urdf),
                package_dirs=[str(p) for p in self.cell.package_dirs],
                geometry_types=pin.GeometryType.COLLISION,
            )[:2]
            self._arm_model = (model, model.createData(), geom, pin.GeometryData(geom))
            for k, go in enumerate(geom.geometryObjects):
                mesh: Any = geometry_mesh(go)
                if mesh is None:
                    continue
                mesh.visual.face_colors = (200, 205, 215, 255)
                h = self.api.add_mesh_trimesh(f"/arm/link{k}", mesh)
                h.visible = self.visible["arm"]
                self.arm_links.append((k, h))
        model, data, geom, gdata = self._arm_model
        pin.updateGeometryPlacements(model, data, geom, gdata, np.asarray(q, float))
        for k, h in self.arm_links:
            M = gdata.oMg[k]
            h.position = M.translation
            h.wxyz = wxyz(M.rotation)
