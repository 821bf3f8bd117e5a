"""Depth frames on the wire: a compact binary encoding that a real camera driver can publish.

One frame is one Zenoh payload::

    b"MCF1" | header length (uint32, little endian) | header (UTF-8 JSON) | field blobs

The header is ``{"v": 1, "type": "depth_frame", "frame_id": str, "ts": Unix seconds, "cell":
str, "scene": str, "width": W, "height": H, "K": 3x3 intrinsics (pixels; pixel u's centre at
u), "T_world_camera": 4x4 or null, "fields": [...]}``. Each field is ``{"name", "dtype",
"scale", "channels", "nbytes"}`` and its blob follows in the order listed, row-major (H, W) or
(H, W, channels): ``depth`` (required: ``"<u2"`` with scale metres per count, e.g. 0.0001 for
0.1 mm, or ``"<f4"`` metres with scale 1; 0 = no reading), ``affordance`` (optional: ``"u1"``
with scale 1/255, or ``"<f4"``), ``color`` (optional: ``"u1"``, 3 channels, RGB).

:func:`decode_frame` checks every length, type and range and raises :class:`FrameError`
saying what was wrong; it never reads past the payload.
"""

from __future__ import annotations

import json
import math
import struct
import time
import uuid
from dataclasses import dataclass
from typing import Any

import numpy as np

from robot_bridge.errors import MessageError

MAGIC = b"MCF1"
MAX_HEADER_BYTES = 16384
MAX_PIXELS = 4096 * 3072
DEPTH_DTYPES = ("<u2", "<f4")
AFFORDANCE_DTYPES = ("u1", "<f4")


class FrameError(MessageError):
    """A depth frame is malformed: bad magic, header, field list, sizes or values."""


@dataclass(frozen=True)
class DepthFrame:
    """One camera frame.

    Attributes:
        frame_id: unique id (the cell's, increasing in time).
        ts: Unix seconds of the capture.
        depth: (H, W) float32 metres, 0 = no reading.
        K: (3, 3) float64 pinhole intrinsics, pixels.
        affordance: (H, W) float32 in [0, 1], or None.
        color: (H, W, 3) uint8 RGB, or None.
        T_world_camera: (4, 4) float64 camera pose in the world, or None.
        cell, scene: names, for display and records.
    """

    frame_id: str
    ts: float
    depth: np.ndarray
    K: np.ndarray
    affordance: np.ndarray | None = None
    color: np.ndarray | None = None
    T_world_camera: np.ndarray | None = None
    cell: str = ""
    scene: str = ""

    @property
    def age_s(self) -> float:
        return time.time() - self.ts


def new_frame_id() -> str:
    """Sortable by time: nanoseconds since the epoch, then a random suffix."""
    return f"{time.time_ns():020d}-{uuid.uuid4().hex[:6]}"


def encode_frame(frame: DepthFrame, depth_scale: float = 0.0001) -> bytes:
    """The wire bytes of ``frame``: depth as uint16 counts of ``depth_scale`` metres (0.1 mm by
    default; ``depth_scale=0`` keeps float32), affordance as uint8, colour as RGB uint8."""
    depth = np.asarray(frame.depth, dtype=np.float32)
    h, w = depth.shape
    fields: list[dict[str, Any]] = []
    blobs: list[bytes] = []
    if depth_scale > 0:
        counts = np.clip(np.rint(np.nan_to_num(depth, nan=0.0) / depth_scale), 0, 65535)
        blobs.append(counts.astype("<u2").tobytes())
        fields.append({"name": "depth", "dtype": "<u2", "scale": depth_scale, "channels": 1})
    else:
        blobs.append(depth.astype("<f4").tobytes())
        fields.append({"name": "depth", "dtype": "<f4", "scale": 1.0, "channels": 1})
    if frame.affordance is not None:
        a = np.clip(np.nan_to_num(np.asarray(frame.affordance, dtype=np.float32)), 0, 1)
        blobs.append(np.rint(a * 255).astype("u1").tobytes())
        fields.append({"name": "affordance", "dtype": "u1", "scale": 1 / 255, "channels": 1})
    if frame.color is not None:
        blobs.append(np.asarray(frame.color, dtype=np.uint8).reshape(h, w, 3).tobytes())
        fields.append({"name": "color", "dtype": "u1", "scale": 1.0, "channels": 3})
    for f, b in zip(fields, blobs, strict=True):
        f["nbytes"] = len(b)
    header = {
        "v": 1,
        "type": "depth_frame",
        "frame_id": frame.frame_id,
        "ts": frame.ts,
        "cell": frame.cell,
        "scene": frame.scene,
        "width": w,
        "height": h,
        "K": np.asarray(frame.K, dtype=np.float64).tolist(),
        "T_world_camera": None
        if frame.T_world_camera is None
        else np.asarray(frame.T_world_camera, dtype=np.float64).tolist(),
        "fields": fields,
    }
    hb = json.dumps(header, separators=(",", ":"), allow_nan=False).encode()
    return MAGIC + struct.pack("<I", len(hb)) + hb + b"".join(blobs)


