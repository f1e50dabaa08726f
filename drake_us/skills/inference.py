"""The MAE encoder at inference in numpy: the 40-D feature without importing torch.

``NumpyMaeEncoder`` runs the arithmetic of ``MaeEncoder.feature_one``'s fast path (pre-arranged
weights: transposed, the fixed patches' position code and the 1/255 pixel scale folded into the
patch embedding) with numpy float32 matrix products, and GELU (the exact, erf form, as
``torch.nn.functional.gelu``; erf as a rational function to 1.4e-8) in a small numba kernel;
``feature_one`` (one image, the control loop's call) runs the same float32 arithmetic as one
compiled kernel (``drake_us.skills.kernels.mae_feature_one``). It agrees with the torch module
to float32 rounding (``tests/test_skills_inference.py``) and is what a model directory's
``encoder.npz`` holds, so loading a model for the control loop needs neither torch nor its
~3 s import; the torch ``MaskedAutoencoder`` is loaded from ``encoder.pt`` only when asked for
(``.model``: training, saving).

Shapes: ``n`` kept patches (40), width ``d``, ``h`` heads; images ``[224, 224]`` uint8.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from numba import njit
from numpy.typing import NDArray

from drake_us.skills.kernels import (
    FEATURE_LINEAR,
    FEATURE_PRENORM,
    FEATURE_READOUT,
    _layer_norm_into,
    gelu_inplace,
    mae_feature_one,
)
from drake_us.skills.mae_config import MaeConfig
from drake_us.skills.patches import (
    GRID,
    IMAGE_SIZE,
    PATCH_DIM,
    PATCH_SIZE,
    PatchError,
    check_fixed_indices,
    check_images,
)

#: Per-block arrays, in this order (``block{i}.{name}`` in ``encoder.npz``).
BLOCK_ARRAYS = ("norm1_g", "norm1_b", "w_qkv", "b_qkv", "w_proj", "b_proj",
                "norm2_g", "norm2_b", "w_fc1", "b_fc1", "w_fc2", "b_fc2")


class InferenceError(ValueError):
    """An ``encoder.npz`` does not match its configuration (names, shapes, finiteness)."""


@njit(cache=True, nogil=True)
def _gelu_(x: np.ndarray) -> None:
    """In place, any shape (C-contiguous): ``kernels.gelu_inplace``, torch's exact GELU."""
    gelu_inplace(x.reshape(-1, x.shape[-1]))


@njit(cache=True, nogil=True)
def _layer_norm(x: np.ndarray, g: np.ndarray, b: np.ndarray) -> np.ndarray:
    """LayerNorm over the last axis (biased variance, eps 1e-6, as torch), any leading shape."""
    xs = x.reshape(-1, x.shape[-1])
    out = np.empty_like(xs)
    _layer_norm_into(xs, g, b, out)
    return out.reshape(x.shape)


def _linear(x: np.ndarray, w: np.ndarray, b: np.ndarray | None = None) -> np.ndarray:
    """``x @ w (+ b)`` over the last axis of ``x [..., k]`` as one 2-D product: numpy's stacked
    ``[B, n, k] @ [k, m]`` broadcasts ``w`` with a zero stride and loops without BLAS (250×
    slower here for a batch of 256)."""
    y = x.reshape(-1, x.shape[-1]) @ w
    if b is not None:
        y += b
    return y.reshape(*x.shape[:-1], *w.shape[1:])


def _attention(qkv: np.ndarray, heads: int) -> np.ndarray:
    """Multi-head self-attention: ``qkv [B, n, 3d]`` (q, k, v blocks of ``heads`` × ``d/heads``)
    -> ``[B, n, d]``, softmax(q kᵀ / sqrt(d/heads)) v per head (stacked matrix products)."""
    b, n, d3 = qkv.shape
    d = d3 // 3
    hd = d // heads
    x = qkv.reshape(b, n, 3, heads, hd)
    # contiguous per-head blocks, so each stacked product is a BLAS call
    q = np.ascontiguousarray(x[:, :, 0].transpose(0, 2, 1, 3))  # [B, heads, n, hd]
    k = np.ascontiguousarray(x[:, :, 1].transpose(0, 2, 3, 1))  # [B, heads, hd, n]
    v = np.ascontiguousarray(x[:, :, 2].transpose(0, 2, 1, 3))
    s = q @ k
    s *= np.float32(hd ** -0.5)
    s -= s.max(-1, keepdims=True)
    np.exp(s, out=s)
    s /= s.sum(-1, keepdims=True)
    return (s @ v).transpose(0, 2, 1, 3).reshape(b, n, d)


