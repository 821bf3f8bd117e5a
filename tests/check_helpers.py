"""Comparing two normal checks (planner/stages/normal_check.py ``CheckedCandidates``)."""

from typing import Any

import numpy as np


def same_check(a: Any, b: Any) -> None:
    """Asserts that two checks kept the same candidates with the same contacts, and gave the
    same verdicts and counts."""
    for field in ("orientation", "cell", "mask"):
        assert np.array_equal(getattr(a.candidates, field), getattr(b.candidates, field))
    for field in ("contact", "passed", "cup_failed"):
        assert np.array_equal(getattr(a, field), getattr(b, field)), field
    counts = ("dropped_no_contact", "dropped_normal", "relaxed")
    assert [getattr(a, k) for k in counts] == [getattr(b, k) for k in counts]
