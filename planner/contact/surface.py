"""The contact stage's view of the observed surface under a cup: disc samples, plane fits, lip
coverage, the lip's deformation and the clearance cylinder (see :mod:`planner.contact.stage`).

Every valid depth pixel counts here, not only the affordable ones: a lip over an edge, a void or
a neighbouring object must show. The depth image is its own spatial index (a projected sample's
pixel is looked up and back-projected), which is far cheaper than a KD-tree over the image.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from planner.config import PlannerConfig

# ContactParams' defaults are the planner config's, so that the two never drift apart.
_PLANNER = PlannerConfig()

REASONS: tuple[str, ...] = (
    "ok",
    "off the objects",
    "disc spans two objects",
    "lip over an edge",
    "rough",
    "tilt",
    "lip deforms too far",
    "cylinder hits the scene",
    "stroke",
)
"""Per-cup outcome codes (index = code), in the order they are tested; a cup is blamed for the
first that fails."""
OK, OFF_OBJECTS, TWO_OBJECTS, EDGE, ROUGH, TILT, DEFORMS, CYLINDER, STROKE = range(len(REASONS))

RINGS = (0.0, 0.3, 0.6, 0.9, 1.0)
"""Sample rings on the disc, in cup radii; the last two are the lip."""
LIP_RINGS = 2
MIN_INLIERS = 8
"""Fewest disc samples on the plane for a fit (of 1 + 4 * sectors)."""
MIN_FOREIGN = 2
"""Samples of another cluster on the plane that make a disc span two objects (one may be a
mislabelled pixel at a cluster's border)."""
FIRST_BAND_TILT_DEG = 30.0
"""The first plane fit takes samples within r tan(30 deg) + lip_tolerance of the median height:
the lattice approach may be up to normal_tol (15 deg) plus image-normal noise off the surface."""


LIP_ANGLES = np.linspace(0.0, 2 * math.pi, 36, endpoint=False)
"""Rim angles at which the lip model is evaluated (the seal judge's 36 rim points)."""


@dataclass(frozen=True)
class ContactParams:
    """Thresholds of the contact stage. Lengths in metres, angles in degrees.

    Attributes:
        cup_radius: r, the cups' radius.
        stroke: how far a cup's bellows compress: the largest spread of contact heights.
        sectors: angular sectors of the lip (and samples per ring).
        min_coverage: least share of lip sectors on the surface.
        max_tilt_deg: largest angle between a cup's fitted normal (reversed) and the approach.
        max_roughness: largest RMS of the disc's surface off its plane.
        lip_tolerance: a lip sample within this of the plane touches the surface (a bellows lip
            conforms to about 3 mm of relief).
        min_seal: least seal estimate (the judge's score of the lip deformation and fit that the
            observed surface asks for) of a cup that stays on.
        cylinder_height: length of each cup's clearance cylinder above its contact.
        cylinder_margin: radius of the cylinder beyond r.
        min_cups: fewest active cups a candidate keeps (1 for the single-cup fallback).
        theta_max_deg: the search's cone about the optical axis; a refined approach is kept
            within it.
        cylinder_detail: the cylinder's samples per level and levels are this many times the
            default: the fallback checks a few goals and can afford to find a neighbour that
            shows only a handful of pixels past the depth-edge dropouts.
    """

    cup_radius: float
    stroke: float = 0.008
    sectors: int = _PLANNER.contact_sectors
    min_coverage: float = _PLANNER.contact_min_coverage
    max_tilt_deg: float = _PLANNER.contact_max_tilt_deg
    max_roughness: float = _PLANNER.contact_max_roughness
    lip_tolerance: float = 0.003
    min_seal: float = _PLANNER.contact_min_seal
    cylinder_height: float = _PLANNER.cylinder_height
    cylinder_margin: float = _PLANNER.cylinder_margin
    min_cups: int = _PLANNER.min_cups
    cylinder_detail: int = 1
    theta_max_deg: float = _PLANNER.theta_max_deg


@dataclass(frozen=True)
class ContactView:
    """The observed scene as this stage reads it.

    Attributes:
        depth: (H, W) float32 metres, 0 = no reading (every pixel with a reading is used).
        K: (3, 3) pinhole intrinsics.
        labels: (H, W) int cluster labels, 0 = none (the clustering stage's).
    """

    depth: np.ndarray
    K: np.ndarray
    labels: np.ndarray


@dataclass(frozen=True)
class DiscFit:
    """The observed surface under M cup discs.

    Attributes:
        point: (M, 3) metres, centroid of the plane's inlier samples.
        normal: (M, 3) unit plane normal towards the camera (zero where no fit).
        roughness: (M,) metres, RMS distance of the inliers from the plane.
        coverage: (M,) share of lip sectors showing surface on the plane, in [0, 1].
        label: (M,) majority cluster label on the plane under the disc (0: none).
        foreign: (M,) samples on the plane of another cluster than ``label``.
        inliers: (M,) samples on the plane.
        deformation: (M,) metres the lip must deform along the approach to follow the surface
            (largest lip height from a quadratic fit, against the surface under the centre).
        curved: (M,) metres, the part of ``deformation`` that curvature asks for (what is
            left once the approach is square to the surface).
        lip_rms: (M,) metres, RMS of the deformed lip about its best plane (the quadratic's
            saddle part on the rim).
    """

    point: np.ndarray
    normal: np.ndarray
    roughness: np.ndarray
    coverage: np.ndarray
    label: np.ndarray
    foreign: np.ndarray
    inliers: np.ndarray
    deformation: np.ndarray
    curved: np.ndarray
    lip_rms: np.ndarray


def observe(q: np.ndarray, view: ContactView) -> tuple[np.ndarray, np.ndarray]:
    """What the camera sees along the line of sight through each point.

    ``q``: (..., 3) metres, camera frame. Returns the back-projected point of the pixel each
    projects to, (..., 3) metres (NaN off the image or without a reading), and that pixel's
    cluster label (...,) int64 (0 there).
    """
    from planner.contact.observe_loops import observe_points

    flat = np.ascontiguousarray(q, dtype=np.float64).reshape(-1, 3)
    out, lab = observe_points(flat, view.depth, view.labels, np.asarray(view.K, np.float64))
    return out.reshape(q.shape), lab.reshape(q.shape[:-1])


@lru_cache(maxsize=8)
def disc_pattern(sectors: int) -> tuple[np.ndarray, np.ndarray]:
    """Sample points of a unit disc: (S, 2) offsets in cup radii and (S,) ring index. The centre
    comes first, then each ring of :data:`RINGS` with one sample per sector (at the sector's
    middle, the same angles on every ring), so that the lip rings are the last ones."""
    ang = 2 * math.pi * (np.arange(sectors) + 0.5) / sectors
    xy = [np.zeros((1, 2))] + [
        rho * np.stack([np.cos(ang), np.sin(ang)], axis=1) for rho in RINGS[1:]
    ]
    ring = [np.zeros(1, np.int64)] + [np.full(sectors, k, np.int64) for k in range(1, len(RINGS))]
    return np.concatenate(xy), np.concatenate(ring)


def _height_fit(
    x: np.ndarray, y: np.ndarray, z: np.ndarray, use: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Least-squares planes z = alpha x + beta y + gamma of (M, S) samples where ``use``.

    In the cup frame (z along the approach) the contact surface is a height field: the
    approach is within a few tens of degrees of square to it, so this is well conditioned and
    far cheaper than a PCA. Returns alpha, beta, gamma (M,) and the sample count (M,).
    """
    w = use.astype(np.float64)
    xw, yw, zw = np.where(use, x, 0.0), np.where(use, y, 0.0), np.where(use, z, 0.0)
    a = np.empty((x.shape[0], 3, 3))
    a[:, 0, 0] = (xw * xw).sum(1)
    a[:, 0, 1] = a[:, 1, 0] = (xw * yw).sum(1)
    a[:, 0, 2] = a[:, 2, 0] = xw.sum(1)
    a[:, 1, 1] = (yw * yw).sum(1)
    a[:, 1, 2] = a[:, 2, 1] = yw.sum(1)
    cnt = w.sum(1)
    a[:, 2, 2] = cnt
    # A whisker of ridge keeps discs with too few samples solvable; they fail MIN_INLIERS.
    a[:, 0, 0] += 1e-12
    a[:, 1, 1] += 1e-12
    a[:, 2, 2] += 1e-12
    b = np.stack([(xw * zw).sum(1), (yw * zw).sum(1), zw.sum(1)], axis=1)
    sol = np.linalg.solve(a, b[..., None])[..., 0]
    return sol[:, 0], sol[:, 1], sol[:, 2], cnt.astype(np.int64)


def _median_rows(z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Median of each row's finite values (M, S) -> (M,), and the finite count (M,)."""
    cnt = np.count_nonzero(np.isfinite(z), axis=1)
    srt = np.sort(z, axis=1)  # NaN sorts last
    lo = np.take_along_axis(srt, np.maximum((cnt - 1) // 2, 0)[:, None], axis=1)[:, 0]
    hi = np.take_along_axis(srt, np.maximum(cnt // 2, 0)[:, None], axis=1)[:, 0]
    return np.where(cnt > 0, 0.5 * (lo + hi), np.nan), cnt


def _majority(lab: np.ndarray, use: np.ndarray) -> np.ndarray:
    """(M, S) labels -> (M,) the most frequent non-zero label where ``use`` (0 when none)."""
    m, s = lab.shape
    sel = use & (lab > 0)
    out = np.zeros(m, np.int64)
    if not sel.any():
        return out
    # Most discs show one label only: those need no counting.
    base = int(lab.max()) + 1
    lo = np.where(sel, lab, base).min(axis=1)
    hi = np.where(sel, lab, 0).max(axis=1)
    out = np.where(lo == hi, hi, 0)
    mixed = lo < hi
    if not mixed.any():
        return out
    sel = sel & mixed[:, None]
    rows = np.broadcast_to(np.arange(m)[:, None], (m, s))[sel]
    keys, counts = np.unique(rows * base + lab[sel], return_counts=True)
    kr, kl = keys // base, keys % base
    order = np.lexsort((kl, -counts, kr))  # per row: most frequent, then the smaller label
    first = np.ones(order.size, bool)
    first[1:] = kr[order][1:] != kr[order][:-1]
    out[kr[order][first]] = kl[order][first]
    return out


def fit_discs(
    centers: np.ndarray,
    rotations: np.ndarray,
    view: ContactView,
    params: ContactParams,
    curvature: bool = True,
    compiled: bool = True,
) -> DiscFit:
    """The observed surface under M cups: ``centers`` (M, 3) metres, ``rotations`` (M, 3, 3)
    (columns 0 and 1 span the disc, column 2 is the approach). ``curvature``: also fit the
    quadratic for the lip deformation (else ``deformation``, ``curved``, ``lip_rms`` are 0).

    Per disc: the samples of :func:`disc_pattern` looked up in the depth image; a height-field
    plane fitted to those near the inner samples' median height, refitted on the samples
    within 1.5 and then 1 lip tolerance of it (the inliers); the majority label of the inliers,
    the lip sectors covered by its inliers, and the quadratic lip model. ``compiled``: one
    compiled loop per disc (planner/contact/loops.py), else the same arithmetic in numpy,
    the readable statement of it that the compiled loop is tested against."""
    if not compiled:
        return _fit_discs_numpy(centers, rotations, view, params, curvature)
    from planner.contact.loops import disc_fits

    r, sectors = params.cup_radius, params.sectors
    xy, ring = disc_pattern(sectors)
    vec, real, count = disc_fits(
        np.ascontiguousarray(centers, np.float64),
        np.ascontiguousarray(rotations, np.float64),
        view.depth,
        view.labels,
        np.asarray(view.K, np.float64),
        xy,
        ring,
        float(r),
        float(params.lip_tolerance),
        r * math.tan(math.radians(FIRST_BAND_TILT_DEG)) + params.lip_tolerance,
        len(xy) - LIP_RINGS * sectors,
        bool(curvature),
        _rim_basis(),
        MIN_INLIERS,
    )
    label, foreign, inliers = count
    return DiscFit(vec[0], vec[1], real[0], real[1], label, foreign, inliers, *real[2:])


@lru_cache(maxsize=1)
def _rim_basis() -> np.ndarray:
    """(36, 6) terms of the lip quadratic at :data:`LIP_ANGLES`: 0, cos, sin, cos^2, cos sin,
    sin^2 (the constant term cancels in rim minus centre)."""
    cs, sn = np.cos(LIP_ANGLES), np.sin(LIP_ANGLES)
    return np.stack([np.zeros_like(cs), cs, sn, cs * cs, cs * sn, sn * sn], axis=1)


def _fit_discs_numpy(
    centers: np.ndarray,
    rotations: np.ndarray,
    view: ContactView,
    params: ContactParams,
    curvature: bool,
) -> DiscFit:
    r, tol, sectors = params.cup_radius, params.lip_tolerance, params.sectors
    xy, ring = disc_pattern(sectors)
    q = centers[:, None, :] + np.matmul(r * xy, rotations[:, :, :2].transpose(0, 2, 1))
    p, lab = observe(q, view)
    # Cup-frame coordinates: x, y across the disc, z along the approach (deeper is larger).
    loc = np.matmul(p - centers[:, None, :], rotations)
    x, y, z = loc[..., 0], loc[..., 1], loc[..., 2]
    seen = np.isfinite(z)
    # Reference height: the median of the inner samples, so that a disc half over an edge fits
    # the side its centre is on; all samples when the inner ones show nothing.
    z_ref, cnt_in = _median_rows(np.where(ring[None, :] <= 1, z, np.nan))
    if not cnt_in.all():
        z_all, _ = _median_rows(z)
        z_ref = np.where(cnt_in > 0, z_ref, z_all)
    band = r * math.tan(math.radians(FIRST_BAND_TILT_DEG)) + tol
    with np.errstate(invalid="ignore"):
        use = seen & (np.abs(z - z_ref[:, None]) <= band)
    al, be, ga, _ = _height_fit(x, y, z, use)
    # Refit on the samples near the first plane: a step inside the band (a lower neighbour, a
    # fold) must not tilt the plane.
    for keep in (1.5 * tol, tol):
        scale = 1.0 / np.sqrt(1.0 + al**2 + be**2)
        with np.errstate(invalid="ignore"):
            dist = np.abs(z - (al[:, None] * x + be[:, None] * y + ga[:, None])) * scale[:, None]
            on = seen & (dist <= keep)
        if keep > tol:
            al, be, ga, _ = _height_fit(x, y, z, on)
            cnt = np.count_nonzero(on, axis=1)
            rough = np.sqrt(np.where(on, dist, 0.0).__pow__(2).sum(1) / np.maximum(cnt, 1))
    cnt = np.count_nonzero(on, axis=1)
    scale = 1.0 / np.sqrt(1.0 + al**2 + be**2)
    u, v, a = rotations[:, :, 0], rotations[:, :, 1], rotations[:, :, 2]
    normal = (al[:, None] * u + be[:, None] * v - a) * scale[:, None]
    normal = np.where((cnt >= 3)[:, None], normal, 0.0)
    label = _majority(lab, on)
    other = (lab > 0) & (lab != label[:, None])
    foreign = np.count_nonzero(on & other, axis=1)
    lip = (on & ~other)[:, -LIP_RINGS * sectors :].reshape(-1, LIP_RINGS, sectors)
    coverage = lip.mean(axis=(1, 2))
    point = centers + ga[:, None] * a
    if curvature:
        deformation, curved, lip_rms = _lip_deformation(x / r, y / r, z, on, r)
    else:
        deformation = curved = lip_rms = np.zeros(len(centers))
    return DiscFit(
        point, normal, rough, coverage, label, foreign, cnt, deformation, curved, lip_rms
    )


def _lip_deformation(
    x: np.ndarray, y: np.ndarray, z: np.ndarray, use: np.ndarray, r: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The lip's deformation and fit residual, in the manner of the seal judge, from a
    quadratic height field z = c0 + c1 x + c2 y + c3 x^2 + c4 x y + c5 y^2 of the (M, S)
    samples where ``use`` (x, y in cup radii, z metres): (M,) largest |z(rim) - z(0)|, the same
    of the quadratic part alone (the deformation left once the approach is square), and (M,)
    RMS of the rim heights about their least-squares plane, metres. A plane alone misses
    curvature: a can lying on its side needs r^2 / 2R of lip travel however square the cup.

    Depth noise makes a flat face look curved (1 mm of noise fakes about 1 mm of lip travel
    with 65 samples), so both are debiased: the noise variance the fit itself predicts for a
    rim height, sigma^2 v^T (A^T A)^-1 v with sigma from the fit's residuals, is taken off
    each squared quantity.
    """
    cols = [np.ones_like(x), x, y, x * x, x * y, y * y]
    basis = np.stack([np.where(use, c, 0.0) for c in cols], axis=-1)
    zz = np.where(use, z, 0.0)
    bt = basis.transpose(0, 2, 1)
    inv = np.linalg.inv(np.matmul(bt, basis) + 1e-12 * np.eye(6)[None])
    c = np.matmul(inv, np.matmul(bt, zz[..., None]))[..., 0]
    cnt = np.count_nonzero(use, axis=1)
    res = np.where(use, z - np.matmul(basis, c[..., None])[..., 0], 0.0)
    var = (res**2).sum(axis=1) / np.maximum(cnt - 6, 1)
    # Rim height minus centre height: v(theta) . c.
    v = _rim_basis()
    out = []
    # The whole rim height, then its curved part alone (what no turn of the approach removes).
    for vv in (v, v * np.array([0, 0, 0, 1, 1, 1])):
        rim = c @ vv.T
        rim_var = var[:, None] * (np.matmul(inv, vv.T) * vv.T[None]).sum(axis=1)
        out.append(np.sqrt(np.maximum(rim**2 - rim_var, 0.0)).max(axis=1))
    s1, s2 = 0.5 * (c[:, 3] - c[:, 5]), 0.5 * c[:, 4]
    s_var = var * 0.25 * (inv[:, 3, 3] + inv[:, 5, 5] - 2 * inv[:, 3, 5] + inv[:, 4, 4])
    saddle = np.sqrt(np.maximum(s1**2 + s2**2 - s_var, 0.0))
    ok = cnt >= MIN_INLIERS
    return (
        np.where(ok, out[0], np.inf),
        np.where(ok, out[1], np.inf),
        np.where(ok, saddle / math.sqrt(2.0), np.inf),
    )
