"""The contact stage's check of C candidates: refine each approach onto the fitted planes, set
the TCP at the highest lip contact within the stroke, and switch off or remove what fails (see
:mod:`planner.contact.stage` for the method)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from planner.compute.short_axes import take_rows
from planner.contact.cylinder import MIN_CYLINDER_HITS, cylinder_hits
from planner.contact.surface import (
    CYLINDER,
    DEFORMS,
    EDGE,
    MIN_FOREIGN,
    MIN_INLIERS,
    OFF_OBJECTS,
    OK,
    REASONS,
    ROUGH,
    STROKE,
    TILT,
    TWO_OBJECTS,
    ContactParams,
    ContactView,
    DiscFit,
    fit_discs,
)
from planner.geometry.seal import deformation_factor, fit_factor

REFINE_PASSES = 1
"""Refinements of the approach before the final evaluation. One takes the lattice approach onto
the fitted planes (their normals hardly depend on the disc's tilt); on the real scene a second
moved the approach by a median 0.5 deg (at most 1.8 deg) and kept 5 % more candidates, for
10 % more time."""


@dataclass(frozen=True)
class ContactResult:
    """Candidates that passed the contact stage, in their input order.

    Attributes:
        source: (S,) int64 row of each survivor among the input candidates.
        rotations: (S, 3, 3) refined R (R[:, 2] the approach). positions: (S, 3) TCP, metres,
            with the TCP plane at the highest contact. centers: (S, n, 3) cup centres, metres.
        active: (S, n) bool, the cups still on.
        seal: (S, n) float seal estimate in [0, 1] of each active cup (0 for cups off).
        reason: (S, n) int8 code into :data:`REASONS`: why a cup was switched off (0: on, or off
            from the start).
        label: (S, n) int64 majority cluster label under each active cup's disc (0 for off).
        tilt_deg: (S, n) fitted normal (reversed) against the refined approach, active cups.
        lip_height: (S, n) metres each active cup's lip contact lies beyond the TCP plane (the
            bellows compression it needs; 0 for the highest).
        processed: candidates examined (the rest of the input was not reached).
        removed: why the examined candidates that did not survive were removed (reason: count),
            each blamed on its first failing cup; "object set failed throughout" counts those
            skipped unexamined because their object set's first candidates all failed.
        switched_off: cups switched off in survivors (reason: count).
        clamped: examined candidates whose refined approach fell outside the search's cone
            (``theta_max_deg`` of the optical axis) and was brought back onto its rim; the
            tilt check then judges the cups at that approach.
    """

    source: np.ndarray
    rotations: np.ndarray
    positions: np.ndarray
    centers: np.ndarray
    active: np.ndarray
    seal: np.ndarray
    reason: np.ndarray
    label: np.ndarray
    tilt_deg: np.ndarray
    lip_height: np.ndarray
    processed: int
    removed: dict[str, int]
    switched_off: dict[str, int]
    clamped: int = 0

    @property
    def count(self) -> int:
        return int(self.source.size)

    def take(self, rows: np.ndarray) -> ContactResult:
        """The survivors ``rows`` (e.g. in ranked order); counts stay those of the stage."""
        return ContactResult(
            take_rows(self.source, rows),
            take_rows(self.rotations, rows),
            take_rows(self.positions, rows),
            take_rows(self.centers, rows),
            take_rows(self.active, rows),
            take_rows(self.seal, rows),
            take_rows(self.reason, rows),
            take_rows(self.label, rows),
            take_rows(self.tilt_deg, rows),
            take_rows(self.lip_height, rows),
            self.processed,
            self.removed,
            self.switched_off,
            self.clamped,
        )


def _turn(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotations taking unit vectors (C, 3) ``a`` onto ``b``: (C, 3, 3)."""
    v = np.cross(a, b)
    c = np.einsum("ca,ca->c", a, b)
    vx = np.zeros((len(a), 3, 3))
    vx[:, 0, 1], vx[:, 0, 2] = -v[:, 2], v[:, 1]
    vx[:, 1, 0], vx[:, 1, 2] = v[:, 2], -v[:, 0]
    vx[:, 2, 0], vx[:, 2, 1] = -v[:, 1], v[:, 0]
    k = 1.0 / np.maximum(1.0 + c, 1e-9)
    return np.eye(3)[None] + vx + np.einsum("cab,cbd->cad", vx, vx) * k[:, None, None]