def decode_header(raw: bytes) -> dict[str, Any]:
    """The validated JSON header of a frame (cheap: the blobs are not touched)."""
    if len(raw) < 8 or raw[:4] != MAGIC:
        raise FrameError(f"frame: found {bytes(raw[:4])!r}, expected the magic {MAGIC!r}")
    (n,) = struct.unpack("<I", raw[4:8])
    if n > MAX_HEADER_BYTES or 8 + n > len(raw):
        raise FrameError(f"frame header: {n} bytes claimed, {len(raw) - 8} present (max 16 KiB)")
    try:
        h = json.loads(raw[8 : 8 + n].decode("utf-8"))
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:
        raise FrameError(f"frame header: not UTF-8 JSON ({exc})") from exc
    if not isinstance(h, dict):
        raise FrameError("frame header: expected a JSON object")
    if type(h.get("v")) is not int or h["v"] != 1 or h.get("type") != "depth_frame":
        raise FrameError(
            f"frame header: found v={h.get('v')!r} type={h.get('type')!r}, expected v 1 "
            "and type 'depth_frame'"
        )
    fid = h.get("frame_id")
    if not isinstance(fid, str) or not 0 < len(fid) <= 200:
        raise FrameError(f"frame header.frame_id: found {fid!r}, expected a non-empty string")
    ts = h.get("ts")
    if isinstance(ts, bool) or not isinstance(ts, int | float) or not math.isfinite(ts):
        raise FrameError(f"frame header.ts: found {ts!r}, expected Unix seconds")
    w, hh = h.get("width"), h.get("height")
    if type(w) is not int or type(hh) is not int or w < 1 or hh < 1 or w * hh > MAX_PIXELS:
        raise FrameError(
            f"frame header: found {w!r} x {hh!r} pixels, expected positive integers with at "
            f"most {MAX_PIXELS} pixels"
        )
    h["_offset"] = 8 + n
    return h


def _matrix(v: Any, shape: tuple[int, int], where: str) -> np.ndarray:
    try:
        m = np.asarray(v, dtype=np.float64)
    except (TypeError, ValueError, OverflowError) as exc:
        raise FrameError(f"frame header.{where}: not a {shape} matrix of numbers") from exc
    if m.shape != shape or not np.all(np.isfinite(m)):
        raise FrameError(f"frame header.{where}: found shape {m.shape}, expected finite {shape}")
    return m


def decode_frame(raw: bytes) -> DepthFrame:
    """Parse and check one frame; raises :class:`FrameError` saying what was wrong."""
    h = decode_header(raw)
    w, hh, off = h["width"], h["height"], h["_offset"]
    K = _matrix(h.get("K"), (3, 3), "K")
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise FrameError(f"frame header.K: focal lengths {K[0, 0]}, {K[1, 1]}, expected > 0")
    T = None if h.get("T_world_camera") is None else _matrix(h["T_world_camera"], (4, 4), "T")
    fields = h.get("fields")
    if not isinstance(fields, list) or not 1 <= len(fields) <= 8:
        raise FrameError("frame header.fields: expected a list of 1..8 fields")
    arrays: dict[str, np.ndarray] = {}
    for f in fields:
        if not isinstance(f, dict):
            raise FrameError(f"frame header.fields: found {f!r}, expected objects")
        name, dtype, ch = f.get("name"), f.get("dtype"), f.get("channels", 1)
        allowed = {"depth": DEPTH_DTYPES, "affordance": AFFORDANCE_DTYPES, "color": ("u1",)}
        if name not in allowed or dtype not in allowed[name] or name in arrays:
            raise FrameError(
                f"frame field {name!r} with dtype {dtype!r}: expected depth {DEPTH_DTYPES}, "
                f"affordance {AFFORDANCE_DTYPES} or color ('u1'), each once"
            )
        want_ch = 3 if name == "color" else 1
        if ch != want_ch:
            raise FrameError(f"frame field {name}: found {ch!r} channels, expected {want_ch}")
        nbytes = w * hh * ch * np.dtype(dtype).itemsize
        if f.get("nbytes", nbytes) != nbytes or off + nbytes > len(raw):
            raise FrameError(
                f"frame field {name}: {nbytes} bytes expected for {hh}x{w}x{ch} {dtype}, "
                f"{max(0, len(raw) - off)} present"
            )
        scale = f.get("scale", 1.0)
        if isinstance(scale, bool) or not isinstance(scale, int | float):
            raise FrameError(f"frame field {name}.scale: found {scale!r}, expected a number")
        if not (math.isfinite(scale) and scale > 0):
            raise FrameError(f"frame field {name}.scale: found {scale!r}, expected > 0")
        a = np.frombuffer(raw, dtype=dtype, count=w * hh * ch, offset=off)
        off += nbytes
        shape = (hh, w, 3) if name == "color" else (hh, w)
        a = a.reshape(shape)
        arrays[name] = a.copy() if name == "color" else a.astype(np.float32) * np.float32(scale)
    if "depth" not in arrays:
        raise FrameError("frame: no depth field")
    depth = arrays["depth"]
    if not np.all(np.isfinite(depth)) or float(depth.min(initial=0.0)) < 0:
        raise FrameError("frame depth: found negative or non-finite values, expected metres >= 0")
    aff = arrays.get("affordance")
    if aff is not None:
        if not np.all(np.isfinite(aff)):
            raise FrameError("frame affordance: found non-finite values")
        aff = np.clip(aff, 0.0, 1.0)
    return DepthFrame(
        h["frame_id"],
        float(h["ts"]),
        depth,
        K,
        aff,
        arrays.get("color"),
        T,
        str(h.get("cell", ""))[:200],
        str(h.get("scene", ""))[:200],
    )


