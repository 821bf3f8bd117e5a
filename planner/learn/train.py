"""Training the learned suction affordance (:mod:`planner.affordance.learned`) on generated bins.

Targets are the physically based ground-truth seal maps the bins carry (``truth_affordance``,
:mod:`planner.sim.lip_seal`): a compliant 10 mm cup on the TRUE surface, on one object; inputs
are the bins' measured depth, made to look like many real sensors by augmentation. The data set
is :mod:`planner.learn.data`, the augmentation :mod:`planner.learn.augment`; this
module is the loop: losses, checkpoints that resume, and the model file.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F  # noqa: N812  (the usual torch spelling)
from tqdm import tqdm

from planner.affordance.learned import AffordanceNet, NetConfig, read_torch_file, save_model
from planner.errors import InputFileError
from planner.learn.augment import (
    Example,
    augment,
    make_batch,
    make_pool,
    random_crops,
    working_example,
)
from planner.learn.data import (
    TRAIN_SETS,
    Sample,
    generate_training_bins,
    load_samples,
    tilted_pose,
    tilted_view,
)

__all__ = [
    "TRAIN_SETS",
    "Example",
    "Sample",
    "TrainConfig",
    "TrainResult",
    "augment",
    "checkpoint_path",
    "cmd_train",
    "generate_training_bins",
    "load_samples",
    "make_batch",
    "make_pool",
    "masked_bce",
    "random_crops",
    "tilted_pose",
    "tilted_view",
    "train",
    "working_example",
]


def masked_bce(logits: torch.Tensor, target: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Binary cross-entropy against the soft seal targets, averaged over the mask's pixels."""
    loss = F.binary_cross_entropy_with_logits(logits, target, reduction="none")
    return (loss * mask).sum() / mask.sum().clamp_min(1.0)


@dataclass(frozen=True)
class TrainConfig:
    """Settings of a training run; a checkpoint resumes only under the same settings."""

    steps: int = 1500
    batch: int = 6
    crop: int = 112
    pool: int = 96
    """Augmented bins prepared at once; each step crops from them."""
    pool_every: int = 150
    """Steps between fresh pools (augmenting a bin costs as much as a training step)."""
    tilted_views: int = 1
    """Re-renderings of each bin from a tilted camera (:func:`tilted_view`) added to the data."""
    targets: str = "seal"
    """What the model learns (planner.learn.data.TARGETS): the seal map, or "suction",
    SuctionNet-1Billion's seal x wrench score."""
    lr: float = 2e-3
    weight_decay: float = 1e-5
    seed: int = 0
    checkpoint_every: int = 100


@dataclass(frozen=True)
class TrainResult:
    """A finished run: the model file, steps, the mean loss of the last 100 steps, the
    seconds spent training in this and any earlier (interrupted) runs, and whether it resumed
    from a checkpoint."""

    path: Path
    steps: int
    final_loss: float
    seconds: float
    resumed_from: int


def _lr(cfg: TrainConfig, step: int) -> float:
    # Short warm-up, then cosine: stateless in the step, so a resumed run follows the same curve.
    warm = min(1.0, (step + 1) / 100)
    return cfg.lr * warm * 0.5 * (1 + math.cos(math.pi * min(step / max(cfg.steps, 1), 1.0)))


def checkpoint_path(out: str | Path) -> Path:
    """Where a run writing ``out`` keeps its checkpoint."""
    p = Path(out)
    return p.with_name(p.name + ".ckpt")


def train(
    bins: str | Path | list[Sample],
    out: str | Path,
    cfg: TrainConfig | None = None,
    net_config: NetConfig | None = None,
    progress: bool = True,
    threads: int | None = 2,
) -> TrainResult:
    """Train a model on the bins in ``bins`` (a folder or loaded samples) and write it to
    ``out``. Batches are drawn from a generator seeded by (seed, step) and the weights from
    ``seed``, so a run is reproducible; every ``checkpoint_every`` steps the state goes to
    ``out``.ckpt, and a later call with the same settings resumes from there."""
    cfg = cfg or TrainConfig()
    net_config = net_config or NetConfig()
    before = torch.get_num_threads()
    if threads:
        torch.set_num_threads(threads)
    try:
        return _train(bins, out, cfg, net_config, progress)
    finally:
        torch.set_num_threads(before)


