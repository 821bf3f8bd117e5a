"""The dense (paper) and sparse engines give identical candidate sets, and both match a
brute-force count written independently of either."""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from planner import Gripper, PlannerConfig, ResourceLimitError, Scene, plan
from planner.stages.engines import Candidates, dense_candidates, sparse_candidates
from planner.stages.kernels import half_size, kernel_offsets
from planner.stages.orientations import rotation
from planner.stages.voxel_grid import VoxelGrid


def grid_from(occupied: np.ndarray, shape: tuple[int, int, int], voxel: float) -> VoxelGrid:
    occ = np.unique(occupied, axis=0) if occupied.size else np.zeros((0, 3), np.int64)
    return VoxelGrid(
        np.zeros(3),
        voxel,
        shape,
        occ.astype(np.int64),
        np.ones(len(occ), np.int64),
        np.zeros(0, np.int64),
    )


def brute_force(grid: VoxelGrid, offsets: np.ndarray, h: int, min_cups: int) -> set[tuple]:
    """Every TCP cell of the h-padded grid, every orientation: which cups land on occupied cells."""
    occ = {tuple(c) for c in grid.occupied.tolist()}
    out = set()
    sx, sy, sz = grid.shape
    for k in range(offsets.shape[0]):
        for x in range(-h, sx + h):
            for y in range(-h, sy + h):
                for z in range(-h, sz + h):
                    mask = 0
                    for i, (dx, dy, dz) in enumerate(offsets[k].tolist()):
                        if (x + dx, y + dy, z + dz) in occ:
                            mask |= 1 << i
                    if bin(mask).count("1") >= min_cups:
                        out.add((k, x, y, z, mask))
    return out


def as_set(c: Candidates) -> set[tuple]:
    return {
        (int(k), *map(int, cell), int(m))
        for k, cell, m in zip(c.orientation, c.cell, c.mask, strict=True)
    }


def same(a: Candidates, b: Candidates) -> bool:
    return (
        np.array_equal(a.orientation, b.orientation)
        and np.array_equal(a.cell, b.cell)
        and np.array_equal(a.mask, b.mask)
    )


GRIPPERS = {"two_cup": 0.005, "four_cup": 0.005, "array_4x4": 0.02}


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    name=st.sampled_from(sorted(GRIPPERS)),
    shape=st.tuples(st.integers(1, 9), st.integers(1, 9), st.integers(1, 5)),
    density=st.floats(0.05, 0.6),
    n_orient=st.integers(1, 6),
    min_cups=st.integers(2, 4),
    seed=st.integers(0, 2**31 - 1),
)
def test_engines_agree_on_random_grids(name, shape, density, n_orient, min_cups, seed) -> None:  # type: ignore[no-untyped-def]
    gripper = Gripper.load(name)
    voxel = GRIPPERS[name]
    rng = np.random.default_rng(seed)
    occupied = np.argwhere(rng.random(shape) < density)
    grid = grid_from(occupied, shape, voxel)
    rots = rotation(
        rng.uniform(0, 2 * np.pi, n_orient),
        rng.uniform(0, np.pi / 3, n_orient),
        rng.uniform(0, 2 * np.pi, n_orient),
    )
    h = half_size(gripper, voxel)
    off = kernel_offsets(rots, gripper.cup_positions, voxel)
    m = min(min_cups, gripper.n_cups)
    s = sparse_candidates(grid, off, h, m)
    d = dense_candidates(grid, off, h, m, chunk=4)
    assert same(s, d)
    if gripper.n_cups <= 4 and np.prod(shape) <= 120:
        assert as_set(s) == brute_force(grid, off, h, m)
    # The paper's "same"-size output is the subset of TCP cells inside the grid.
    s_same = sparse_candidates(grid, off, h, m, same_domain=True)
    inside = np.all((s.cell >= 0) & (s.cell < np.array(shape)), axis=1)
    assert as_set(s_same) == as_set(s.take(inside))
    assert same(s_same, dense_candidates(grid, off, h, m, same_domain=True))


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    name=st.sampled_from(["two_cup", "four_cup"]),
    min_cups=st.integers(2, 4),
    seed=st.integers(0, 2**31 - 1),
)
def test_orientations_with_one_layout_share_its_search(name, min_cups, seed) -> None:  # type: ignore[no-untyped-def]
    """The sparse engine searches each layout of cups relative to cup 0 once and shifts its
    hits per orientation: orientations that repeat a layout at other cup-0 offsets (as yaw
    steps do once rounded to cells) still get exactly their own hits, in order."""
    gripper = Gripper.load(name)
    rng = np.random.default_rng(seed)
    shape = (8, 8, 4)
    grid = grid_from(np.argwhere(rng.random(shape) < 0.35), shape, 0.005)
    h = half_size(gripper, 0.005)
    base = kernel_offsets(
        rotation(rng.uniform(0, 6.3, 3), rng.uniform(0, 1.0, 3), rng.uniform(0, 6.3, 3)),
        gripper.cup_positions,
        0.005,
    )
    # Each layout again with cup 0 moved by up to a cell, every offset kept within h.
    shifts = rng.integers(-1, 2, size=(6, 1, 3))
    again = np.clip(base[rng.integers(0, 3, 6)] + shifts, -h, h)
    off = np.concatenate([base, again, base[:1]])[rng.permutation(10)]
    m = min(min_cups, gripper.n_cups)
    s = sparse_candidates(grid, off, h, m)
    assert same(s, dense_candidates(grid, off, h, m, chunk=4))
    assert as_set(s) == brute_force(grid, off, h, m)


