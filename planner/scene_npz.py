"""A scene ``.npz`` checked from its headers before any array is read.

``np.load`` of an ``.npz`` inflates whatever its members hold: a member that deflates ~1000x
(a run of zeros) turns a small upload into gigabytes before a shape could be checked. Here
each member's ``.npy`` header (the first bytes of the member, :mod:`numpy.lib.format`) and the
zip's declared sizes are read instead, and the archive is refused unless it is the layout
:meth:`planner.scene.Scene.save` writes: known member names only, no object or structured
arrays, the shapes that fit together, and no more than :data:`MAX_NPZ_BYTES` once inflated.
The zip reader never inflates a member past its declared size, so the checked sizes bound
what ``np.load`` reads afterwards.
"""

from __future__ import annotations

import math
import re
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.lib import format as npy_format

from planner.errors import InputFileError
from planner.geometry.validation import MAX_PIXELS

MAX_NPZ_BYTES = 1 << 30
"""Largest total of a scene file's arrays once inflated (1 GiB): a 4096 x 4096 scene with its
ground truth is about 600 MB; a 640 x 480 one about 10 MB."""

MAX_NPZ_MEMBERS = 256
"""A scene file has three to six arrays and about twenty of ground truth."""

MAX_HEADER_BYTES = 10_000
"""numpy's own limit for a trusted ``.npy`` header."""

_MEMBER = re.compile(r"[A-Za-z0-9_]{1,64}\.npy")
_NUMBERS = "biuf"  # bool, ints, unsigned ints, floats: what the validators accept
_ARRAYS = {"depth", "K", "affordance", "color", "T_world_camera", "name"}


@dataclass(frozen=True)
class ArrayHeader:
    """What a member's ``.npy`` header declares.

    Attributes:
        shape: the array's shape.
        dtype: its dtype.
        nbytes: bytes of data once inflated.
    """

    shape: tuple[int, ...]
    dtype: np.dtype
    nbytes: int


def read_headers(path: Path, max_bytes: int = MAX_NPZ_BYTES) -> dict[str, ArrayHeader]:
    """The header of every member of the ``.npz`` at ``path`` (key: the name without
    ``.npy``), read without inflating more than each header. Raises :class:`InputFileError`
    for a file that is not a readable ``.npz``, an odd member name, a duplicate, an object
    or structured dtype, a header whose size disagrees with the zip's, or more than
    ``max_bytes`` in all."""
    where = f"scene file {str(path)!r}"
    try:
        with zipfile.ZipFile(path) as z:
            members = z.infolist()
            if len(members) > MAX_NPZ_MEMBERS:
                raise InputFileError(
                    f"{where}: found {len(members)} members, expected at most {MAX_NPZ_MEMBERS}"
                )
            total = sum(m.file_size for m in members)
            if total > max_bytes:
                raise InputFileError(
                    f"{where}: found {total} bytes once inflated, expected at most {max_bytes}"
                )
            headers: dict[str, ArrayHeader] = {}
            for m in members:
                key = _member_key(m.filename, where)
                if key in headers:
                    raise InputFileError(f"{where}: found member {m.filename!r} twice")
                headers[key] = _header(z, m, where)
            return headers
    except InputFileError:
        raise
    except Exception as exc:
        # BadZipFile, zlib errors, truncated members (EOFError), unsupported compression
        # (NotImplementedError), a garbled header (ValueError): all "not a readable .npz".
        raise InputFileError(
            f"{where}: not a readable .npz ({type(exc).__name__}: {exc}), expected a file "
            "written by Scene.save"
        ) from exc


def _member_key(filename: str, where: str) -> str:
    if not _MEMBER.fullmatch(filename):
        raise InputFileError(
            f"{where}: found member {filename[:80]!r}, expected NAME.npy with NAME of letters, "
            "digits and underscores (the arrays Scene.save writes)"
        )
    return filename[: -len(".npy")]


