"""Patch grid of the MAE: a 224x224 image as 8x8 patches of 28x28 pixels (784 values each).

Patch ``i`` (0..63) is grid row ``i // 8``, grid column ``i % 8``; row 0 is at the probe face
(image row 0, the near field, DESIGN.md). Inside a patch the 784 values are row-major.
Everything here is plain numpy/torch with no model state, so it is cheap to test; torch is
imported only by the functions that take tensors.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:  # torch is imported where a function needs it: inference runs without it
    import torch

IMAGE_SIZE = 224
PATCH_SIZE = 28
GRID = IMAGE_SIZE // PATCH_SIZE  # 8
NUM_PATCHES = GRID * GRID  # 64
PATCH_DIM = PATCH_SIZE * PATCH_SIZE  # 784
NUM_KEPT = 40  # the paper keeps 40 of 64 patches


class PatchError(ValueError):
    """An image or patch-index argument has the wrong shape, dtype or range."""


def check_images(images: NDArray, name: str = "images") -> NDArray[np.uint8]:
    """Validate a ``uint8`` batch ``[B, 224, 224]`` (or one ``[224, 224]``); return it batched."""
    a = np.asarray(images)
    if a.ndim == 2:
        a = a[None]
    if a.ndim != 3 or a.shape[1:] != (IMAGE_SIZE, IMAGE_SIZE):
        raise PatchError(f"{name}: expected shape [B, 224, 224] (or [224, 224]), got {a.shape}")
    if a.dtype != np.uint8:
        raise PatchError(f"{name}: expected dtype uint8 (the data set's image type), got {a.dtype}")
    return a


def patchify(images: torch.Tensor) -> torch.Tensor:
    """``[B, 224, 224]`` -> ``[B, 64, 784]`` (any dtype; a pure reshape)."""
    if images.ndim != 3 or tuple(images.shape[1:]) != (IMAGE_SIZE, IMAGE_SIZE):
        raise PatchError(f"patchify: expected [B, 224, 224], got {tuple(images.shape)}")
    b = images.shape[0]
    x = images.reshape(b, GRID, PATCH_SIZE, GRID, PATCH_SIZE)
    return x.permute(0, 1, 3, 2, 4).reshape(b, NUM_PATCHES, PATCH_DIM)


def unpatchify(patches: torch.Tensor) -> torch.Tensor:
    """Inverse of :func:`patchify`: ``[B, 64, 784]`` -> ``[B, 224, 224]``."""
    if patches.ndim != 3 or tuple(patches.shape[1:]) != (NUM_PATCHES, PATCH_DIM):
        raise PatchError(f"unpatchify: expected [B, 64, 784], got {tuple(patches.shape)}")
    b = patches.shape[0]
    x = patches.reshape(b, GRID, GRID, PATCH_SIZE, PATCH_SIZE)
    return x.permute(0, 1, 3, 2, 4).reshape(b, IMAGE_SIZE, IMAGE_SIZE)


def random_keep_indices(
    batch: int, generator: torch.Generator, num_kept: int = NUM_KEPT
) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-image random split of the 64 patches: ``(keep [B, n], masked [B, 64 - n])``.

    Both index sets are sorted ascending, so a kept token's order follows the patch grid.
    """
    if not 0 < num_kept < NUM_PATCHES:
        raise PatchError(f"num_kept must be in 1..63, got {num_kept}")
    import torch

    noise = torch.rand(batch, NUM_PATCHES, generator=generator)
    order = torch.argsort(noise, dim=1)
    keep = torch.sort(order[:, :num_kept], dim=1).values
    masked = torch.sort(order[:, num_kept:], dim=1).values
    return keep, masked