def into_cone(a: np.ndarray, theta_max_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """Unit approaches (C, 3) outside the cone of ``theta_max_deg`` about the optical axis
    (+z) moved onto its rim, each along its meridian (the nearest direction in the cone, so
    the least tilt against the surface that the approach was turned to); also (C,) bool,
    which ones moved. An approach straight back at the camera has no meridian and goes
    along +x's."""
    cos_max = math.cos(math.radians(theta_max_deg))
    # Approaches on the rim to rounding stay as they are (the lattice samples theta_max).
    out = a[:, 2] < cos_max - 1e-12
    if not out.any():
        return a, out
    side = a[out].copy()
    side[:, 2] = 0.0
    norm = np.linalg.norm(side, axis=1)
    side = np.where(norm[:, None] > 1e-12, side / np.maximum(norm, 1e-12)[:, None], [1, 0, 0])
    sin_max = math.sqrt(max(1.0 - cos_max * cos_max, 0.0))
    a = a.copy()
    a[out] = side * sin_max
    a[out, 2] = cos_max
    return a, out


def _tilt_deg(normal: np.ndarray, approach: np.ndarray) -> np.ndarray:
    cos = -np.einsum("ma,ma->m", normal, approach)
    return np.where(
        np.any(normal != 0, axis=1), np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))), 90.0
    )


def _lip_contact(fit: DiscFit, centers: np.ndarray, approach: np.ndarray, r: float) -> np.ndarray:
    """(M,) metres along the approach from each cup centre to where its lip first touches its
    plane: the plane under the centre, less r tan(tilt) for the rim's highest point."""
    an = np.einsum("ma,ma->m", approach, fit.normal)
    an = np.where(an < -1e-6, an, -1e-6)
    s = np.einsum("ma,ma->m", fit.point - centers, fit.normal) / an
    sin = np.sqrt(np.maximum(1.0 - an**2, 0.0))
    return s - r * sin / np.maximum(-an, 1e-6)


def _codes(fit: DiscFit, tilt: np.ndarray, params: ContactParams, use_tilt: bool) -> np.ndarray:
    """(M,) int8 code of the first failing criterion (0: passes)."""
    code = np.zeros(fit.label.shape, np.int8)
    tests = [
        (OFF_OBJECTS, fit.label == 0),
        (TWO_OBJECTS, fit.foreign >= MIN_FOREIGN),
        (EDGE, (fit.inliers < MIN_INLIERS) | (fit.coverage < params.min_coverage - 1e-9)),
        (ROUGH, fit.roughness > params.max_roughness),
    ]
    if use_tilt:
        tests.append((TILT, tilt > params.max_tilt_deg))
        tests.append((DEFORMS, _seal(fit) < params.min_seal))

    for c, bad in reversed(tests):
        code = np.where(bad, np.int8(c), code)
    return code


def _seal(fit: DiscFit) -> np.ndarray:
    """(M,) seal estimate in [0, 1]: the seal judge's score of the lip deformation and fit
    residual that the observed surface asks for (its hard failures are separate codes)."""
    return np.asarray(deformation_factor(fit.deformation) * fit_factor(fit.lip_rms))


class _State:
    """The candidates as the passes change them (mutable, private to :func:`check_contacts`)."""

    def __init__(self, rot: np.ndarray, pos: np.ndarray, act: np.ndarray, min_cups: int):
        self.rot = np.array(rot, dtype=np.float64)
        self.pos = np.array(pos, dtype=np.float64)
        self.act = np.array(act, dtype=bool)
        self.min_cups = min_cups
        self.alive = self.act.sum(axis=1) >= min_cups
        self.reason = np.zeros(self.act.shape, np.int8)
        self.blame = np.zeros(self.act.shape[0], np.int8)
        # Metres along the approach from each cup's centre to its own surface (the bellows
        # travel): discs are sampled there, since a disc sampled in the TCP plane over a lower
        # surface sees it through camera rays that slant sideways.
        self.travel = np.zeros(self.act.shape)
        # Candidates whose refined approach was brought back into the search's cone.
        self.clamped = np.zeros(self.act.shape[0], bool)

    def switch_off(self, ci: np.ndarray, cj: np.ndarray, code: np.ndarray) -> None:
        """Switch off cups (ci, cj) whose code is non-zero; a candidate left with fewer than
        min_cups is removed and blamed on its first failing cup."""
        bad = code > 0
        if not bad.any():
            return
        self.reason[ci[bad], cj[bad]] = code[bad]
        self.act[ci[bad], cj[bad]] = False
        dying = self.alive & (self.act.sum(axis=1) < self.min_cups)
        rows = ci[bad][dying[ci[bad]]]
        codes = code[bad][dying[ci[bad]]]
        # First failing cup in cup order: assign in reverse so the earliest write wins.
        self.blame[rows[::-1]] = codes[::-1]
        self.alive &= ~dying

    def cups(self) -> tuple[np.ndarray, np.ndarray]:
        """(ci, cj) of the active cups of the live candidates."""
        ci, cj = np.nonzero(self.act & self.alive[:, None])
        return ci, cj


