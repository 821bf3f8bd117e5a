"""The planner's speed work leaves the ranked lists on the real scene as they were (the
ranking stage's since before the speed work; the contact stage's since its deliberate change
of December 2026, see tests/ranked_golden.py).

The one documented difference: grasps whose scores agree to 1e-8 (true ties, e.g. two cup
pairs of a symmetric gripper on one flat face) may come in either order, since the faster
arithmetic rounds differently in the last bits. Within such a run the same grasps must appear.
"""

from __future__ import annotations

import json
from itertools import groupby
from typing import Any

import numpy as np
import pytest
from ranked_golden import CASES, GOLDEN, plan_case, ranked_summary


def runs(s: dict[str, Any]) -> list[tuple[tuple[Any, ...], list[tuple[Any, ...]]]]:
    """The list cut into runs of equal (n_obj, scores to 1e-8), each run's grasps sorted."""
    rows = [
        (
            (n, tuple(np.round(sc, 8))),
            (tuple(a), tuple(np.round(p, 6)), tuple(np.round(d, 6))),
        )
        for n, sc, a, p, d in zip(
            s["n_objects"], s["scores"], s["active"], s["positions"], s["approach"], strict=True
        )
    ]
    return [(k, sorted(g for _, g in grp)) for k, grp in groupby(rows, key=lambda r: r[0])]


@pytest.mark.parametrize("name", list(CASES))
def test_ranked_list_on_the_real_scene_is_unchanged(name: str) -> None:
    want = json.loads(GOLDEN.read_text())[name]
    got = ranked_summary(plan_case(name))
    assert got["kind"] == want["kind"]
    assert len(got["positions"]) == len(want["positions"]) > 0
    assert runs(got) == runs(want)
    # Beyond ties the order is the same, to the last rounding of the stored figures.
    np.testing.assert_allclose(got["scores"], want["scores"], rtol=0, atol=2e-9)