def gather_patches(patches: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """``patches [B, 64, C]``, ``idx [B, n]`` -> ``[B, n, C]`` (patches at those indices)."""
    return patches.gather(1, idx.unsqueeze(-1).expand(-1, -1, patches.shape[-1]))


def check_fixed_indices(idx: NDArray, num_kept: int = NUM_KEPT) -> NDArray[np.int64]:
    """Validate an inference patch set: ``num_kept`` distinct sorted integers in 0..63."""
    a = np.asarray(idx)
    if a.shape != (num_kept,) or not np.issubdtype(a.dtype, np.integer):
        raise PatchError(
            f"fixed patch indices: expected {num_kept} integers, got {a.dtype} {a.shape}")
    a = a.astype(np.int64)
    if a.min() < 0 or a.max() >= NUM_PATCHES:
        raise PatchError(f"fixed patch indices: values must be in 0..63, got {a.min()}..{a.max()}")
    if np.any(np.diff(a) <= 0):
        raise PatchError("fixed patch indices: must be distinct and sorted ascending")
    return a


FIXED_METHODS = ("variance", "random", "knn")


def select_fixed_indices(
    images: NDArray[np.uint8], num_kept: int = NUM_KEPT, method: str = "variance",
    seed: int = 0,
    max_images: int = 2000,
    w: NDArray | None = None,
    groups: NDArray | None = None,
) -> NDArray[np.int64]:
    """Choose the one patch set used at inference (DESIGN.md point 2).

    ``variance``: the ``num_kept`` patches whose pixels vary most across the given images
    (the sector's corners outside the scan are always 0 and carry nothing), counting both the
    variation over images and within the patch, on at most ``max_images`` evenly spaced images;
    ties go to the lower index. ``random``: a seeded random set. ``knn``: the patches that
    carry most of what the images say about ``w`` (needs ``w [N, 10]`` and ``groups [N]``, the
    demonstration of each frame): see :func:`knn_patch_selection`. Returned sorted ascending.
    """
    if method == "knn":
        if w is None or groups is None:
            raise PatchError("fixed patch selection 'knn' needs w and groups (demonstrations)")
        return knn_patch_selection(images, w, groups, num_kept)
    if method == "random":
        rng = np.random.default_rng(seed)
        return np.sort(rng.choice(NUM_PATCHES, size=num_kept, replace=False)).astype(np.int64)
    if method != "variance":
        raise PatchError(f"fixed patch selection: unknown method {method!r} {FIXED_METHODS}")
    imgs = check_images(images)
    if imgs.shape[0] > max_images:  # evenly spaced subsample bounds memory (float64 copy)
        imgs = imgs[np.linspace(0, imgs.shape[0] - 1, max_images).astype(np.int64)]
    x = imgs.reshape(-1, GRID, PATCH_SIZE, GRID, PATCH_SIZE).astype(np.float64) / 255.0
    # Variance over images and pixels within each patch, accumulated in float64.
    mean = x.mean(axis=0)
    var = ((x - mean) ** 2).mean(axis=0)
    per_patch = var.transpose(0, 2, 1, 3).reshape(NUM_PATCHES, PATCH_DIM).mean(axis=1)
    per_patch += mean.transpose(0, 2, 1, 3).reshape(NUM_PATCHES, PATCH_DIM).var(axis=1)
    order = np.lexsort((np.arange(NUM_PATCHES), -per_patch))
    return np.sort(order[:num_kept]).astype(np.int64)


def knn_patch_selection(images: NDArray[np.uint8], w: NDArray, groups: NDArray,
                        num_kept: int = NUM_KEPT, k: int = 10, max_fit: int = 2000,
                        max_val: int = 600) -> NDArray[np.int64]:
    """Greedy backward elimination of patches by k-NN validation error (DESIGN.md point 2).

    Each image is reduced to 7x7-block means (the k-NN reference's 32x32 pixels: 16 values
    per patch); the frames are split by demonstration (``groups``: every other demonstration
    validates) into at most ``max_fit`` evenly spaced reference and ``max_val`` validation
    frames; starting from all 64 patches, the patch whose removal leaves the lowest mean
    squared error of the k-NN prediction of the standardised ``w`` of the validation frames
    is removed, until ``num_kept`` remain. Squared distances add over patches, so every
    candidate costs one subtraction and a partial sort. Deterministic.
    """
    imgs = check_images(images)
    w = np.asarray(w, dtype=np.float64)
    groups = np.asarray(groups)
    n = imgs.shape[0]
    if w.shape != (n, 10) or groups.shape != (n,) or not np.isfinite(w).all():
        raise PatchError(f"knn patch selection: w must be finite [{n}, 10] and groups [{n}], "
                         f"got {w.shape} and {groups.shape}")
    ids = np.unique(groups)
    if ids.size < 2:
        raise PatchError("knn patch selection: needs frames of at least 2 demonstrations")
    val = np.isin(groups, ids[1::2])
    fit_i, val_i = np.flatnonzero(~val), np.flatnonzero(val)
    fit_i = fit_i[np.linspace(0, fit_i.size - 1, min(fit_i.size, max_fit)).astype(np.int64)]
    val_i = val_i[np.linspace(0, val_i.size - 1, min(val_i.size, max_val)).astype(np.int64)]
    k = min(k, fit_i.size)
    mu, sd = w[fit_i].mean(0), w[fit_i].std(0)
    sd = np.where(sd > 1e-9, sd, 1.0)
    wf, wq = (w[fit_i] - mu) / sd, (w[val_i] - mu) / sd  # the standardised w

    def cells(i: NDArray) -> NDArray[np.float32]:  # [m, 64, 16] block means per patch
        x = imgs[i].reshape(-1, GRID, 4, 7, GRID, 4, 7).mean(axis=(3, 6), dtype=np.float32)
        return x.transpose(0, 1, 3, 2, 4).reshape(-1, NUM_PATCHES, 16)

    a, b = cells(val_i), cells(fit_i)
    # d[p, q, f] = squared distance of validation frame q to reference frame f on patch p
    d = ((a * a).sum(-1).T[:, :, None] + (b * b).sum(-1).T[:, None, :]
         - 2.0 * np.einsum("qpc,fpc->pqf", a, b, optimize=True))
    np.maximum(d, 0.0, out=d)
    total = d.sum(0)
    keep = list(range(NUM_PATCHES))
    while len(keep) > num_kept:
        best, best_err = -1, np.inf
        for p in keep:
            rest = total - d[p]
            nn = np.argpartition(rest, k - 1, axis=1)[:, :k]
            err = float(((wf[nn].mean(1) - wq) ** 2).mean())
            if err < best_err:
                best, best_err = p, err
        keep.remove(best)
        total -= d[best]
    return np.asarray(keep, dtype=np.int64)
