"""Validation of a capture's arrays: depth, intrinsics, affordance, colour and poses, each returned
in its working dtype or refused with :class:`~planner.errors.SceneError` saying what was found and
what was
expected; and the limits they are held to."""

from __future__ import annotations

import numpy as np

from planner.errors import SceneError

MAX_PIXELS = 4096 * 4096
"""Largest depth image accepted (a 4096 x 4096 sensor; 4000 x 3000 fits)."""

MAX_DEPTH_M = 100.0
"""Depths beyond this are taken for a unit mistake (millimetres or deci-millimetres)."""

FOCAL_RANGE_PX = (1.0, 1e6)
"""Accepted focal lengths, pixels; with |cx|, |cy|, |skew| <= 1e6 px this keeps every
back-projected point within a few thousand kilometres, so grids and poses stay finite."""

MAX_TRANSLATION_M = 1e6
"""Largest translation of T_world_camera, metres."""


def _as_real_array(value: object, name: str, dtype: type) -> np.ndarray:
    """``value`` as a real-valued array of ``dtype`` or :class:`SceneError` (never a numpy
    TypeError/ValueError for strings, objects or ragged lists)."""
    try:
        a = np.asarray(value)
    except (TypeError, ValueError) as exc:
        raise SceneError(
            f"{name}: found {type(value).__name__} ({exc}), expected an array"
        ) from exc
    if a.dtype != np.bool_ and (
        not np.issubdtype(a.dtype, np.number) or np.issubdtype(a.dtype, np.complexfloating)
    ):
        raise SceneError(f"{name}: found dtype {a.dtype}, expected real numbers")
    with np.errstate(over="ignore", invalid="ignore"):
        return a.astype(dtype, copy=False)


def validate_depth(depth: np.ndarray) -> np.ndarray:
    """Return depth as (H, W) float32 metres or raise :class:`SceneError`."""
    d = (
        np.asarray(depth)
        if isinstance(depth, np.ndarray)
        else _as_real_array(depth, "depth", np.float64)
    )
    if d.ndim != 2 or d.shape[0] == 0 or d.shape[1] == 0:
        raise SceneError(f"depth: found shape {d.shape}, expected (H, W) with H, W >= 1")
    if d.size > MAX_PIXELS:
        raise SceneError(f"depth: found {d.size} pixels, expected at most {MAX_PIXELS}")
    if not np.issubdtype(d.dtype, np.number) or np.issubdtype(d.dtype, np.complexfloating):
        raise SceneError(f"depth: found dtype {d.dtype}, expected real numbers in metres")
    with np.errstate(over="ignore", invalid="ignore"):
        # Values beyond float32 become inf and are refused as such below.
        d = d.astype(np.float32, copy=False)
    bad = ~np.isfinite(d)
    if bad.any():
        r, c = np.argwhere(bad)[0]
        raise SceneError(
            f"depth: found {int(bad.sum())} NaN/inf pixel(s) (first at row {r}, col {c}), "
            "expected finite metres with 0 for 'no reading'"
        )
    if (d < 0).any():
        raise SceneError(
            f"depth: found {int((d < 0).sum())} negative pixel(s) (min {float(d.min()):.4g}), "
            "expected metres >= 0 with 0 for 'no reading'"
        )
    if d.max() > MAX_DEPTH_M:
        raise SceneError(
            f"depth: found values up to {float(d.max()):.4g}, expected metres (is it in "
            "millimetres or deci-millimetres? divide by 1000 or 10000)"
        )
    return d


