"""Synthetic bins: a tote filled with objects of one set, settled by MuJoCo, seen by an
overhead pinhole camera (Open3D ray casting) with depth noise, and with ground truth.

World frame: z up, the tote floor at z = 0, its centre at the origin. The camera hangs
``camera_height`` above the floor looking straight down (image x = world x, image y = -world y).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from scipy import ndimage

from planner.errors import ConfigError
from planner.scene import Scene
from planner.scenes.primitives import intrinsics
from planner.scenes.raycast import cast
from planner.scenes.seal import truth_affordance

ObjectSet = Literal["boxes", "fruits", "daily"]
SETS: tuple[str, ...] = ("boxes", "fruits", "daily")


@dataclass(frozen=True)
class Tote:
    """Inner size (x, y) and wall height, metres."""

    size: tuple[float, float] = (0.40, 0.30)
    height: float = 0.15
    wall: float = 0.01


@dataclass
class Item:
    """One object: MuJoCo geom type and size, mass (kg), a mesh for ray casting, its pose."""

    kind: str
    geom: str
    size: tuple[float, ...]
    mass: float
    vertices: np.ndarray | None = None
    pose: np.ndarray = field(default_factory=lambda: np.eye(4))


def sample_items(obj_set: str, n: int, rng: np.random.Generator) -> list[Item]:
    """Objects of a set, sizes in metres, masses from plausible densities."""
    if obj_set not in SETS:
        raise ConfigError(f"object set {obj_set!r}: unknown, expected one of {list(SETS)}")
    items = []
    for _ in range(n):
        kind = (
            obj_set
            if obj_set != "daily"
            else str(
                rng.choice(
                    ["box", "cylinder", "bottle", "flat", "irregular"],
                    p=[0.3, 0.2, 0.15, 0.2, 0.15],
                )
            )
        )
        if kind in ("boxes", "box"):
            # Retail cartons: 6-20 cm sides, 3-10 cm thick, 150-350 kg/m^3 with contents.
            dims = np.sort(rng.uniform([0.06, 0.08, 0.03], [0.12, 0.20, 0.10]))[::-1]
            half = tuple(float(d) / 2 for d in dims)
            items.append(Item("box", "box", half, float(np.prod(dims) * rng.uniform(150, 350))))
        elif kind == "fruits":
            d = rng.uniform(0.06, 0.10)
            if rng.random() < 0.5:
                items.append(Item("sphere", "sphere", (d / 2,), float(900 * math.pi / 6 * d**3)))
            else:
                a = (d / 2, d / 2 * rng.uniform(0.75, 0.95), d / 2 * rng.uniform(0.7, 0.9))
                mass = float(900 * 4 / 3 * math.pi * np.prod(a))
                items.append(Item("ellipsoid", "ellipsoid", a, mass))
        elif kind == "cylinder":
            r, h = rng.uniform(0.025, 0.045), rng.uniform(0.08, 0.14)
            items.append(Item("cylinder", "cylinder", (r, h / 2), 500 * math.pi * r * r * h))
        elif kind == "bottle":
            r, h = rng.uniform(0.028, 0.038), rng.uniform(0.12, 0.18)
            items.append(Item("bottle", "capsule", (r, h / 2 - r), 400 * math.pi * r * r * h))
        elif kind == "flat":
            flat = (rng.uniform(0.12, 0.22), rng.uniform(0.10, 0.16), rng.uniform(0.008, 0.02))
            half = tuple(float(d) / 2 for d in flat)
            items.append(Item("flat", "box", half, float(np.prod(flat) * 300)))
        else:
            pts = rng.normal(size=(14, 3)) * rng.uniform(0.02, 0.035, size=3)
            from scipy.spatial import ConvexHull

            hull = ConvexHull(pts)
            v = pts[hull.vertices]
            items.append(Item("irregular", "mesh", (), float(hull.volume * 400), vertices=v))
    return items


def _mjcf(items: list[Item], tote: Tote) -> str:
    sx, sy = tote.size[0] / 2, tote.size[1] / 2
    h, t = tote.height, tote.wall
    assets, bodies = [], []
    for k, it in enumerate(items):
        if it.geom == "mesh":
            assert it.vertices is not None
            vs = " ".join(f"{x:.5f}" for x in it.vertices.reshape(-1))
            assets.append(f'<mesh name="m{k}" vertex="{vs}"/>')
            geom = f'type="mesh" mesh="m{k}"'
        else:
            geom = f'type="{it.geom}" size="{" ".join(f"{s:.5f}" for s in it.size)}"'
        # Rolling friction (condim 6) so that fruit comes to rest instead of rolling forever.
        bodies.append(
            f'<body name="o{k}" pos="0 0 {0.1 + 0.06 * k:.3f}">'
            f'<joint type="free" damping="0.002"/>'
            f'<geom {geom} mass="{it.mass:.5f}" condim="6" friction="0.8 0.01 0.003" '
            f'solref="0.004 1"/></body>'
        )
    walls = (
        f'<geom type="box" size="{sx + t} {sy + t} {t / 2}" pos="0 0 {-t / 2}"/>'
        f'<geom type="box" size="{t / 2} {sy + t} {h / 2}" pos="{sx + t / 2} 0 {h / 2}"/>'
        f'<geom type="box" size="{t / 2} {sy + t} {h / 2}" pos="{-sx - t / 2} 0 {h / 2}"/>'
        f'<geom type="box" size="{sx + t} {t / 2} {h / 2}" pos="0 {sy + t / 2} {h / 2}"/>'
        f'<geom type="box" size="{sx + t} {t / 2} {h / 2}" pos="0 {-sy - t / 2} {h / 2}"/>'
    )
    return (
        f'<mujoco><option timestep="0.002" gravity="0 0 -9.81"/>'
        f"<asset>{''.join(assets)}</asset>"
        f"<worldbody>{walls}{''.join(bodies)}</worldbody></mujoco>"
    )


class BinSim:
    """A tote in MuJoCo: drop objects in, let them settle, take some out, resettle."""

    def __init__(self, items: list[Item], tote: Tote, rng: np.random.Generator) -> None:
        import mujoco

        self.mj = mujoco
        self.items = items
        self.tote = tote
        self.model = mujoco.MjModel.from_xml_string(_mjcf(items, tote))
        self.data = mujoco.MjData(self.model)
        self.present = np.ones(len(items), dtype=bool)
        self._contype = self.model.geom_contype.copy()
        self._conaffinity = self.model.geom_conaffinity.copy()
        for k in range(len(items)):
            self._park(k)
        # Pour the objects in one by one, each dropped just above the pile so far: no object
        # starts inside another and none falls from high enough to bounce out.
        for k in range(len(items)):
            rb = float(self.model.geom_rbound[self.model.body_geomadr[k + 1]])
            mx = max(tote.size[0] / 2 - min(rb, 0.06), 0.01)
            my = max(tote.size[1] / 2 - min(rb, 0.06), 0.01)
            top = 0.0
            for j in range(k):
                rj = float(self.model.geom_rbound[self.model.body_geomadr[j + 1]])
                top = max(top, float(self.data.xpos[j + 1][2]) + rj)
            q = rng.normal(size=4)
            self._place(
                k,
                [
                    rng.uniform(-mx, mx),
                    rng.uniform(-my, my),
                    top + rb + 0.005,
                    *(q / np.linalg.norm(q)),
                ],
            )
            for _ in range(250):
                self.mj.mj_step(self.model, self.data)
        self.settle()
        # An object that bounced over a wall is not in the bin: take it away.
        for k in range(len(items)):
            x, y, z = self.data.xpos[k + 1]
            if abs(x) > tote.size[0] / 2 or abs(y) > tote.size[1] / 2 or z < 0:
                self._park(k)
                self.present[k] = False

    def settle(self, max_s: float = 5.0) -> float:
        """Step until everything rests (or ``max_s`` simulated seconds); returns seconds."""
        steps = int(max_s / self.model.opt.timestep)
        for i in range(steps):
            self.mj.mj_step(self.model, self.data)
            if i > 200 and i % 50 == 0 and np.abs(self.data.qvel).max() < 0.02:
                return i * self.model.opt.timestep
        return max_s

    def _adr(self, k: int) -> tuple[int, int]:
        jnt = self.model.body_jntadr[k + 1]
        return int(self.model.jnt_qposadr[jnt]), int(self.model.jnt_dofadr[jnt])

    def _park(self, k: int) -> None:
        """Out of the bin, weightless and touching nothing."""
        adr, vadr = self._adr(k)
        self.data.qpos[adr : adr + 7] = [10.0 + 0.5 * k, 10.0, 0.5, 1, 0, 0, 0]
        self.data.qvel[vadr : vadr + 6] = 0
        self.model.body_gravcomp[k + 1] = 1.0
        geoms = self.model.geom_bodyid == k + 1
        self.model.geom_contype[geoms] = 0
        self.model.geom_conaffinity[geoms] = 0
        self.mj.mj_forward(self.model, self.data)

    def _place(self, k: int, qpos: list[float]) -> None:
        adr, vadr = self._adr(k)
        self.data.qpos[adr : adr + 7] = qpos
        self.data.qvel[vadr : vadr + 6] = 0
        self.model.body_gravcomp[k + 1] = 0.0
        geoms = self.model.geom_bodyid == k + 1
        self.model.geom_contype[geoms] = self._contype[geoms]
        self.model.geom_conaffinity[geoms] = self._conaffinity[geoms]
        self.mj.mj_forward(self.model, self.data)

    def remove(self, indices: list[int]) -> None:
        """Lift objects out (parked far away) and let the rest resettle."""
        for k in indices:
            self._park(k)
            self.present[k] = False
        self.settle(2.0)

    def poses(self) -> np.ndarray:
        """(M, 4, 4) world poses of all objects (removed ones far away)."""
        out = np.tile(np.eye(4), (len(self.items), 1, 1))
        for k in range(len(self.items)):
            out[k, :3, :3] = self.data.xmat[k + 1].reshape(3, 3)
            out[k, :3, 3] = self.data.xpos[k + 1]
        return out


def _item_mesh(it: Item) -> Any:
    import open3d as o3d

    if it.geom == "box":
        m = o3d.geometry.TriangleMesh.create_box(*(2 * np.asarray(it.size)))
        m.translate(-np.asarray(it.size))
    elif it.geom in ("sphere", "ellipsoid"):
        m = o3d.geometry.TriangleMesh.create_sphere(1.0, resolution=30)
        scale = np.array(it.size * 3 if it.geom == "sphere" else it.size)[:3]
        m.vertices = o3d.utility.Vector3dVector(np.asarray(m.vertices) * scale)
    elif it.geom == "cylinder":
        m = o3d.geometry.TriangleMesh.create_cylinder(it.size[0], 2 * it.size[1], resolution=40)
    elif it.geom == "capsule":
        r, hl = it.size
        m = o3d.geometry.TriangleMesh.create_cylinder(r, 2 * hl, resolution=40)
        for z in (-hl, hl):
            s = o3d.geometry.TriangleMesh.create_sphere(r, resolution=20)
            s.translate((0, 0, z))
            m += s
    else:
        assert it.vertices is not None
        pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(it.vertices))
        m, _ = pc.compute_convex_hull()
    return m


def camera_pose(camera_height: float) -> np.ndarray:
    """T_world_camera: the camera above the tote centre, optical axis down."""
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])
    T[2, 3] = camera_height
    return T


def render_bin(
    items: list[Item],
    poses: np.ndarray,
    present: np.ndarray,
    tote: Tote,
    rng: np.random.Generator,
    width: int = 640,
    height: int = 480,
    camera_height: float = 0.55,
    noise: bool = True,
    cup_radius: float = 0.01,
    name: str = "bin",
) -> Scene:
    """Ray-cast the tote and the present objects; ground truth in ``scene.truth``."""
    import open3d as o3d

    K = intrinsics(width, height)
    T_wc = camera_pose(camera_height)
    T_cw = np.linalg.inv(T_wc)
    sx, sy = tote.size[0] / 2, tote.size[1] / 2
    h, t = tote.height, tote.wall
    meshes = []
    for size, pos in [
        ((2 * sx + 2 * t + 1.0, 2 * sy + 2 * t + 1.0, t), (0, 0, -t / 2)),
        ((t, 2 * sy + 2 * t, h), (sx + t / 2, 0, h / 2)),
        ((t, 2 * sy + 2 * t, h), (-sx - t / 2, 0, h / 2)),
        ((2 * sx + 2 * t, t, h), (0, sy + t / 2, h / 2)),
        ((2 * sx + 2 * t, t, h), (0, -sy - t / 2, h / 2)),
    ]:
        m = o3d.geometry.TriangleMesh.create_box(*size)
        m.translate(np.asarray(pos) - np.asarray(size) / 2)
        m.transform(T_cw)
        meshes.append((m, 0))
    for k, it in enumerate(items):
        if present[k]:
            m = _item_mesh(it)
            m.transform(T_cw @ poses[k])
            meshes.append((m, k + 1))
    depth, obj, normals = cast(meshes, K, width, height)
    finite = obj >= 0
    aff = truth_affordance(depth, K, normals, obj, cup_radius)
    measured = depth.copy()
    if noise:
        # Structured-light style noise: sigma grows with the square of the distance.
        sigma = 0.0006 + 0.0012 * (depth / 0.7) ** 2
        measured = depth + rng.normal(size=depth.shape) * sigma
        gy, gx = np.gradient(depth)
        edge = np.hypot(gx, gy) > 0.006
        edge = ndimage.binary_dilation(edge, iterations=1)
        drop = (edge & (rng.random(depth.shape) < 0.7)) | (rng.random(depth.shape) < 0.002)
        measured[drop | ~finite] = 0.0
    measured = np.clip(measured, 0.0, None)
    truth = {
        "object_id": obj,
        "normals": normals.astype(np.float32),
        "depth": depth.astype(np.float32),
        "poses": poses,
        "masses": np.array([it.mass for it in items]),
        "present": present.copy(),
        "kinds": np.array([it.kind for it in items]),
        # The seal model's answer, kept apart from the map the planner is given.
        "affordance": aff,
    }
    return Scene.from_arrays(
        measured.astype(np.float32), K, aff, T_world_camera=T_wc, name=name, truth=truth
    )


def generate_bin(
    obj_set: str,
    seed: int,
    n_objects: int | None = None,
    width: int = 640,
    height: int = 480,
    tote: Tote | None = None,
    camera_height: float = 0.55,
) -> tuple[Scene, BinSim]:
    """One settled bin of ``obj_set``, reproducible from ``seed``, seen from
    ``camera_height`` metres above the tote floor."""
    rng = np.random.default_rng(seed)
    tote = tote or Tote()
    n = n_objects if n_objects is not None else int(rng.integers(8, 14))
    items = sample_items(obj_set, n, rng)
    sim = BinSim(items, tote, rng)
    scene = render_bin(
        items,
        sim.poses(),
        sim.present,
        tote,
        rng,
        width,
        height,
        camera_height=camera_height,
        name=f"{obj_set}-{seed:04d}",
    )
    return scene, sim
