"""Self-supervised MAE training: seeded, resumable, progress bar, optional DistributedDataParallel.

``train_mae(images, ...)`` trains on a uint8 array ``[N, 224, 224]``. It runs unchanged under
``torchrun``: when the environment says ``WORLD_SIZE > 1`` (or a process group is already
initialised) the model is wrapped in ``DistributedDataParallel`` (gloo on CPU, nccl on CUDA),
each rank takes every ``world``-th batch of one shared, seeded permutation per epoch, gradients
are averaged, and only rank 0 writes checkpoints and draws the progress bar.

Determinism: the model is initialised from ``seed``; the data order of epoch ``e`` comes from a
generator seeded with ``(seed, e)`` and the masks from ``(seed, e, rank)``, so a run resumed from
its checkpoint continues exactly as the uninterrupted run would (same ``epochs``).

Checkpoints (``<checkpoint_dir>/mae_checkpoint.pt``) hold only tensors, strings and numbers and
are read with ``torch.load(weights_only=True)``.
"""

from __future__ import annotations

import json
import math
import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
from numpy.typing import NDArray

from drake_us.skills.mae import MaeConfig, MaskedAutoencoder
from drake_us.skills.patches import check_fixed_indices, check_images

CHECKPOINT_NAME = "mae_checkpoint.pt"


class TrainingError(RuntimeError):
    """Training cannot proceed (bad data, incompatible checkpoint, bad settings)."""


@dataclass(frozen=True)
class MaeTrainConfig:
    """Optimisation settings. ``lr`` is the peak AdamW rate after ``warmup_epochs`` of linear
    warm-up, then cosine decay to 0 over the remaining epochs (per step)."""

    epochs: int = 8
    batch_size: int = 64
    lr: float = 1e-3
    weight_decay: float = 0.05
    warmup_epochs: float = 1.0
    seed: int = 0

    def __post_init__(self) -> None:
        if self.epochs < 1 or self.batch_size < 1:
            raise TrainingError(f"epochs and batch_size must be >= 1, got {self.epochs}, "
                                f"{self.batch_size}")
        if not self.lr > 0 or self.weight_decay < 0 or self.warmup_epochs < 0:
            raise TrainingError("lr must be > 0; weight_decay, warmup_epochs >= 0")

    def to_dict(self) -> dict:
        return asdict(self)


def _seed_of(*parts: int) -> int:
    h = 1469598103934665603
    for p in parts:  # FNV-1a over the parts: distinct, stable seeds per (seed, epoch, rank)
        h = ((h ^ (int(p) & 0xFFFFFFFF)) * 1099511628211) % (1 << 63)
    return h


def distributed_context(device: str = "cpu") -> tuple[int, int]:
    """``(rank, world_size)``; initialises the default process group from the ``torchrun``
    environment (``WORLD_SIZE``, ``RANK``, ``MASTER_ADDR``, ``MASTER_PORT``) when needed."""
    if not dist.is_available():
        return 0, 1
    if dist.is_initialized():
        return dist.get_rank(), dist.get_world_size()
    if int(os.environ.get("WORLD_SIZE", "1")) > 1:
        dist.init_process_group(backend="nccl" if device.startswith("cuda") else "gloo")
        return dist.get_rank(), dist.get_world_size()
    return 0, 1


def _lr_at(step: int, total: int, warmup: int, peak: float) -> float:
    if warmup > 0 and step < warmup:
        return peak * (step + 1) / warmup
    t = (step - warmup) / max(1, total - warmup)
    return peak * 0.5 * (1.0 + math.cos(math.pi * min(1.0, t)))


def _save_atomic(obj: dict, path: Path) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(obj, tmp)
    os.replace(tmp, path)


def load_checkpoint(path: Path) -> dict:
    """Read a training checkpoint without unpickling code (``weights_only=True``)."""
    try:
        ck = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001 - any failure is a bad file for the user
        raise TrainingError(f"{path}: not a readable weights-only checkpoint ({e})") from e
    for key in ("model", "optimizer", "epoch", "mae_config", "train_config", "history"):
        if key not in ck:
            raise TrainingError(f"{path}: checkpoint lacks {key!r}")
    return ck