def check_contacts(
    rotations: np.ndarray,
    positions: np.ndarray,
    active: np.ndarray,
    cup_positions: np.ndarray,
    view: ContactView,
    params: ContactParams,
) -> ContactResult:
    """Refine and check C candidates.

    Args:
        rotations: (C, 3, 3) R of each candidate; positions: (C, 3) TCP, metres, camera frame.
        active: (C, n) bool, the cups on. cup_positions: (n, 3) C0_i, metres, TCP frame.
        view: the observed scene. params: thresholds.

    Returns the survivors with refined poses, seal estimates and reasons (see
    :class:`ContactResult`).
    """
    c_in, n = active.shape
    st = _State(rotations, positions, active, params.min_cups)
    r = params.cup_radius
    seal = np.zeros((c_in, n))
    tilt_out = np.zeros((c_in, n))
    lip = np.zeros((c_in, n))
    labels = np.zeros((c_in, n), np.int64)
    for p in range(REFINE_PASSES + 1):
        centers = np.einsum("cab,nb->cna", st.rot, cup_positions) + st.pos[:, None, :]
        ci, cj = st.cups()
        if ci.size == 0:
            break
        a = st.rot[ci, :, 2]
        travel = st.travel[ci, cj]
        # The lattice pass only needs planes to refine on (and the cheap rejections).
        final = p == REFINE_PASSES
        fit = fit_discs(centers[ci, cj] + a * travel[:, None], st.rot[ci], view, params, final)
        tilt = _tilt_deg(fit.normal, a)
        # The lattice approach may be normal_tol off the surface: tilt counts once refined.
        code = _codes(fit, tilt, params, use_tilt=p > 0)
        if p < REFINE_PASSES:
            st.switch_off(ci, cj, code)
            _refine(st, centers, fit, ci, cj, r, params.theta_max_deg)
            continue
        e = travel + _lip_contact(fit, centers[ci, cj] + a * travel[:, None], a, r)
        good = code == 0
        if good.any():
            s_centre = e + r * np.tan(np.radians(np.minimum(tilt, 80.0)))
            base = centers[ci, cj] + a * s_centre[:, None]
            floor = params.lip_tolerance + r * np.tan(np.radians(np.minimum(tilt, 60.0)))
            hits = cylinder_hits(base[good], st.rot[ci[good]], floor[good], view, params)
            code[np.flatnonzero(good)[hits >= MIN_CYLINDER_HITS]] = CYLINDER
        st.switch_off(ci, cj, code)
        _stroke_window(st, ci, cj, e, params.stroke)
        keep = st.act[ci, cj] & st.alive[ci]
        top = np.full(c_in, np.inf)
        np.minimum.at(top, ci[keep], e[keep])
        top = np.where(np.isfinite(top), top, 0.0)
        st.pos += st.rot[:, :, 2] * top[:, None]
        compression = np.maximum(e - top[ci], 0.0)
        seal[ci, cj] = np.where(keep, _seal(fit), 0.0)
        tilt_out[ci, cj] = np.where(keep, tilt, 0.0)
        lip[ci, cj] = np.where(keep, compression, 0.0)
        labels[ci, cj] = np.where(keep, fit.label, 0)
    rows = np.flatnonzero(st.alive)
    examined = np.asarray(active, bool).sum(axis=1) >= params.min_cups
    centers = np.einsum("cab,nb->cna", st.rot, cup_positions) + st.pos[:, None, :]
    return ContactResult(
        rows.astype(np.int64),
        st.rot[rows],
        st.pos[rows],
        centers[rows],
        st.act[rows],
        seal[rows],
        st.reason[rows],
        labels[rows],
        tilt_out[rows],
        lip[rows],
        c_in,
        _count(st.blame[examined & ~st.alive]),
        _count(st.reason[rows]),
        int(np.count_nonzero(st.clamped)),
    )