def _train(
    bins: str | Path | list[Sample],
    out: str | Path,
    cfg: TrainConfig,
    net_config: NetConfig,
    progress: bool,
) -> TrainResult:
    samples = bins if isinstance(bins, list) else load_samples(bins, cfg.tilted_views, cfg.targets)
    torch.manual_seed(cfg.seed)
    net = AffordanceNet(net_config)
    opt = torch.optim.AdamW(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    ckpt = checkpoint_path(out)
    settings = {
        "train": asdict(cfg),
        "net": {**asdict(net_config), "channels": list(net_config.channels)},
    }
    start, spent, losses = 0, 0.0, []
    if ckpt.is_file():
        state = read_torch_file(
            ckpt,
            lambda exc: (
                f"checkpoint {str(ckpt)!r}: unreadable ({type(exc).__name__}); delete it to "
                "start afresh"
            ),
        )
        if state.get("settings") != settings:
            raise InputFileError(
                f"checkpoint {str(ckpt)!r}: found a run with settings {state.get('settings')}, "
                f"expected {settings}; delete it to start afresh or rerun with those settings"
            )
        net.load_state_dict(state["net"])
        opt.load_state_dict(state["opt"])
        start, spent, losses = int(state["step"]), float(state["seconds"]), list(state["losses"])
    resumed_from = start
    net.train()
    t0 = time.perf_counter()

    def save_checkpoint(step: int) -> None:
        tmp = ckpt.with_name(ckpt.name + ".tmp")
        torch.save(
            {
                "settings": settings,
                "net": net.state_dict(),
                "opt": opt.state_dict(),
                "step": step,
                "seconds": spent + time.perf_counter() - t0,
                "losses": losses,
            },
            tmp,
        )
        tmp.replace(ckpt)

    bar = tqdm(
        range(start, cfg.steps),
        desc="train affordance",
        unit="step",
        initial=start,
        total=cfg.steps,
        disable=not progress,
    )
    pool: list[Example] = []
    pool_id = -1
    for step in bar:
        if step // cfg.pool_every != pool_id:
            pool_id = step // cfg.pool_every
            pool = make_pool(
                samples, np.random.default_rng([cfg.seed, pool_id, 1]), net_config, cfg.pool
            )
        rng = np.random.default_rng([cfg.seed, step])
        x, y, m = random_crops(pool, rng, cfg.batch, cfg.crop)
        for g in opt.param_groups:
            g["lr"] = _lr(cfg, step)
        loss = masked_bce(net(x), y, m)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
        if step % 10 == 0:
            bar.set_postfix(loss=f"{np.mean(losses[-100:]):.4f}")
        if (step + 1) % cfg.checkpoint_every == 0 or step + 1 == cfg.steps:
            save_checkpoint(step + 1)
    seconds = spent + time.perf_counter() - t0
    final = float(np.mean(losses[-100:])) if losses else math.nan
    names = [s.name for s in samples]
    info = {
        "trained_on": len(samples),
        "tilted_views": cfg.tilted_views,
        "targets": cfg.targets,
        "sets": {
            k: sum(n.startswith(k) for n in names) for k in sorted({n.split("-")[0] for n in names})
        },
        "first_bin": names[0] if names else "",
        "last_bin": names[-1] if names else "",
        "steps": cfg.steps,
        "batch": cfg.batch,
        "crop": cfg.crop,
        "seed": cfg.seed,
        "lr": cfg.lr,
        "train_seconds": round(float(seconds), 1),
        "final_loss": round(float(final), 5),
        "torch": str(torch.__version__),
    }
    net.eval()
    save_model(out, net, net_config, info)
    ckpt.unlink(missing_ok=True)
    return TrainResult(Path(out), cfg.steps, final, seconds, resumed_from)


def cmd_train(args: Any) -> int:
    """``multicup affordance train``: optionally generate the bins, then train (resuming from
    the checkpoint beside ``--out`` when one is there)."""
    if args.generate:
        generate_training_bins(args.bins, args.generate, seed=args.data_seed)
    # The flags of the same names; the rest of TrainConfig keeps its defaults.
    flags = ("steps", "batch", "crop", "lr", "seed", "tilted_views", "targets")
    cfg = TrainConfig(**{name: getattr(args, name) for name in flags})
    r = train(args.bins, args.out, cfg, threads=args.threads)
    resumed = f", resumed at step {r.resumed_from}" if r.resumed_from else ""
    print(
        f"wrote {r.path} ({r.path.stat().st_size / 1e6:.2f} MB): {r.steps} steps, final loss "
        f"{r.final_loss:.4f}, {r.seconds / 60:.1f} min of training{resumed}"
    )
    return 0