def train_mae(images: NDArray[np.uint8], config: MaeConfig | None = None,
              train: MaeTrainConfig | None = None, checkpoint_dir: str | Path | None = None,
              resume: bool = True, progress: bool = True, device: str = "cpu",
              targets: NDArray | None = None, fixed_indices: NDArray | None = None
              ) -> tuple[MaskedAutoencoder, list[float]]:
    """Train an MAE on ``images [N, 224, 224]`` uint8; returns ``(model in eval mode, history)``.

    ``history`` holds the mean training loss of each epoch (all ranks averaged): the
    masked-patch loss, plus ``aux_weight`` times the auxiliary loss when the config has one.
    ``targets [N, 10]`` (standardised ``w`` of each image) and ``fixed_indices`` (the inference
    patch set) are needed when ``config.aux_weight > 0`` or ``config.train_mask == "fixed"``.
    With ``checkpoint_dir``, a checkpoint is written after every epoch and, if ``resume`` and
    one exists for the same configuration, training continues from it.
    """

    config = config or MaeConfig()
    train = train or MaeTrainConfig()
    imgs = check_images(images)
    fixed_t = None
    if config.aux_weight > 0 or config.train_mask == "fixed":
        if fixed_indices is None:
            raise TrainingError("aux_weight > 0 or train_mask='fixed' needs fixed_indices")
        fixed_t = torch.from_numpy(check_fixed_indices(fixed_indices, config.num_kept))
    targets_np = None
    if config.aux_weight > 0:
        if targets is None:
            raise TrainingError("aux_weight > 0 needs targets (standardised w per image)")
        targets_np = np.asarray(targets, dtype=np.float32)
        if targets_np.shape != (imgs.shape[0], 10) or not np.all(np.isfinite(targets_np)):
            raise TrainingError(f"targets must be finite [{imgs.shape[0]}, 10], got "
                                f"{targets_np.shape}")
    rank, world = distributed_context(device)
    n = imgs.shape[0]
    bs = min(train.batch_size, n // world)
    if bs < 1:
        raise TrainingError(f"{n} images are too few for {world} processes")
    steps = n // (bs * world)
    total_steps = steps * train.epochs
    warmup = int(round(train.warmup_epochs * steps))

    torch.manual_seed(train.seed)
    model = MaskedAutoencoder(config).to(device)
    opt = torch.optim.AdamW(model.parameters(), lr=train.lr, betas=(0.9, 0.95),
                            weight_decay=train.weight_decay)
    history: list[float] = []
    start_epoch = 0
    ck_path = Path(checkpoint_dir) / CHECKPOINT_NAME if checkpoint_dir is not None else None
    want_cfg = json.dumps(config.to_dict(), sort_keys=True)
    want_train = {k: v for k, v in train.to_dict().items() if k != "epochs"}
    if ck_path is not None and resume and ck_path.exists():
        ck = load_checkpoint(ck_path)
        if ck["mae_config"] != want_cfg:
            raise TrainingError(f"{ck_path}: checkpoint was trained with MAE config "
                                f"{ck['mae_config']}, not {want_cfg}; use another directory")
        got_train = {k: v for k, v in json.loads(ck["train_config"]).items() if k != "epochs"}
        if got_train != want_train or int(ck.get("n_images", n)) != n \
                or int(ck.get("world", world)) != world:
            raise TrainingError(f"{ck_path}: checkpoint settings {got_train} (images "
                                f"{int(ck.get('n_images', -1))}, world {int(ck.get('world', -1))})"
                                f" differ from this run's; use another directory")
        model.load_state_dict(ck["model"])
        opt.load_state_dict(ck["optimizer"])
        start_epoch = int(ck["epoch"])
        history = [float(x) for x in ck["history"].tolist()]
    ddp = world > 1
    net: torch.nn.Module = model
    if ddp:
        net = torch.nn.parallel.DistributedDataParallel(model)
    from tqdm import tqdm

    show = progress and rank == 0
    for epoch in range(start_epoch, train.epochs):
        model.train()
        perm = torch.randperm(n, generator=torch.Generator().manual_seed(
            _seed_of(train.seed, epoch)))
        mask_gen = torch.Generator().manual_seed(_seed_of(train.seed, epoch, rank))
        bar = tqdm(range(steps), desc=f"MAE epoch {epoch + 1}/{train.epochs}", disable=not show,
                   leave=False)
        total = torch.zeros(2, dtype=torch.float64)
        t0 = time.perf_counter()
        for i in bar:
            lr = _lr_at(epoch * steps + i, total_steps, warmup, train.lr)
            for grp in opt.param_groups:
                grp["lr"] = lr
            lo = (i * world + rank) * bs
            idx = np.sort(perm[lo:lo + bs].numpy())
            batch = torch.from_numpy(imgs[idx]).to(device)
            tgt = None if targets_np is None else torch.from_numpy(targets_np[idx]).to(device)
            loss = net(batch, mask_gen, tgt, fixed_t)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            lv = loss.detach().item()
            total += torch.tensor([lv * bs, bs], dtype=torch.float64)
            bar.set_postfix(loss=f"{lv:.4f}")
        if ddp:
            dist.all_reduce(total)
        history.append(float(total[0] / total[1]))
        if show:
            tqdm.write(f"MAE epoch {epoch + 1}/{train.epochs}: loss {history[-1]:.4f} "
                       f"({time.perf_counter() - t0:.1f} s)")
        if ck_path is not None and rank == 0:
            ck_path.parent.mkdir(parents=True, exist_ok=True)
            _save_atomic({"model": model.state_dict(), "optimizer": opt.state_dict(),
                          "epoch": epoch + 1, "mae_config": want_cfg,
                          "train_config": json.dumps(train.to_dict(), sort_keys=True),
                          "history": torch.tensor(history, dtype=torch.float64),
                          "n_images": n, "world": world}, ck_path)
        if ddp:
            dist.barrier()
    return model.eval(), history