def _refine(
    st: _State,
    centers: np.ndarray,
    fit: DiscFit,
    ci: np.ndarray,
    cj: np.ndarray,
    r: float,
    theta_max_deg: float,
) -> None:
    """Turn each live candidate square to its good cups' planes and bring them into contact.

    The approach becomes the reversed mean of the fitted normals of the cups still on, or,
    where that lies outside the search's cone (``theta_max_deg`` of the optical axis), the
    nearest direction on the cone's rim: the search never offered a steeper approach, and a
    grasp must not come back with one (issue #33: 66-76 deg with theta_max 60). The turn is
    the smallest rotation onto it (the yaw is kept), about the mean of those cups' centres (so
    that they stay over their surfaces); then the TCP moves along the new approach until the
    highest lip touches.
    """
    c = st.rot.shape[0]
    good = st.act[ci, cj] & st.alive[ci]
    if not good.any():
        return
    nsum = np.zeros((c, 3))
    np.add.at(nsum, ci[good], fit.normal[good])
    csum = np.zeros((c, 3))
    np.add.at(csum, ci[good], centers[ci[good], cj[good]])
    cnt = np.bincount(ci[good], minlength=c).astype(np.float64)
    norm = np.linalg.norm(nsum, axis=1)
    turn = (cnt > 0) & (norm > 1e-9)
    a_old = st.rot[:, :, 2]
    a_new = np.where(turn[:, None], -nsum / np.maximum(norm, 1e-12)[:, None], a_old)
    a_new, moved_in = into_cone(a_new, theta_max_deg)
    st.clamped |= moved_in & turn
    d_r = _turn(a_old, a_new)
    m = csum / np.maximum(cnt, 1.0)[:, None]
    st.rot = np.einsum("cab,cbd->cad", d_r, st.rot)
    st.pos = m + np.einsum("cab,cb->ca", d_r, st.pos - m)
    moved = m[ci] + np.einsum("kab,kb->ka", d_r[ci], centers[ci, cj] - m[ci])
    e = _lip_contact(fit, moved, a_new[ci], r)
    top = np.full(c, np.inf)
    np.minimum.at(top, ci[good], e[good])
    top = np.where(np.isfinite(top), top, 0.0)
    st.pos += a_new * top[:, None]
    st.travel[ci[good], cj[good]] = e[good] - top[ci[good]]


def _stroke_window(
    st: _State, ci: np.ndarray, cj: np.ndarray, e: np.ndarray, stroke: float
) -> None:
    """Keep, per live candidate, the most cups whose lip contact heights ``e`` (metres along
    the approach, for cups (ci, cj)) fit in one window of the stroke, the highest window on a
    tie; switch the others off (or remove the candidate)."""
    c, n = st.act.shape
    height = np.full((c, n), np.nan)
    on = st.act[ci, cj] & st.alive[ci]
    height[ci[on], cj[on]] = e[on]
    valid = np.isfinite(height)
    h = np.where(valid, height, 0.0)
    # inside[c, j, i]: cup i lies in the window that starts at cup j's contact.
    inside = (
        valid[:, None, :]
        & valid[:, :, None]
        & (h[:, None, :] >= h[:, :, None] - 1e-9)
        & (h[:, None, :] <= h[:, :, None] + stroke + 1e-9)
    )
    count = inside.sum(axis=2)
    best = count.max(axis=1, keepdims=True)
    top = np.argmin(np.where((count == best) & valid, h, np.inf), axis=1)
    kept = inside[np.arange(c), top]
    code = np.where(valid[ci, cj] & ~kept[ci, cj], np.int8(STROKE), np.int8(OK))
    st.switch_off(ci, cj, code)


def _count(codes: np.ndarray) -> dict[str, int]:
    """Codes -> {reason: count}, non-zero codes only, in the order of :data:`REASONS`."""
    vals, cnt = np.unique(codes.astype(np.int64), return_counts=True)
    return {REASONS[int(v)]: int(k) for v, k in zip(vals, cnt, strict=True) if v > 0}


def merge(parts: list[ContactResult], n: int, processed: int) -> ContactResult:
    """Concatenate chunk results; the reason counts add up."""
    if not parts:
        z = np.zeros((0, n))
        return ContactResult(
            np.zeros(0, np.int64),
            np.zeros((0, 3, 3)),
            np.zeros((0, 3)),
            np.zeros((0, n, 3)),
            np.zeros((0, n), bool),
            z,
            np.zeros((0, n), np.int8),
            np.zeros((0, n), np.int64),
            z,
            z,
            processed,
            {},
            {},
        )

    def cat(name: str) -> np.ndarray:
        return np.concatenate([getattr(p, name) for p in parts])

    removed: dict[str, int] = {}
    off: dict[str, int] = {}
    for p in parts:
        for k, v in p.removed.items():
            removed[k] = removed.get(k, 0) + v
        for k, v in p.switched_off.items():
            off[k] = off.get(k, 0) + v
    order = {name: i for i, name in enumerate(REASONS)}
    return ContactResult(
        cat("source"),
        cat("rotations"),
        cat("positions"),
        cat("centers"),
        cat("active"),
        cat("seal"),
        cat("reason"),
        cat("label"),
        cat("tilt_deg"),
        cat("lip_height"),
        processed,
        dict(sorted(removed.items(), key=lambda kv: order[kv[0]])),
        dict(sorted(off.items(), key=lambda kv: order[kv[0]])),
        sum(p.clamped for p in parts),
    )
