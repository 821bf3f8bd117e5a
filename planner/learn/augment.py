"""Augmentation of the training bins (:mod:`planner.learn.data`): each bin made to look
like another sensor's view, at the network's working resolution, and cut into batches of
random crops for :mod:`planner.learn.train`.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F  # noqa: N812  (the usual torch spelling)
from scipy import ndimage

from planner.affordance.learned import (
    COLOR_CHANNELS,
    NetConfig,
    features,
    resample_depth,
    working_scale,
)
from planner.learn.data import Sample


def augment(
    s: Sample, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
    """A randomly changed copy of a bin as another sensor might see it: (depth (H, W) metres,
    target (H, W), K (3, 3), colour or None).

    Flips; a tilt of the camera (a depth ramp of up to about 15 deg, as a tilted view adds);
    extra depth noise growing with the square of the distance; dropouts at depth edges; holes
    and speckle of missing readings. Scale and camera-height changes come from the bins'
    camera heights and from :func:`make_batch`'s jittered working scale.
    """
    d = s.depth.copy()
    t = s.target.copy()
    K = s.K.copy()
    c = None if s.color is None else s.color.copy()
    h, w = d.shape
    if rng.random() < 0.5:
        d, t = d[:, ::-1], t[:, ::-1]
        c = None if c is None else c[:, ::-1]
        K[0, 2] = w - 1 - K[0, 2]
    if rng.random() < 0.5:
        d, t = d[::-1], t[::-1]
        c = None if c is None else c[::-1]
        K[1, 2] = h - 1 - K[1, 2]
    d = np.ascontiguousarray(d)
    t = np.ascontiguousarray(t)
    valid = d > 0
    v, u = np.mgrid[0:h, 0:w].astype(np.float32)
    if rng.random() < 0.7:
        a, b = np.clip(rng.normal(0.0, 0.12, size=2), -0.27, 0.27)
        ramp = (a * (u - K[0, 2]) / K[0, 0] + b * (v - K[1, 2]) / K[1, 1]) * d
        d = np.where(valid, d + ramp, 0.0).astype(np.float32)
    if rng.random() < 0.7:
        sigma = rng.uniform(0.0, 1.0) * (0.0004 + 0.0015 * (d / 0.7) ** 2)
        d = np.where(valid, d + rng.normal(size=d.shape).astype(np.float32) * sigma, 0.0)
    if rng.random() < 0.6:
        gy, gx = np.gradient(d)
        edge = (np.hypot(gx, gy) > rng.uniform(0.004, 0.012)) & valid
        grow = int(rng.integers(0, 3))
        if grow:
            edge = ndimage.binary_dilation(edge, iterations=grow)
        d[edge & (rng.random(d.shape) < rng.uniform(0.2, 0.8))] = 0.0
    for _ in range(int(rng.poisson(3.0))):
        cy, cx = rng.uniform(0, h), rng.uniform(0, w)
        ry, rx = rng.uniform(1.5, 0.08 * h, size=2)
        d[((v - cy) / ry) ** 2 + ((u - cx) / rx) ** 2 <= 1.0] = 0.0
    if rng.random() < 0.5:
        d[rng.random(d.shape) < rng.uniform(0.0, 0.01)] = 0.0
    d = np.clip(d, 0.0, None).astype(np.float32)
    return d, t, K, c


Example = tuple[torch.Tensor, torch.Tensor, torch.Tensor]
"""Features (1, C, h, w), target (1, 1, h, w) and loss mask (1, 1, h, w) of one bin at its
working resolution."""


def working_example(
    s: Sample, rng: np.random.Generator, config: NetConfig, augmented: bool = True
) -> Example:
    """One bin (augmented unless told otherwise) at its working resolution, the scale
    jittered by up to a factor 1.35 either way when augmented; the mask marks readings."""
    if augmented:
        d, t, K, c = augment(s, rng)
        jitter = float(np.exp(rng.uniform(-0.3, 0.3)))
    else:
        d, t, K, c, jitter = s.depth, s.target, s.K, s.color, 1.0
    h, w = d.shape
    sc = float(np.clip(working_scale(d, K, config) * jitter, config.min_scale, 4.0))
    size = (max(8, round(h * sc)), max(8, round(w * sc)))
    dw = resample_depth(torch.from_numpy(d)[None, None], size)
    mode = "area" if size[0] <= h else "bilinear"
    tw = F.interpolate(torch.from_numpy(t)[None, None], size=size, mode=mode)
    fx = torch.tensor([float(K[0, 0]) * size[1] / w], dtype=torch.float32)
    cw = None
    if config.use_color and c is not None and (not augmented or rng.random() < 0.8):
        ct = torch.from_numpy(np.ascontiguousarray(c)).permute(2, 0, 1)[None].float()
        cw = F.interpolate(ct / 255.0, size=size, mode="area")
    x = features(dw, fx, cw)
    if config.use_color and cw is None:
        x = torch.cat([x, torch.zeros((1, COLOR_CHANNELS, *size))], dim=1)
    return x, tw, (dw > 0).float()


def random_crops(
    examples: list[Example], rng: np.random.Generator, batch: int, crop: int
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``batch`` random crop x crop windows of random examples (small ones zero-padded, mask
    0 there): features (B, C, crop, crop), targets and masks (B, 1, crop, crop). The features
    were computed on the whole bin, so a crop's pooled context is the bin's."""
    xs, ys, ms = [], [], []
    for _ in range(batch):
        x, y, m = examples[int(rng.integers(len(examples)))]
        ph, pw = max(0, crop - x.shape[-2]), max(0, crop - x.shape[-1])
        x, y, m = (F.pad(a, (0, pw, 0, ph)) for a in (x, y, m))
        y0 = int(rng.integers(0, x.shape[-2] - crop + 1))
        x0 = int(rng.integers(0, x.shape[-1] - crop + 1))
        sl = (..., slice(y0, y0 + crop), slice(x0, x0 + crop))
        if rng.random() < 0.5:
            # A transposed crop: objects lie in every direction (normals' x and y swap too).
            xt = x[sl].transpose(-1, -2)
            xt = xt[:, [0, 1, 2, 4, 3, *range(5, xt.shape[1])]]
            xs.append(xt)
            ys.append(y[sl].transpose(-1, -2))
            ms.append(m[sl].transpose(-1, -2))
        else:
            xs.append(x[sl])
            ys.append(y[sl])
            ms.append(m[sl])
    return torch.cat(xs), torch.cat(ys), torch.cat(ms)


def make_batch(
    samples: list[Sample],
    rng: np.random.Generator,
    config: NetConfig,
    batch: int = 8,
    crop: int = 128,
    augmented: bool = True,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """A batch of one crop from each of ``batch`` freshly augmented random bins."""
    picks = [samples[int(rng.integers(len(samples)))] for _ in range(batch)]
    examples = [working_example(s, rng, config, augmented) for s in picks]
    return random_crops(examples, rng, batch, crop)


def make_pool(
    samples: list[Sample], rng: np.random.Generator, config: NetConfig, size: int
) -> list[Example]:
    """``size`` augmented working examples of bins drawn without replacement (with it when
    there are fewer bins)."""
    idx = rng.choice(len(samples), size=size, replace=size > len(samples))
    return [working_example(samples[int(i)], rng, config) for i in idx]
