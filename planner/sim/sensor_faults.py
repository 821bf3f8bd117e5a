"""Faults of real depth sensors and of careless callers, put into a depth image: the inputs
the planner's fuzzing feeds it (tests/test_fuzz_planner.py and bench/fuzz_planner.py)."""

from __future__ import annotations

import numpy as np

DEPTH_FAULTS: tuple[str, ...] = (
    "none",
    "spikes",
    "nan",
    "inf",
    "zeros",
    "negative",
    "huge",
    "mm",
    "flat",
)


def with_fault(depth: np.ndarray, fault: str, rng: np.random.Generator, count: int) -> np.ndarray:
    """A copy of ``depth`` ((H, W) metres) with ``fault`` at ``count`` random pixels.

    spikes: far (20-100 m) and near (0.1-50 mm) outliers, as multipath and flying pixels give;
    nan, inf; zeros: no reading; negative; huge: 1e30; mm: the whole image in millimetres;
    flat: one depth everywhere; none: unchanged.
    """
    if fault not in DEPTH_FAULTS:
        raise ValueError(f"depth fault {fault!r}: expected one of {DEPTH_FAULTS}")
    d = np.array(depth, dtype=np.float64)
    idx = rng.integers(0, d.size, count)
    flat = d.reshape(-1)
    if fault == "spikes":
        flat[idx] = rng.choice([rng.uniform(20, 100), rng.uniform(1e-4, 0.05)], count)
    elif fault == "nan":
        flat[idx] = np.nan
    elif fault == "inf":
        flat[idx] = np.inf
    elif fault == "zeros":
        flat[idx] = 0.0
    elif fault == "negative":
        flat[idx] = -rng.uniform(0, 1, count)
    elif fault == "huge":
        flat[idx] = 1e30
    elif fault == "mm":
        d *= 1000
    elif fault == "flat":
        d[:] = d.flat[0]
    return d
