import numpy as np
import pytest

from planner import Gripper, GripperError, PlannerConfig
from planner.stages.engines import decode_decimal
from planner.stages.kernels import check_encodable, decimal_kernels, half_size, kernel_offsets


def test_half_size_and_offsets(two_cup: Gripper) -> None:
    assert half_size(two_cup, 0.005) == 5  # 25 mm / 5 mm: an 11^3 kernel as in the spec
    off = kernel_offsets(np.eye(3)[None], two_cup.cup_positions, 0.005)
    assert off.tolist() == [[[5, 0, 0], [-5, 0, 0]]]


def test_decimal_kernel_codes(two_cup: Gripper) -> None:
    off = kernel_offsets(np.eye(3)[None], two_cup.cup_positions, 0.005)
    k = decimal_kernels(off, 5, slice(0, 2))
    assert k.shape == (1, 1, 11, 11, 11)
    assert k[0, 0, 10, 5, 5] == pytest.approx(0.1)
    assert k[0, 0, 0, 5, 5] == pytest.approx(0.01)
    assert np.count_nonzero(k) == 2


def test_decode_follows_the_paper() -> None:
    # The paper's example for two cups: 0.00, 0.10, 0.01, 0.11.
    vals = np.array([0.0, 0.1, 0.01, 0.11], dtype=np.float32)
    assert decode_decimal(vals, 2).tolist() == [[0, 0], [1, 0], [0, 1], [1, 1]]
    six = np.float32(0.1 + 0.001 + 0.00001)
    assert decode_decimal(np.array([six]), 6).tolist() == [[1, 0, 1, 0, 1, 0]]


def test_colliding_cups_are_refused() -> None:
    g = Gripper("tight", np.array([[0.011, 0, 0], [-0.011, 0, 0]]), 0.01)
    check_encodable(g, PlannerConfig(voxel_size=0.005))
    with pytest.raises(GripperError, match="same kernel cell"):
        check_encodable(g, PlannerConfig(voxel_size=0.02))


def test_fewer_cups_than_min_cups(two_cup: Gripper) -> None:
    with pytest.raises(GripperError, match="min_cups"):
        check_encodable(two_cup, PlannerConfig(min_cups=3))