def test_padded_domain_finds_tcp_outside_the_points(four_cup: Gripper) -> None:
    """Two cups of a square gripper on two objects in a row put the TCP beside the row, outside
    the grid of the affordable points: the padded domain finds it, the paper's output does not."""
    grid = grid_from(np.array([[0, 0, 0], [10, 0, 0]]), (11, 1, 1), 0.005)
    off = kernel_offsets(np.eye(3)[None], four_cup.cup_positions, 0.005)
    h = half_size(four_cup, 0.005)
    padded = sparse_candidates(grid, off, h, 2)
    assert sorted(padded.cell.tolist()) == [[5, -5, 0], [5, 5, 0]]
    assert sparse_candidates(grid, off, h, 2, same_domain=True).count == 0
    assert dense_candidates(grid, off, h, 2, same_domain=True).count == 0
    assert same(padded, dense_candidates(grid, off, h, 2))


@pytest.mark.parametrize(
    ("name", "voxel"), [("two_cup", 0.005), ("four_cup", 0.008), ("array_4x4", 0.015)]
)
def test_engines_agree_on_the_real_scene(real_scene: Scene, name: str, voxel: float) -> None:
    g = Gripper.load(name)
    cfg = PlannerConfig(voxel_size=voxel)
    s = plan(real_scene, g, cfg)
    d = plan(real_scene, g, cfg.with_(engine="dense"))
    cs, cd = s.artifacts.candidates, d.artifacts.candidates
    assert cs.count > 1000
    assert same(cs, cd)
    assert s.best is not None and d.best is not None
    assert np.allclose(s.best.position, d.best.position)


def test_memory_budget_is_enforced_up_front(two_cup: Gripper) -> None:
    grid = grid_from(np.array([[0, 0, 0], [399, 399, 399]]), (400, 400, 400), 0.005)
    off = kernel_offsets(np.eye(3)[None], two_cup.cup_positions, 0.005)
    with pytest.raises(ResourceLimitError, match="MiB"):
        dense_candidates(grid, off, 5, 2, max_bytes=2**28)
    # The sparse engine keeps two far cells cheap (looked up in the sorted keys); its budget
    # binds on the work that grows with occupied cells times orientations.
    assert sparse_candidates(grid, off, 5, 2, max_bytes=2**24).count == 0
    many = grid_from(np.argwhere(np.ones((40, 40, 40))), (40, 40, 40), 0.005)
    rots = rotation(np.zeros(64), np.zeros(64), np.linspace(0, np.pi, 64))
    with pytest.raises(ResourceLimitError, match="MiB"):
        sparse_candidates(
            many, kernel_offsets(rots, two_cup.cup_positions, 0.005), 5, 2, max_bytes=2**24
        )


def test_far_apart_cells_cost_nothing_and_agree(two_cup: Gripper) -> None:
    """Two pairs of cells a million cells apart: the padded box would be 10^18 cells, so the
    sparse engine must look occupancy up in the sorted keys (the dense engine refuses), and
    still find exactly the pairs' candidates."""
    far = 10**6
    cells = np.array([[0, 0, 0], [10, 0, 0], [far, far, far], [far + 10, far, far]])
    grid = grid_from(cells, (far + 11, far + 1, far + 1), 0.005)
    off = kernel_offsets(np.eye(3)[None], two_cup.cup_positions, 0.005)
    got = sparse_candidates(grid, off, 5, 2)
    assert sorted(got.cell.tolist()) == [[5, 0, 0], [far + 5, far, far]]
    assert got.mask.tolist() == [3, 3]
    with pytest.raises(ResourceLimitError, match="dense engine"):
        dense_candidates(grid, off, 5, 2)


def test_work_that_would_run_for_minutes_is_refused(two_cup: Gripper) -> None:
    cells = np.argwhere(np.ones((10, 10, 10)))
    grid = grid_from(cells, (10, 10, 10), 0.005)
    off = np.tile(kernel_offsets(np.eye(3)[None], two_cup.cup_positions, 0.005), (200_001, 1, 1))
    with pytest.raises(ResourceLimitError, match="lookups"):
        sparse_candidates(grid, off, 5, 2)
    small = grid_from(np.array([[0, 0, 0], [1, 1, 1]]), (2, 2, 2), 0.005)
    wide = np.tile(np.array([[[50, 0, 0], [-50, 0, 0]]]), (10, 1, 1))
    with pytest.raises(ResourceLimitError, match="multiply-adds"):
        dense_candidates(small, wide, 50, 2)


