"""Scene sources: the Suction FCN layout, GraspNet-style PNGs and the project's ``.npz``."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
from scipy import ndimage

from planner.errors import InputFileError
from planner.geometry.camera import open3d_normals, point_map
from planner.geometry.validation import MAX_PIXELS
from planner.scene import Scene

SUCTION_FCN_FILES = (
    "test-image.color.png",
    "test-image.depth.png",
    "test-background.color.png",
    "test-background.depth.png",
    "test-camera-intrinsics.txt",
    "test-results.h5",
)


def read_png(path: Path) -> np.ndarray:
    """A PNG as an array: (H, W) uint16 for 16-bit depth, (H, W, 3) uint8 for colour."""
    from PIL import Image

    if not path.is_file():
        raise InputFileError(f"image {str(path)!r}: not found")
    try:
        with Image.open(path) as img:
            w, h = img.size
            if w * h > MAX_PIXELS:
                raise InputFileError(
                    f"image {str(path)!r}: found {w}x{h} pixels, expected at most {MAX_PIXELS}"
                )
            # 16-bit depth stays as it is; palette, grey or alpha colour images become RGB.
            if img.mode in ("RGBA", "P", "L"):
                return np.array(img.convert("RGB"))
            return np.array(img)
    except InputFileError:
        raise
    except Exception as exc:
        # Pillow reports a corrupt PNG as OSError, SyntaxError ("broken PNG file"), ValueError,
        # EOFError, zlib or struct errors, or DecompressionBombError: all "not readable".
        raise InputFileError(
            f"image {str(path)!r}: not a readable PNG ({type(exc).__name__}: {exc})"
        ) from exc


def read_intrinsics(path: Path) -> np.ndarray:
    """A whitespace-separated 3x3 matrix."""
    try:
        with warnings.catch_warnings():
            # An empty file is a warning to numpy and an empty array; the shape test below
            # says what was wrong, so the operator sees one message, not two.
            warnings.simplefilter("ignore", UserWarning)
            k = np.loadtxt(path, ndmin=2)
    except (OSError, ValueError, IndexError) as exc:
        raise InputFileError(
            f"intrinsics {str(path)!r}: unreadable ({exc}), "
            "expected a 3x3 whitespace-separated matrix"
        ) from exc
    if k.size == 0:
        raise InputFileError(
            f"intrinsics {str(path)!r}: the file holds no numbers, "
            "expected a 3x3 whitespace-separated matrix"
        )
    if k.shape != (3, 3):
        raise InputFileError(f"intrinsics {str(path)!r}: found shape {k.shape}, expected 3x3")
    return k


def _local_std(x: np.ndarray, size: int) -> np.ndarray:
    mean = ndimage.uniform_filter(x, size, mode="reflect")
    sq = ndimage.uniform_filter(x * x, size, mode="reflect")
    n = size * size
    # stdfilt's sample (n - 1) normalisation, as in the original post-processing.
    return np.sqrt(np.maximum(sq - mean * mean, 0.0) * n / (n - 1))


def suction_fcn_postprocess(
    raw: np.ndarray,
    color: np.ndarray,
    depth: np.ndarray,
    bg_color: np.ndarray,
    bg_depth: np.ndarray,
    K: np.ndarray,
    blur_sigma: float = 7.0,
) -> np.ndarray:
    """The original authors' post-processing of a Suction FCN output.

    ``raw``: (h, w) positive-class probability at reduced resolution; the images (H, W[, 3]);
    depths in metres. Returns the (H, W) float32 affordance in [0, 1]: bilinear resize, clamp to
    [0, 0.9999], zero on background (depth within 2 cm of the empty tote and colour unchanged)
    and where the local (25x25) standard deviation of KNN-50 normals is high, then a Gaussian
    blur of sigma 7 px.
    """
    import torch

    h, w = depth.shape
    t = torch.from_numpy(np.ascontiguousarray(raw, dtype=np.float32))[None, None]
    aff = torch.nn.functional.interpolate(t, size=(h, w), mode="bilinear", align_corners=False)
    aff_np = np.clip(aff[0, 0].numpy().astype(np.float64), 0.0, 0.9999)

    fg_color = ~np.all(np.abs(color / 255.0 - bg_color / 255.0) < 0.3, axis=2)
    fg_depth = (bg_depth != 0) & (np.abs(depth - bg_depth) > 0.02)
    foreground = fg_color | fg_depth

    valid = foreground & (depth != 0)
    pts = point_map(depth, K)[valid]
    normal_map = np.zeros((h, w, 3))
    if pts.shape[0] >= 3:
        normal_map[valid] = open3d_normals(pts, knn=50)
    mean_std = np.mean([_local_std(normal_map[..., c], 25) for c in range(3)], axis=0)
    peak = float(mean_std.max())
    score = 1.0 - mean_std / peak if peak > 0 else np.ones_like(mean_std)
    aff_np[(score < 0.1) | ~foreground] = 0.0
    if blur_sigma > 0:
        # imgaussfilt's default support is 2*ceil(2 sigma)+1 with replicated borders.
        aff_np = ndimage.gaussian_filter(aff_np, blur_sigma, truncate=2.0, mode="nearest")
    return np.clip(aff_np, 0.0, 1.0).astype(np.float32)


def load_suction_fcn(folder: str | Path, postprocess: bool = True) -> Scene:
    """Load a scene in the Suction FCN demo layout (see the data folder's README).

    Depth PNGs are deci-millimetres (value / 10000 = metres). The affordance is channel 1 of
    ``test-results.h5`` (dataset ``results``, (1, 3, h, w)), post-processed as the authors do
    unless ``postprocess`` is false (then only resized and clamped).
    """
    import h5py

    root = Path(folder)
    if not root.is_dir():
        raise InputFileError(f"Suction FCN folder {str(root)!r}: not found, expected a folder")
    missing = [f for f in SUCTION_FCN_FILES if not (root / f).is_file()]
    if missing:
        raise InputFileError(
            f"Suction FCN folder {str(root)!r}: missing {missing}, expected all of "
            f"{list(SUCTION_FCN_FILES)}"
        )
    color = read_png(root / "test-image.color.png")
    depth = read_png(root / "test-image.depth.png").astype(np.float64) / 10000.0
    bg_color = read_png(root / "test-background.color.png")
    bg_depth = read_png(root / "test-background.depth.png").astype(np.float64) / 10000.0
    K = read_intrinsics(root / "test-camera-intrinsics.txt")
    h5 = root / "test-results.h5"
    try:
        with h5py.File(h5, "r") as f:
            ds = f["results"]
            shape = tuple(getattr(ds, "shape", ()) or ())
            if len(shape) != 4 or shape[:2] != (1, 3) or shape[2] * shape[3] > MAX_PIXELS:
                raise InputFileError(
                    f"{str(h5)!r} results: found shape {shape}, expected (1, 3, h, w) with "
                    f"h * w <= {MAX_PIXELS}"
                )
            results = np.asarray(ds, dtype=np.float32)
    except InputFileError:
        raise
    except Exception as exc:
        # h5py reports corrupt files as OSError, a missing dataset as KeyError, a group or a
        # string dataset as TypeError/ValueError: all "unreadable".
        raise InputFileError(
            f"{str(h5)!r}: unreadable or without a numeric dataset 'results' "
            f"({type(exc).__name__}: {exc})"
        ) from exc
    raw = results[0, 1]
    if raw.size == 0:
        raise InputFileError(f"{str(h5)!r} results: found an empty map, expected (1, 3, h, w)")
    _same_shapes(
        root,
        {"test-image.depth.png": depth.shape, "test-background.depth.png": bg_depth.shape},
        {"test-image.color.png": color.shape, "test-background.color.png": bg_color.shape},
    )
    if postprocess:
        aff = suction_fcn_postprocess(raw, color, depth, bg_color, bg_depth, K)
    else:
        import torch

        t = torch.from_numpy(np.ascontiguousarray(raw))[None, None]
        up = torch.nn.functional.interpolate(
            t, size=depth.shape, mode="bilinear", align_corners=False
        )
        aff = np.clip(up[0, 0].numpy(), 0.0, 0.9999)
    return Scene.from_arrays(depth, K, aff, color=color, name=root.name)


def _same_shapes(
    root: Path, depths: dict[str, tuple[int, ...]], colors: dict[str, tuple[int, ...]]
) -> None:
    """The four images of a Suction FCN folder must be (H, W) depths and (H, W, 3) colours."""
    shapes = {**depths, **colors}
    ref = next(iter(depths.values()))
    ok = all(len(s) == 2 and s == ref for s in depths.values()) and all(
        s == (*ref, 3) for s in colors.values()
    )
    if not ok:
        raise InputFileError(
            f"Suction FCN folder {str(root)!r}: found image shapes {shapes}, expected (H, W) "
            "depths and (H, W, 3) colours of one size"
        )


def load_graspnet(
    depth_png: str | Path,
    intrinsics: np.ndarray,
    affordance: np.ndarray | str = "analytic",
    color_png: str | Path | None = None,
    depth_scale: float = 1000.0,
) -> Scene:
    """A GraspNet/SuctionNet-style capture: 16-bit depth PNG in millimetres and intrinsics."""
    if not (isinstance(depth_scale, int | float) and 0 < depth_scale < float("inf")):
        raise InputFileError(f"depth_scale: found {depth_scale!r}, expected a positive number")
    depth = read_png(Path(depth_png)).astype(np.float64) / depth_scale
    color = read_png(Path(color_png)) if color_png is not None else None
    return Scene.from_arrays(depth, intrinsics, affordance, color=color, name=Path(depth_png).stem)


def load_scene(source: str | Path) -> Scene:
    """A scene from a Suction FCN folder or a project ``.npz`` file."""
    p = Path(source)
    if p.is_dir():
        return load_suction_fcn(p)
    if p.suffix == ".npz" or p.is_file():
        return Scene.load(p)
    raise InputFileError(
        f"scene {str(source)!r}: not found, expected a Suction FCN folder or a .npz file"
    )
