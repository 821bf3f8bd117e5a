"""Learned suction affordance: a compact U-Net that predicts the seal quality from depth.

For a camera without ground truth the analytic estimate (:mod:`planner.affordance.analytic`) is the
only other map, and it is strict on curved objects. This network is trained on generated bins
(:mod:`planner.learn.train`) against their physically based ground-truth seal maps, with
augmentations for real sensors, and runs on the CPU in the time budget of a pick.

Scale. The seal depends on metric geometry at the cup's size, so every image is first
resampled so that the cup's radius at the scene's median depth spans ``NetConfig.cup_px``
pixels (the *working resolution*): a 640x480 frame from 0.55 m and a 320x240 frame from 0.8 m
reach the network alike, and the cost of inference follows the scene, not the sensor. The
network is fully convolutional; the working image is padded to a multiple of its stride.

Inputs per working pixel (:func:`features`): the reading mask; the depth minus its masked local
mean over blocks of 4 and 16 cup radii, centimetres; image-space unit normals from
central differences of the lightly smoothed depth (with the metric pixel pitch z / fx); the
height above the far end of the scene (97th percentile reading, the tote floor); and,
for a model trained with colour, RGB in [-0.5, 0.5] and a flag that colour is there.

This is core code: it never imports the simulation (:mod:`planner.sim`).
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F  # noqa: N812  (the usual torch spelling)
from torch import nn

from planner.errors import InputFileError, SceneError
from planner.geometry.validation import validate_color, validate_depth, validate_intrinsics
from static import static_path

MODEL_FORMAT = "multicup-affordance-net"
MODEL_VERSION = 1
DEFAULT_MODEL_PATH = static_path("models", "affordance_net.pt")
"""The model shipped with the package (see docs/affordance-model-card.md)."""

DEPTH_CHANNELS = 7
COLOR_CHANNELS = 4


@dataclass(frozen=True)
class NetConfig:
    """Architecture and input scaling of a model.

    Attributes:
        channels: feature channels per U-Net level, finest first (the stride is
            2 ** (len(channels) - 1)).
        use_color: whether the model takes colour (RGB plus a has-colour flag).
        cup_px: the cup radius, pixels at the working resolution.
        cup_radius: metres; the cup the targets were computed for.
        min_scale, max_scale: bounds of the resampling factor to the working resolution.
    """

    channels: tuple[int, ...] = (8, 16, 24, 32)
    use_color: bool = False
    cup_px: float = 4.0
    cup_radius: float = 0.01
    min_scale: float = 0.1
    max_scale: float = 2.0

    @property
    def stride(self) -> int:
        return int(2 ** (len(self.channels) - 1))

    @property
    def in_channels(self) -> int:
        return DEPTH_CHANNELS + (COLOR_CHANNELS if self.use_color else 0)


def _block(c_in: int, c_out: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(c_in, c_out, 3, padding=1),
        nn.ReLU(inplace=True),
        nn.Conv2d(c_out, c_out, 3, padding=1),
        nn.ReLU(inplace=True),
    )


class AffordanceNet(nn.Module):
    """U-Net: (B, in_channels, h, w) features -> (B, 1, h, w) seal logits; h and w multiples
    of ``config.stride``."""

    def __init__(self, config: NetConfig) -> None:
        super().__init__()
        ch = config.channels
        self.enc = nn.ModuleList(
            [_block(config.in_channels if i == 0 else ch[i - 1], c) for i, c in enumerate(ch)]
        )
        self.up = nn.ModuleList(
            [nn.ConvTranspose2d(ch[i + 1], ch[i], 2, stride=2) for i in range(len(ch) - 1)]
        )
        self.dec = nn.ModuleList([_block(2 * ch[i], ch[i]) for i in range(len(ch) - 1)])
        self.head = nn.Conv2d(ch[0], 1, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        skips = []
        for i, enc in enumerate(self.enc):
            x = enc(x if i == 0 else F.max_pool2d(x, 2))
            skips.append(x)
        x = skips.pop()
        for i in reversed(range(len(self.dec))):
            x = self.dec[i](torch.cat([self.up[i](x), skips[i]], dim=1))
        out: torch.Tensor = self.head(x)
        return out


def _masked_pool_up(z: torch.Tensor, valid: torch.Tensor, k: int) -> torch.Tensor:
    """Masked mean of ``z`` over k x k blocks, bilinearly back to z's size; blocks without a
    reading take the image's mean reading."""
    h, w = z.shape[-2:]
    k = max(1, min(k, h, w))
    s = F.avg_pool2d(z * valid, k, k, ceil_mode=True)
    n = F.avg_pool2d(valid, k, k, ceil_mode=True)
    total = (z * valid).sum(dim=(-2, -1), keepdim=True) / valid.sum(
        dim=(-2, -1), keepdim=True
    ).clamp_min(1.0)
    mean = torch.where(n > 1e-6, s / n.clamp_min(1e-6), total)
    return F.interpolate(mean, size=(h, w), mode="bilinear", align_corners=False)