def _header(z: zipfile.ZipFile, m: zipfile.ZipInfo, where: str) -> ArrayHeader:
    """One member's header; only its first bytes are inflated."""
    with z.open(m) as f:
        version = npy_format.read_magic(f)
        if version == (1, 0):
            shape, _, dtype = npy_format.read_array_header_1_0(f, max_header_size=MAX_HEADER_BYTES)
        elif version == (2, 0):
            shape, _, dtype = npy_format.read_array_header_2_0(f, max_header_size=MAX_HEADER_BYTES)
        else:
            raise InputFileError(
                f"{where}: member {m.filename!r} is .npy version {version}, expected 1.0 or 2.0"
            )
        offset = f.tell()
    key = m.filename[: -len(".npy")]
    if dtype.hasobject or dtype.fields is not None or dtype.kind in "OVcMm":
        raise InputFileError(
            f"{where}: array {key!r} has dtype {dtype}, expected plain numbers or strings "
            "(object, structured, complex and time arrays are refused)"
        )
    nbytes = math.prod(int(n) for n in shape) * dtype.itemsize
    if m.file_size != offset + nbytes:
        raise InputFileError(
            f"{where}: array {key!r} declares shape {shape} of {dtype} ({nbytes} bytes) but its "
            f"member holds {m.file_size - offset}, expected the two to agree"
        )
    return ArrayHeader(tuple(int(n) for n in shape), dtype, nbytes)


def check_scene_npz(path: Path, max_bytes: int = MAX_NPZ_BYTES) -> dict[str, ArrayHeader]:
    """The headers of a scene ``.npz`` (see :func:`read_headers`), refused unless they are
    :meth:`~planner.scene.Scene.save`'s layout: depth, K and affordance, optionally color,
    T_world_camera, name and truth_*; depth (H, W) with H * W at most
    :data:`planner.geometry.validation.MAX_PIXELS`, affordance (H, W), color (H, W, 3), K (3, 3),
    T_world_camera (4, 4), all numbers; name one string; truth_* numbers or strings."""
    where = f"scene file {str(path)!r}"
    headers = read_headers(path, max_bytes)
    unknown = sorted(k for k in headers if k not in _ARRAYS and not k.startswith("truth_"))
    if unknown:
        raise InputFileError(
            f"{where}: found unknown array(s) {unknown[:10]}, expected only depth, K, "
            "affordance, color, T_world_camera, name and truth_*"
        )
    missing = [k for k in ("depth", "K", "affordance") if k not in headers]
    if missing:
        raise InputFileError(f"{where}: missing array(s) {missing}, expected depth, K, affordance")
    depth = headers["depth"].shape
    if len(depth) != 2 or math.prod(depth) > MAX_PIXELS:
        raise InputFileError(
            f"{where}: depth has shape {depth}, expected (H, W) with H * W <= {MAX_PIXELS}"
        )
    want: dict[str, tuple[int, ...]] = {"depth": depth, "affordance": depth, "K": (3, 3)}
    if "color" in headers:
        want["color"] = (*depth, 3)
    if "T_world_camera" in headers:
        want["T_world_camera"] = (4, 4)
    for key, shape in want.items():
        h = headers[key]
        if h.shape != shape or h.dtype.kind not in _NUMBERS:
            raise InputFileError(
                f"{where}: {key} has shape {h.shape} of {h.dtype}, expected {shape} of numbers"
            )
    name = headers.get("name")
    if name is not None and (
        name.dtype.kind not in "US" or math.prod(name.shape) > 1 or name.nbytes > 4 * 4096
    ):
        raise InputFileError(
            f"{where}: name has shape {name.shape} of {name.dtype}, expected one string"
        )
    for key, h in headers.items():
        if key.startswith("truth_") and h.dtype.kind not in _NUMBERS + "US":
            raise InputFileError(f"{where}: {key} has dtype {h.dtype}, expected numbers or strings")
    return headers


__all__ = ["MAX_NPZ_BYTES", "ArrayHeader", "check_scene_npz", "read_headers"]