@pytest.mark.parametrize("name", ["two_cup", "four_cup", "array_4x4"])
def test_the_dense_table_and_the_sorted_keys_find_the_same_hits(
    monkeypatch: pytest.MonkeyPatch, real_scene: Scene, name: str
) -> None:
    """The engine looks cells up in a dense occupancy table (for 16 cups every cup at once,
    branch-free) or, for a grid too large for one, by binary search in the occupied cells'
    keys (cup by cup, stopping early): the same hits in the same order, on the real scene."""
    import planner.stages.engines as engines
    from planner.stages.orientations import sample_orientations
    from planner.stages.points import affordable_points
    from planner.stages.voxel_grid import voxelize

    cfg = PlannerConfig()
    g = Gripper.load(name)
    pts = affordable_points(real_scene, cfg)
    grid = voxelize(pts.points, cfg.voxel_size, cfg.min_points_per_voxel)
    orients = sample_orientations(pts.normals, g.cup_positions, cfg)
    offsets = kernel_offsets(orients.rotations, g.cup_positions, cfg.voxel_size)
    h = half_size(g, cfg.voxel_size)
    with_table = sparse_candidates(grid, offsets, h, cfg.min_cups)
    monkeypatch.setattr(engines, "_table_limit", lambda work, max_bytes: -1)
    with_keys = sparse_candidates(grid, offsets, h, cfg.min_cups)
    assert with_table.count > 1000 and same(with_table, with_keys)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    n_cups=st.integers(1, 20),
    min_cups=st.integers(1, 6),
    n_orient=st.integers(1, 5),
    density=st.floats(0.05, 0.7),
    seed=st.integers(0, 2**31 - 1),
)
def test_the_scatter_search_finds_the_look_ups_hits(
    n_cups, min_cups, n_orient, density, seed
) -> None:  # type: ignore[no-untyped-def]
    """planner/stages/scatter_loops.py against planner/stages/engines_loops.py's look-ups on random
    cells and cup layouts (cups that share a cell included): the same hits, masks and order."""
    from planner.stages.engines_loops import anchored_hits
    from planner.stages.scatter_loops import scatter_hits

    rng = np.random.default_rng(seed)
    h = 3
    shape = np.array([7, 6, 5])
    pshape = shape + 4 * h
    strides = np.array([pshape[1] * pshape[2], pshape[2], 1], dtype=np.int64)
    cells = np.argwhere(rng.random(tuple(shape)) < density).astype(np.int64)
    offsets = rng.integers(-h, h + 1, size=(n_orient, n_cups, 3)).astype(np.int64)
    if n_cups > 1:
        offsets[:, -1] = offsets[:, 0]  # two cups on one cell
    lin_o = (cells + 2 * h) @ strides
    off_lin = np.ascontiguousarray(offsets @ strides)
    table = np.zeros(int(np.prod(pshape)), dtype=bool)
    table[lin_o] = True
    m = min(min_cups, n_cups)
    want = anchored_hits(lin_o, cells, off_lin, offsets, table, np.sort(lin_o), m, 10**9)
    got = scatter_hits(lin_o, cells, off_lin, offsets, m, 10**9)
    assert not want[3] and not got[3]
    for a, b in zip(want[:3], got[:3], strict=True):
        assert np.array_equal(a, b)
    if want[0].size > 3:  # an output cut short says so
        assert scatter_hits(lin_o, cells, off_lin, offsets, m, 3)[3]


def test_more_candidates_than_the_later_stages_can_take_are_refused(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Issue #33: a fuzz case ran past its 30 s watchdog. Its kind: a gripper whose candidates
    (here 14e6 for two cups 20 mm apart on a 2.5 deg lattice over a small scene) fit the 2 GiB
    memory budget but took the normal check and the ranking 17 s. The engine now stops at
    MAX_CANDIDATES and says which limit bound and what to change."""
    import time

    from planner.stages import engines

    rng = np.random.default_rng(1)
    depth = np.full((80, 100), 0.7)
    depth[20:60, 10:50] -= 0.05
    depth += rng.normal(0, 0.0005, depth.shape)
    K = np.array([[700.0, 0, 50], [0, 700.0, 40], [0, 0, 1]])
    aff = np.clip(1.0 - rng.uniform(0, 0.3, depth.shape), 0, 1)
    gripper = Gripper("pair", np.array([[-0.01, 0, 0], [0.01, 0, 0]]), 0.003, (), 0.008)
    scene = Scene.from_arrays(depth, K, aff, cup_radius=gripper.cup_radius)
    config = PlannerConfig(voxel_size=0.004, angle_step_deg=2.5)
    t0 = time.perf_counter()
    with pytest.raises(ResourceLimitError, match=r"more than 10000000 candidates .* angle_step"):
        plan(scene, gripper, config)
    assert time.perf_counter() - t0 < 10.0
    coarse = config.with_(angle_step_deg=30.0)
    assert plan(scene, gripper, coarse).kind == "multi"
    # The dense engine keeps the same limit (lowered here, since its conv3d is slow).
    monkeypatch.setattr(engines, "MAX_CANDIDATES", 1000)
    with pytest.raises(ResourceLimitError, match="dense engine: more than 1000 candidates"):
        plan(scene, gripper, coarse.with_(engine="dense"))