def _far_depth(depth: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """The 97th percentile of the readings of one (1, h, w) image (a subsample), metres."""
    z = depth[valid > 0][::7]
    return torch.quantile(z, 0.97) if z.numel() else depth.new_tensor(0.0)


def features(
    depth: torch.Tensor, fx: torch.Tensor, color: torch.Tensor | None = None
) -> torch.Tensor:
    """Network inputs at the working resolution.

    Args:
        depth: (B, 1, h, w) metres, 0 = no reading.
        fx: (B,) focal length at the working resolution, pixels.
        color: optional (B, 3, h, w) RGB in [0, 1] (a colour model; None: absent).

    Returns:
        (B, 7, h, w), or (B, 11, h, w) when ``color`` is given: valid, depth minus local mean
        (blocks of 4 and 16 cup radii, centimetres / 5), normals (3), height above the 97th
        percentile reading (decimetres, at most 3), [RGB - 0.5, has-colour flag].
    """
    valid = (depth > 0).to(depth.dtype)
    coarse = _masked_pool_up(depth, valid, 16)
    z = torch.where(valid > 0, depth, coarse)
    rel_fine = ((z - coarse) * 20.0).clamp(-3.0, 3.0)
    rel_coarse = ((z - _masked_pool_up(depth, valid, 64)) * 20.0).clamp(-3.0, 3.0)
    # A 3x3 masked mean before differencing: single-pixel noise is not what the lip feels.
    zs = F.avg_pool2d(z * valid, 3, 1, 1) / F.avg_pool2d(valid, 3, 1, 1).clamp_min(1e-6)
    zs = torch.where(valid > 0, zs, z)
    zp = F.pad(zs, (1, 1, 1, 1), mode="replicate")
    pitch = (zs / fx.view(-1, 1, 1, 1)).clamp_min(1e-6)
    gx = (zp[..., 1:-1, 2:] - zp[..., 1:-1, :-2]) / (2 * pitch)
    gy = (zp[..., 2:, 1:-1] - zp[..., :-2, 1:-1]) / (2 * pitch)
    n = torch.cat([-gx, -gy, torch.ones_like(gx)], dim=1)
    n = n * (torch.rsqrt((n * n).sum(dim=1, keepdim=True)) * valid)
    # Height above the far end of the scene (the tote floor, or beyond it): a floor patch
    # between objects is as flat as a lid, and only its height tells them apart.
    far = torch.stack([_far_depth(d, v) for d, v in zip(depth, valid, strict=True)])
    height = ((far.view(-1, 1, 1, 1) - z) * 10.0).clamp(0.0, 3.0) * valid
    parts = [valid, rel_fine, rel_coarse, n, height]
    if color is not None:
        parts += [color - 0.5, torch.ones_like(valid)]
    return torch.cat(parts, dim=1)


def working_scale(depth: np.ndarray, K: np.ndarray, config: NetConfig) -> float:
    """The resampling factor that makes the cup radius ``config.cup_px`` pixels at the median
    reading of ``depth`` (H, W) metres, clipped to the config's bounds."""
    sub = depth[::4, ::4]
    z = sub[sub > 0]
    if z.size == 0:
        z = depth[depth > 0]
    z_med = float(np.median(z)) if z.size else 1.0
    r_px = config.cup_radius * float(K[0, 0]) / max(z_med, 1e-6)
    return float(np.clip(config.cup_px / max(r_px, 1e-6), config.min_scale, config.max_scale))


def resample_depth(depth: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """(B, 1, H, W) metres -> (B, 1, h, w): the mean of the readings under each output pixel
    (area resampling, holes ignored); 0 where fewer than half of them are readings."""
    valid = (depth > 0).to(depth.dtype)
    if tuple(depth.shape[-2:]) == size:
        return depth
    mode = "area" if size[0] <= depth.shape[-2] else "bilinear"
    kw: dict[str, Any] = {} if mode == "area" else {"align_corners": False}
    s = F.interpolate(depth * valid, size=size, mode=mode, **kw)
    n = F.interpolate(valid, size=size, mode=mode, **kw)
    return torch.where(n >= 0.5, s / n.clamp_min(1e-6), torch.zeros_like(s))


def _pad_to(x: torch.Tensor, stride: int) -> torch.Tensor:
    h, w = x.shape[-2:]
    return F.pad(x, (0, (-w) % stride, 0, (-h) % stride))


@dataclass(frozen=True)
class AffordanceModel:
    """A loaded model: the network (eval mode), its config, where it came from, and what its
    file says about its training (seeds, steps, data, metrics)."""

    net: AffordanceNet
    config: NetConfig
    path: str = ""
    info: dict[str, Any] = field(default_factory=dict)

    def predict(
        self,
        depth: np.ndarray,
        K: np.ndarray,
        color: np.ndarray | None = None,
        mask: np.ndarray | None = None,
    ) -> np.ndarray:
        """Seal affordance (H, W) float32 in [0, 1] of ``depth`` (H, W) metres (0 = no
        reading) with intrinsics ``K`` (3, 3) and optional ``color`` (H, W, 3) uint8; 0 where
        there is no reading and, when ``mask`` (H, W) bool is given (e.g. the objects found by
        background subtraction), outside it."""
        d = validate_depth(depth)
        k = validate_intrinsics(K)
        c = validate_color(color, d.shape) if color is not None else None
        h, w = d.shape
        out = np.zeros((h, w), dtype=np.float32)
        if not (d > 0).any():
            return out
        s = working_scale(d, k, self.config)
        size = (max(8, round(h * s)), max(8, round(w * s)))
        with torch.inference_mode():
            dw = resample_depth(torch.from_numpy(d)[None, None], size)
            cw = None
            if self.config.use_color and c is not None:
                ct = torch.from_numpy(np.ascontiguousarray(c)).permute(2, 0, 1)[None].float()
                cw = F.interpolate(ct / 255.0, size=size, mode="area")
            fx = torch.tensor([float(k[0, 0]) * size[1] / w], dtype=torch.float32)
            x = features(dw, fx, cw)
            if self.config.use_color and cw is None:
                # A colour model on a depth-only scene: colour channels and flag zero.
                x = torch.cat([x, torch.zeros((1, COLOR_CHANNELS, *size))], dim=1)
            logits = self.net(_pad_to(x, self.config.stride))[..., : size[0], : size[1]]
            prob = torch.sigmoid(logits) * (dw > 0)
            full = F.interpolate(prob, size=(h, w), mode="bilinear", align_corners=False)
        out[:] = full[0, 0].numpy()
        out[d <= 0] = 0.0
        if mask is not None:
            out[~np.asarray(mask, dtype=bool)] = 0.0
        return np.clip(out, 0.0, 1.0)


def model_payload(net: AffordanceNet, config: NetConfig, info: dict[str, Any]) -> dict[str, Any]:
    """What a model file holds: a dict of plain values and tensors (safe to load with
    ``weights_only``)."""
    cfg = asdict(config)
    cfg["channels"] = list(config.channels)
    return {
        "format": MODEL_FORMAT,
        "version": MODEL_VERSION,
        "config": cfg,
        "state_dict": {k: v.detach().clone() for k, v in net.state_dict().items()},
        "info": info,
    }


def save_model(
    path: str | Path, net: AffordanceNet, config: NetConfig, info: dict[str, Any]
) -> None:
    """Write a model file (see :func:`load_model`)."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_name(p.name + ".tmp")
    torch.save(model_payload(net, config, info), tmp)
    tmp.replace(p)


def read_torch_file(path: Path, unreadable: Callable[[Exception], str]) -> Any:
    """The contents of the torch file ``path``, on the CPU, tensors and plain containers only
    (``weights_only``: a pickle of arbitrary objects is refused, never run). Raises
    :class:`InputFileError` with the message ``unreadable(exc)`` when it cannot be read."""
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:
        raise InputFileError(unreadable(exc)) from exc


def load_model(path: str | Path) -> AffordanceModel:
    """A model file written by :func:`save_model` (``multicup affordance train``).

    Raises :class:`InputFileError` naming the file and what is wrong with it: missing, not a
    readable torch file, not a multicup affordance model, a version this code does not know,
    or weights that do not fit the architecture its config describes.
    """
    p = Path(path)
    where = f"affordance model {str(p)!r}"
    if not p.is_file():
        raise InputFileError(
            f"{where}: not found, expected a file written by 'multicup affordance train'"
        )
    # A truncated zip, a pickle of arbitrary objects, a text file: all "not readable".
    payload = read_torch_file(
        p,
        lambda exc: (
            f"{where}: not a readable model file ({type(exc).__name__}: {str(exc)[:200]}), "
            "expected a file written by 'multicup affordance train'"
        ),
    )
    if not isinstance(payload, dict) or payload.get("format") != MODEL_FORMAT:
        found = payload.get("format") if isinstance(payload, dict) else type(payload).__name__
        raise InputFileError(
            f"{where}: found format {found!r}, expected {MODEL_FORMAT!r} (a torch file, but "
            "not a multicup affordance model)"
        )
    if payload.get("version") != MODEL_VERSION:
        raise InputFileError(
            f"{where}: found version {payload.get('version')!r}, expected {MODEL_VERSION}; "
            "retrain it with 'multicup affordance train'"
        )
    try:
        raw = dict(payload["config"])
        raw["channels"] = tuple(int(c) for c in raw["channels"])
        config = NetConfig(**raw)
        if not config.channels or min(config.channels) < 1:
            raise ValueError(f"channels {config.channels}")
        net = AffordanceNet(config)
        net.load_state_dict(payload["state_dict"])
    except Exception as exc:
        raise InputFileError(
            f"{where}: config or weights do not fit ({type(exc).__name__}: "
            f"{str(exc)[:300]}), expected the architecture the file's config describes"
        ) from exc
    net.eval()
    info = payload.get("info") if isinstance(payload.get("info"), dict) else {}
    return AffordanceModel(net, config, str(p), dict(info or {}))


@functools.lru_cache(maxsize=4)
def _cached(path: str, mtime: float) -> AffordanceModel:
    return load_model(path)


def get_model(model: AffordanceModel | str | Path | None = None) -> AffordanceModel:
    """``model`` itself, the model file at a path (loaded once while the file is unchanged), or
    the shipped default for None."""
    if isinstance(model, AffordanceModel):
        return model
    p = Path(model) if model is not None else DEFAULT_MODEL_PATH
    if not p.is_file():
        load_model(p)  # raises the file's error
    return _cached(str(p.resolve()), p.stat().st_mtime)


def default_model() -> AffordanceModel:
    """The shipped model (``static/models/affordance_net.pt``), loaded once."""
    return get_model(None)


def learned_affordance(
    depth: np.ndarray,
    K: np.ndarray,
    color: np.ndarray | None = None,
    model: AffordanceModel | str | Path | None = None,
    mask: np.ndarray | None = None,
) -> np.ndarray:
    """Seal affordance (H, W) float32 in [0, 1] predicted from ``depth`` (H, W) metres
    (0 = no reading) with intrinsics ``K`` (3, 3); ``color`` (H, W, 3) uint8 is used by models
    trained with colour and ignored otherwise. ``model``: a loaded model, a model file, or
    None for the shipped default. ``mask`` (H, W) bool, optional: 0 outside it."""
    return get_model(model).predict(depth, K, color, mask)


LEARNED_PREFIX = "learned"


def parse_learned(value: str) -> str | None:
    """``learned`` -> None (the default model), ``learned:FILE`` -> FILE; anything else is a
    :class:`SceneError`."""
    if value == LEARNED_PREFIX:
        return None
    if value.startswith(LEARNED_PREFIX + ":") and len(value) > len(LEARNED_PREFIX) + 1:
        return value[len(LEARNED_PREFIX) + 1 :]
    raise SceneError(f"affordance: found {value!r}, expected 'learned' or 'learned:FILE'")


__all__ = [
    "DEFAULT_MODEL_PATH",
    "AffordanceModel",
    "AffordanceNet",
    "NetConfig",
    "default_model",
    "features",
    "get_model",
    "learned_affordance",
    "load_model",
    "parse_learned",
    "save_model",
]