def frame_from_scene(scene: Any, cell: str = "", frame_id: str | None = None) -> DepthFrame:
    """A frame of a :class:`planner.Scene` (its depth, K, affordance map and colour)."""
    aff = getattr(scene, "affordance", None)
    color = getattr(scene, "color", None)
    return DepthFrame(
        frame_id or new_frame_id(),
        time.time(),
        np.asarray(scene.depth, dtype=np.float32),
        np.asarray(scene.K, dtype=np.float64),
        None if aff is None else np.asarray(aff, dtype=np.float32),
        None if color is None else np.asarray(color, dtype=np.uint8),
        getattr(scene, "T_world_camera", None),
        cell,
        str(getattr(scene, "name", "")),
    )


def scene_from_frame(frame: DepthFrame) -> Any:
    """The :class:`planner.Scene` a planner runs on (analytic affordance when none came)."""
    from planner import Scene

    return Scene.from_arrays(
        frame.depth,
        frame.K,
        frame.affordance if frame.affordance is not None else "analytic",
        color=frame.color,
        T_world_camera=frame.T_world_camera,
        name=frame.scene or frame.frame_id,
    )


def depth_preview(raw: bytes, max_side: int = 320) -> tuple[str, float, np.ndarray, np.ndarray]:
    """A frame's id, capture time, depth and intrinsics, cheaply: the depth blob only (the
    other fields are not touched), every ``s``-th pixel of each row and column so that no side
    exceeds ``max_side``, as uint16 counts of 0.1 mm (0 = no reading), with ``K`` for those
    pixels. Raises :class:`FrameError` for a malformed header or depth field."""
    h = decode_header(raw)
    w, hh, off = h["width"], h["height"], h["_offset"]
    K = _matrix(h.get("K"), (3, 3), "K")
    fields = h.get("fields")
    if not isinstance(fields, list) or not fields or not isinstance(fields[0], dict):
        raise FrameError("frame header.fields: expected a list of fields, depth first")
    for f in fields:
        if not isinstance(f, dict):
            raise FrameError(f"frame header.fields: found {f!r}, expected objects")
        dtype = f.get("dtype")
        name = f.get("name")
        if name == "depth" and dtype in DEPTH_DTYPES:
            break
        ch = f.get("channels", 1)
        if dtype not in ("u1", "<u2", "<f4") or type(ch) is not int or ch not in (1, 3):
            raise FrameError(f"frame field {name!r}: found dtype {dtype!r}, {ch!r} channels")
        off += w * hh * ch * np.dtype(dtype).itemsize
    else:
        raise FrameError("frame: no depth field")
    scale = f.get("scale", 1.0)
    if isinstance(scale, bool) or not isinstance(scale, int | float) or not scale > 0:
        raise FrameError(f"frame field depth.scale: found {scale!r}, expected > 0")
    if off + w * hh * np.dtype(dtype).itemsize > len(raw):
        raise FrameError(f"frame field depth: {w}x{hh} {dtype} do not fit in the payload")
    s = max(1, math.ceil(max(w, hh) / max_side))
    depth = np.frombuffer(raw, dtype=dtype, count=w * hh, offset=off).reshape(hh, w)[::s, ::s]
    if dtype == "<u2" and math.isclose(scale, 0.0001):
        counts = depth.astype(np.uint16)
    else:
        metres = np.nan_to_num(depth.astype(np.float64) * scale, nan=0.0, posinf=0.0)
        counts = np.clip(np.rint(metres / 0.0001), 0, 65535).astype(np.uint16)
    Ks = K.copy()
    Ks[:2, :] /= s
    return h["frame_id"], float(h["ts"]), counts, Ks