class NumpyMaeEncoder:
    """Inference-only MAE encoder: uint8 images -> ``num_kept``-D features (float64).

    The interface of ``drake_us.skills.mae.MaeEncoder`` that the online stage uses: ``dim``,
    ``fixed_indices``, ``features(images)`` (``[B, 224, 224]`` -> ``[B, n]``) and
    ``feature_one(image)``. ``model``: the torch ``MaskedAutoencoder`` (loaded on first access
    through ``torch_loader``; None without one).
    """

    def __init__(self, config: MaeConfig, arrays: dict[str, np.ndarray],
                 torch_loader: Callable[[], Any] | None = None) -> None:
        self.config = config
        self._torch_loader = torch_loader
        self._torch_encoder = None
        d, n = config.embed_dim, config.num_kept
        hidden = max(1, int(round(d * config.mlp_ratio)))
        shapes = {"we": (PATCH_DIM, d), "be": (n, d)}
        for i in range(config.depth):
            for name, shape in zip(BLOCK_ARRAYS, [(d,), (d,), (d, 3 * d), (3 * d,), (d, d),
                                                  (d,), (d,), (d,), (d, hidden), (hidden,),
                                                  (hidden, d), (d,)]):
                shapes[f"block{i}.{name}"] = shape
        if config.feature == "linear":  # one (n*d -> n) map over all normed tokens
            shapes.update({"readout.g": (d,), "readout.b": (d,), "readout.u": (n * d, n),
                           "readout.c": (n,)})
        elif config.feature != "prenorm":
            shapes.update({"readout.g": (d,), "readout.b": (d,), "readout.u": (d,),
                           "readout.c": (1,)})
        expected = set(shapes) | {"fixed_patch_indices"}
        if set(arrays) != expected:
            raise InferenceError(
                f"encoder arrays do not match the MAE config: missing "
                f"{sorted(expected - set(arrays))[:5]}, unexpected "
                f"{sorted(set(arrays) - expected)[:5]}")
        try:
            self.fixed_indices = check_fixed_indices(arrays["fixed_patch_indices"], n)
        except PatchError as e:
            raise InferenceError(f"encoder arrays: {e}") from None
        self._w: dict[str, np.ndarray] = {}
        for name, shape in shapes.items():
            a = np.asarray(arrays[name])
            if a.shape != shape or a.dtype.kind != "f" or not np.isfinite(a).all():
                raise InferenceError(f"encoder array {name!r}: expected finite float {shape}, "
                                     f"got {a.dtype}{a.shape}")
            self._w[name] = np.ascontiguousarray(a, dtype=np.float32)
        # the blocks' arrays stacked along a leading depth axis (the kernel's arguments); the
        # per-block arrays are views of them
        self._stacked = tuple(np.stack([self._w[f"block{i}.{k}"] for i in range(config.depth)])
                              for k in BLOCK_ARRAYS)
        for k, st in zip(BLOCK_ARRAYS, self._stacked):
            for i in range(config.depth):
                self._w[f"block{i}.{k}"] = st[i]
        self._blocks = [tuple(self._w[f"block{i}.{k}"] for k in BLOCK_ARRAYS)
                        for i in range(config.depth)]
        r, c = np.divmod(self.fixed_indices, GRID)
        rows = r[:, None] * PATCH_SIZE + np.arange(PATCH_SIZE)[None, :]
        cols = c[:, None] * PATCH_SIZE + np.arange(PATCH_SIZE)[None, :]
        self._flat = (rows[:, :, None] * IMAGE_SIZE + cols[:, None, :]).reshape(-1)
        self._heads = config.num_heads
        self._kernel_args = self._make_kernel_args(r, c)

    def _make_kernel_args(self, r: np.ndarray, c: np.ndarray) -> tuple:
        """The arguments of ``kernels.mae_feature_one`` after the image (weights transposed)."""
        w, cfg = self._w, self.config
        d = cfg.embed_dim

        def t(a: np.ndarray) -> np.ndarray:  # [..., in, out] -> [..., out, in], contiguous
            return np.ascontiguousarray(np.swapaxes(a, -1, -2))

        g1, b1, wqkv, bqkv, wo, bo, g2, b2, w1, bb1, w2, bb2 = self._stacked
        if cfg.feature == "prenorm":
            mode = FEATURE_PRENORM
            ro = (np.ones(d, np.float32), np.zeros(d, np.float32), np.zeros((1, d), np.float32),
                  np.zeros(1, np.float32))
        else:
            mode = FEATURE_LINEAR if cfg.feature == "linear" else FEATURE_READOUT
            u = t(w["readout.u"]) if mode == FEATURE_LINEAR else w["readout.u"].reshape(1, d)
            ro = (w["readout.g"], w["readout.b"], u, w["readout.c"])
        return (np.ascontiguousarray(r * PATCH_SIZE, dtype=np.int64),
                np.ascontiguousarray(c * PATCH_SIZE, dtype=np.int64), PATCH_SIZE, t(w["we"]),
                w["be"], g1, b1, t(wqkv), bqkv, t(wo), bo, g2, b2, t(w1), bb1, t(w2), bb2, *ro,
                mode, self._heads)

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_encoder(cls, encoder) -> NumpyMaeEncoder:
        """The same weights as a torch ``MaeEncoder`` (its fast path's arrangement)."""
        arrays: dict[str, np.ndarray] = {
            "fixed_patch_indices": encoder.fixed_indices.astype(np.int64),
            "we": encoder._we.numpy(), "be": encoder._be.numpy()}
        for i, blk in enumerate(encoder._blocks):
            for name, t in zip(BLOCK_ARRAYS, blk):
                arrays[f"block{i}.{name}"] = t.numpy()
        if encoder._readout is not None:
            g, b, u, c = encoder._readout
            c = c.numpy() if hasattr(c, "numpy") else np.array([c], np.float32)
            arrays.update({"readout.g": g.numpy(), "readout.b": b.numpy(),
                           "readout.u": u.numpy(), "readout.c": c})
        out = cls(encoder.model.config, arrays)
        out._torch_encoder = encoder
        return out

    def to_arrays(self) -> dict[str, np.ndarray]:
        """The arrays ``encoder.npz`` holds (``NumpyMaeEncoder(config, arrays)`` inverts it)."""
        return {"fixed_patch_indices": self.fixed_indices.astype(np.int64), **self._w}

    @property
    def dim(self) -> int:
        return int(self.fixed_indices.size)

    @property
    def torch_encoder(self):
        """The torch ``MaeEncoder`` of the same weights (imports torch), or None."""
        if self._torch_encoder is None and self._torch_loader is not None:
            self._torch_encoder = self._torch_loader()
        return self._torch_encoder

    @property
    def model(self):
        """The torch ``MaskedAutoencoder`` (for training and saving; imports torch)."""
        enc = self.torch_encoder
        if enc is None:
            raise InferenceError("this numpy encoder has no torch model to load")
        return enc.model

    # ------------------------------------------------------------------ inference
    def _forward(self, x: np.ndarray) -> np.ndarray:
        """Kept patches ``[..., n, 784]`` (raw 0..255 as float32) -> features ``[..., n]``."""
        w = self._w
        h = _linear(x, w["we"]) + w["be"]
        nh = self._heads
        n, d = h.shape[-2:]
        for g1, b1, wqkv, bqkv, wo, bo, g2, b2, w1, bb1, w2, bb2 in self._blocks:
            qkv = _linear(_layer_norm(h, g1, b1), wqkv, bqkv).reshape(-1, n, 3 * d)
            h = _linear(_attention(qkv, nh).reshape(h.shape), wo, bo) + h
            y = _linear(_layer_norm(h, g2, b2), w1, bb1)
            _gelu_(y)
            h = _linear(y, w2, bb2) + h
        if self.config.feature == "prenorm":
            return h.sum(-1)
        if self.config.feature == "linear":
            y = _layer_norm(h, w["readout.g"], w["readout.b"])
            return _linear(y.reshape(*y.shape[:-2], n * d), w["readout.u"], w["readout.c"])
        return _linear(_layer_norm(h, w["readout.g"], w["readout.b"]), w["readout.u"]) \
            + w["readout.c"][0]

    def features(self, images: NDArray, batch_size: int = 256) -> NDArray[np.float64]:
        """Features of ``[B, 224, 224]`` uint8 images, ``[B, n]`` float64, in chunks."""
        imgs = check_images(images)
        out = np.empty((imgs.shape[0], self.dim), dtype=np.float64)
        n = self.dim
        for s in range(0, imgs.shape[0], batch_size):
            chunk = imgs[s:s + batch_size].reshape(-1, IMAGE_SIZE * IMAGE_SIZE)
            x = chunk[:, self._flat].reshape(-1, n, PATCH_DIM).astype(np.float32)
            out[s:s + batch_size] = self._forward(x)
        return out

    def feature_one(self, image: NDArray[np.uint8]) -> NDArray[np.float64]:
        """Feature ``[n]`` of one ``[224, 224]`` uint8 image (the control loop's call)."""
        if image.shape != (IMAGE_SIZE, IMAGE_SIZE) or image.dtype != np.uint8:
            check_images(image, "image")
            raise PatchError(f"image: expected one [224, 224] uint8 image, got {image.shape}")
        return mae_feature_one(np.ascontiguousarray(image), *self._kernel_args)

    def feature_one_numpy(self, image: NDArray[np.uint8]) -> NDArray[np.float64]:
        """``feature_one`` through the NumPy code (``_forward``; the kernel's test reference)."""
        x = image.reshape(-1)[self._flat].reshape(self.dim, PATCH_DIM).astype(np.float32)
        return self._forward(x).astype(np.float64)