def validate_intrinsics(K: np.ndarray) -> np.ndarray:
    """Return K as (3, 3) float64 or raise :class:`SceneError`."""
    k = _as_real_array(K, "intrinsics K", np.float64)
    if k.shape != (3, 3):
        raise SceneError(f"intrinsics K: found shape {k.shape}, expected (3, 3)")
    if not np.all(np.isfinite(k)):
        raise SceneError("intrinsics K: found non-finite entries, expected finite numbers")
    with np.errstate(over="ignore", invalid="ignore"):
        det = float(np.linalg.det(k))
    if abs(det) < 1e-9 or k[0, 0] <= 0 or k[1, 1] <= 0:
        raise SceneError(
            f"intrinsics K: found singular or non-positive focal lengths "
            f"(fx={k[0, 0]:.4g}, fy={k[1, 1]:.4g}, det={det:.3g}), "
            "expected [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0"
        )
    if not np.allclose(k[2], [0, 0, 1]) or abs(k[1, 0]) > 1e-9:
        raise SceneError(
            f"intrinsics K: found last row {k[2].tolist()}, expected a pinhole matrix "
            "[[fx, s, cx], [0, fy, cy], [0, 0, 1]]"
        )
    lo, hi = FOCAL_RANGE_PX
    if not (lo <= k[0, 0] <= hi and lo <= k[1, 1] <= hi) or np.abs(k[:2, 1:]).max() > hi:
        raise SceneError(
            f"intrinsics K: found fx={k[0, 0]:.4g}, fy={k[1, 1]:.4g}, skew={k[0, 1]:.4g}, "
            f"cx={k[0, 2]:.4g}, cy={k[1, 2]:.4g}, expected focal lengths in [{lo:g}, {hi:g}] "
            f"pixels and |skew|, |cx|, |cy| <= {hi:g}"
        )
    return k


def validate_affordance(affordance: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Return the affordance as (H, W) float32 in [0, 1] or raise :class:`SceneError`."""
    a = _as_real_array(affordance, "affordance", np.float32)
    if a.shape != shape:
        raise SceneError(f"affordance: found shape {a.shape}, expected {shape} (the depth's)")
    if not np.all(np.isfinite(a)):
        raise SceneError("affordance: found NaN/inf values, expected numbers in [0, 1]")
    lo, hi = float(a.min()), float(a.max())
    if lo < 0 or hi > 1:
        raise SceneError(
            f"affordance: found values in [{lo:.4g}, {hi:.4g}], expected [0, 1] "
            "(a probability map; scale it first)"
        )
    return a


def validate_color(color: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Return colour as (H, W, 3) uint8 or raise :class:`SceneError`."""
    c = (
        np.asarray(color)
        if isinstance(color, np.ndarray)
        else _as_real_array(color, "color", np.float64)
    )
    if c.shape != (*shape, 3):
        raise SceneError(f"color: found shape {c.shape}, expected {(*shape, 3)}")
    if c.dtype == np.uint8:
        return c
    if (
        np.issubdtype(c.dtype, np.floating)
        and np.all(np.isfinite(c))
        and c.min() >= 0
        and c.max() <= 1
    ):
        return np.round(c * 255).astype(np.uint8)
    raise SceneError(f"color: found dtype {c.dtype}, expected uint8 or floats in [0, 1]")


def validate_transform(T: np.ndarray, name: str) -> np.ndarray:
    """Return a (4, 4) rigid transform or raise :class:`SceneError`."""
    t = _as_real_array(T, name, np.float64)
    if t.shape != (4, 4) or not np.all(np.isfinite(t)):
        raise SceneError(f"{name}: found shape {t.shape}, expected a finite (4, 4) transform")
    if np.abs(t[:3, 3]).max() > MAX_TRANSLATION_M:
        raise SceneError(
            f"{name}: found translation {t[:3, 3].tolist()}, expected metres within "
            f"{MAX_TRANSLATION_M:g}"
        )
    r = t[:3, :3]
    if (
        not np.allclose(r @ r.T, np.eye(3), atol=1e-5)
        or np.linalg.det(r) < 0.999
        or not np.allclose(t[3], [0, 0, 0, 1])
    ):
        raise SceneError(f"{name}: found a non-rigid matrix, expected rotation + translation")
    return t
