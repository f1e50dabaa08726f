"""Masked autoencoder (He et al. 2022) for 224x224x1 ultrasound images, as the paper uses it.

An image is cut into 8x8 patches of 28x28 (784 values, :mod:`drake_us.skills.patches`). While
training, 40 of the 64 patches are kept at random per image; the encoder (a pre-norm transformer)
sees only the kept tokens, the decoder sees the encoded tokens plus a learned mask token at every
masked position, and the loss is the mean squared error of the reconstructed pixels of the masked
patches (optionally per-patch normalised targets, ``norm_pix_loss``).

The 40-D image feature (DESIGN.md points 1 and 2): at inference the encoder runs on one fixed set
of 40 patch indices stored with the weights, and each token's channels are summed to one value.
Summing after the encoder's final LayerNorm gives (almost) the LayerNorm bias sum for every token,
a constant; so the sum is taken where it carries information:

- ``prenorm``: the sum of the residual stream before the final norm (the config default, a
  pure MAE; the training defaults are in docs/skills.md);
- ``postnorm``: the sum after the final norm, the paper read literally (degenerate: kept only
  as the ablation that shows it);
- ``decoder_embed``: the sum of the decoder's learned input projection of the normed tokens,
  i.e. a learned linear read-out that the reconstruction loss trains;
- ``readout``: a learned linear read-out of each normed token, ``u · LN(h_i) + c``
  (a weighted channel sum, one ``u`` shared by the 40 tokens);
- ``linear``: a learned linear read-out of all 40 normed tokens together,
  ``v = A · [LN(h_1); ...; LN(h_40)] + c`` (``A`` is ``40 x 40·D``): each feature may weigh
  every token's channels, in the fixed patch order (so it needs the fixed inference set).

**Auxiliary head** (``aux_weight > 0``): the reconstruction alone does not make the 40 values
carry the probe's pose (measured: docs/skills.md). While training, the 40-D feature of the
fixed inference patch set also feeds a linear head that predicts the standardised ``w``
(quaternion + wrench) of the frame, and ``aux_weight`` times its mean squared error is added to
the reconstruction loss (``aux_pose_weight`` weighs the quaternion's entries against the
wrench's). The head is training-only, like the decoder; the feature is still
computed from the image alone. ``train_mask``: ``random`` (the paper: 40 random patches per
image for the reconstruction, the aux feature from a second encoder pass on the fixed set) or
``fixed`` (the fixed set for both: one pass). ``augment``: per-image gain jitter ``1 ± a`` of
the pixel values while training.

Pixel values enter as ``image / 255``. Sizes are configurable (:class:`MaeConfig`).
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F
from numpy.typing import NDArray
from torch import nn

from drake_us.skills.mae_config import (  # noqa: F401 - re-exported
    FEATURE_MODES,
    TRAIN_MASKS,
    W_DIM,
    MaeConfig,
    MaeConfigError,
)
from drake_us.skills.patches import (
    GRID,
    NUM_PATCHES,
    PATCH_DIM,
    PatchError,
    check_fixed_indices,
    check_images,
    gather_patches,
    patchify,
    random_keep_indices,
)


def sincos_pos_embed(dim: int, grid: int = GRID) -> torch.Tensor:
    """Fixed 2-D sine-cosine position code ``[grid*grid, dim]`` (half rows, half columns)."""
    def one_axis(d: int, pos: torch.Tensor) -> torch.Tensor:
        omega = 1.0 / (10000 ** (torch.arange(d // 2, dtype=torch.float64) / (d / 2)))
        out = pos.reshape(-1, 1).double() * omega.reshape(1, -1)
        return torch.cat([torch.sin(out), torch.cos(out)], dim=1)

    r, c = torch.meshgrid(torch.arange(grid), torch.arange(grid), indexing="ij")
    emb = torch.cat([one_axis(dim // 2, r), one_axis(dim // 2, c)], dim=1)
    return emb.float()


class Block(nn.Module):
    """Pre-norm transformer block: x + Attn(LN(x)); x + MLP(LN(x))."""

    def __init__(self, dim: int, heads: int, mlp_ratio: float) -> None:
        super().__init__()
        self.heads = heads
        self.norm1 = nn.LayerNorm(dim, eps=1e-6)
        self.qkv = nn.Linear(dim, 3 * dim)
        self.proj = nn.Linear(dim, dim)
        self.norm2 = nn.LayerNorm(dim, eps=1e-6)
        hidden = max(1, int(round(dim * mlp_ratio)))
        self.fc1 = nn.Linear(dim, hidden)
        self.fc2 = nn.Linear(hidden, dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, n, d = x.shape
        qkv = self.qkv(self.norm1(x)).reshape(b, n, 3, self.heads, d // self.heads)
        q, k, v = qkv.permute(2, 0, 3, 1, 4).unbind(0)
        a = F.scaled_dot_product_attention(q, k, v)
        x = x + self.proj(a.transpose(1, 2).reshape(b, n, d))
        return x + self.fc2(F.gelu(self.fc1(self.norm2(x))))


class MaskedAutoencoder(nn.Module):
    """The MAE: ``loss(images, generator)`` to train, ``features(patches, idx)`` at inference."""

    def __init__(self, config: MaeConfig | None = None) -> None:
        super().__init__()
        self.config = cfg = config or MaeConfig()
        self.patch_embed = nn.Linear(PATCH_DIM, cfg.embed_dim)
        self.register_buffer("pos_embed", sincos_pos_embed(cfg.embed_dim), persistent=False)
        self.blocks = nn.ModuleList(
            Block(cfg.embed_dim, cfg.num_heads, cfg.mlp_ratio) for _ in range(cfg.depth))
        self.norm = nn.LayerNorm(cfg.embed_dim, eps=1e-6)
        self.decoder_embed = nn.Linear(cfg.embed_dim, cfg.decoder_dim)
        self.mask_token = nn.Parameter(torch.zeros(1, 1, cfg.decoder_dim))
        self.register_buffer("decoder_pos_embed", sincos_pos_embed(cfg.decoder_dim),
                             persistent=False)
        self.decoder_blocks = nn.ModuleList(
            Block(cfg.decoder_dim, cfg.decoder_heads, cfg.mlp_ratio)
            for _ in range(cfg.decoder_depth))
        self.decoder_norm = nn.LayerNorm(cfg.decoder_dim, eps=1e-6)
        self.decoder_pred = nn.Linear(cfg.decoder_dim, PATCH_DIM)
        if cfg.feature == "readout":
            self.readout = nn.Linear(cfg.embed_dim, 1)
        elif cfg.feature == "linear":
            self.readout = nn.Linear(cfg.num_kept * cfg.embed_dim, cfg.num_kept)
        if cfg.aux_weight > 0:
            self.aux_head = nn.Linear(cfg.num_kept, W_DIM)  # training only
        self._init_weights()

    def _init_weights(self) -> None:
        for m in self.modules():
            if isinstance(m, nn.Linear):
                nn.init.xavier_uniform_(m.weight)
                nn.init.zeros_(m.bias)
            elif isinstance(m, nn.LayerNorm):
                nn.init.ones_(m.weight)
                nn.init.zeros_(m.bias)
        nn.init.normal_(self.mask_token, std=0.02)

    # ------------------------------------------------------------------ encoder
    def encode(self, patches: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
        """Kept patches ``[B, n, 784]`` in [0, 1] at grid indices ``idx`` (``[B, n]`` or ``[n]``)
        -> residual stream after the last block, before the final norm, ``[B, n, D]``."""
        pos = self.pos_embed[idx]
        x = self.patch_embed(patches) + (pos if pos.ndim == 3 else pos.unsqueeze(0))
        for blk in self.blocks:
            x = blk(x)
        return x

    def channel_sum(self, tokens: torch.Tensor) -> torch.Tensor:
        """Pre-norm tokens ``[B, n, D]`` -> the feature ``[B, n]`` (config.feature says where)."""
        mode = self.config.feature
        if mode == "prenorm":
            return tokens.sum(-1)
        if mode == "postnorm":
            return self.norm(tokens).sum(-1)
        if mode == "readout":
            return self.readout(self.norm(tokens)).squeeze(-1)
        if mode == "linear":
            return self.readout(self.norm(tokens).flatten(-2))
        return self.decoder_embed(self.norm(tokens)).sum(-1)

    def features(self, patches: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
        """Feature ``[B, n]`` of kept patches ``[B, n, 784]`` (values in [0, 1]) at ``idx``."""
        return self.channel_sum(self.encode(patches, idx))

    # ------------------------------------------------------------------ training
    def reconstruct(self, tokens: torch.Tensor, keep: torch.Tensor) -> torch.Tensor:
        """Decoder: pre-norm kept tokens ``[B, n, D]`` at ``keep [B, n]`` -> ``[B, 64, 784]``."""
        return self.decoder_pred(self._decode(tokens, keep))

    def _decode(self, tokens: torch.Tensor, keep: torch.Tensor) -> torch.Tensor:
        """Decoder up to (not including) the pixel projection: ``[B, 64, decoder_dim]``."""
        b = tokens.shape[0]
        y = self.decoder_embed(self.norm(tokens))
        full = self.mask_token.expand(b, NUM_PATCHES, -1).clone()
        full.scatter_(1, keep.unsqueeze(-1).expand(-1, -1, y.shape[-1]), y)
        full = full + self.decoder_pos_embed.unsqueeze(0)
        for blk in self.decoder_blocks:
            full = blk(full)
        return self.decoder_norm(full)

    def forward(self, images: torch.Tensor, generator: torch.Generator,
                targets: torch.Tensor | None = None, fixed: torch.Tensor | None = None
                ) -> torch.Tensor:
        """The training loss (so DistributedDataParallel can wrap the model); see :meth:`loss`."""
        return self.loss(images, generator, targets, fixed)

    def loss(self, images: torch.Tensor, generator: torch.Generator,
             targets: torch.Tensor | None = None, fixed: torch.Tensor | None = None
             ) -> torch.Tensor:
        """Training loss of a batch ``[B, 224, 224]`` (uint8 or float in 0..255).

        Reconstruction: 40 (``num_kept``) patches per image are kept at random (``generator``
        draws the masks and the gain jitter, so a seeded generator makes training
        reproducible; with ``train_mask="fixed"`` the ``fixed`` set is kept), MSE over the
        masked patches only. With ``aux_weight > 0`` (then ``targets [B, 10]``, standardised
        ``w``, and ``fixed [num_kept]`` are required) plus ``aux_weight`` times the MSE of the
        auxiliary head's prediction of ``targets`` from the feature of the ``fixed`` patches.
        """
        cfg = self.config
        x = images.float() / 255.0
        if cfg.augment > 0:
            gain = 1.0 + cfg.augment * (2.0 * torch.rand(x.shape[0], 1, 1, generator=generator)
                                        - 1.0)
            x = (x * gain.to(x.device)).clamp_(0.0, 1.0)
        x = patchify(x)
        b = x.shape[0]
        if cfg.train_mask == "fixed" or cfg.aux_weight > 0:
            if fixed is None:
                raise ValueError("MAE loss: train_mask='fixed' or aux_weight > 0 needs the fixed "
                                 "patch indices")
            fixed = fixed.to(x.device)
        if cfg.train_mask == "fixed":
            keep = fixed.reshape(1, -1).expand(b, -1)
            rest = torch.ones(NUM_PATCHES, dtype=torch.bool, device=x.device)
            rest[fixed] = False
            masked = torch.nonzero(rest).reshape(1, -1).expand(b, -1)
        else:
            keep, masked = random_keep_indices(b, generator, cfg.num_kept)
            keep, masked = keep.to(x.device), masked.to(x.device)
        tokens = self.encode(gather_patches(x, keep), keep)
        # Only masked patches enter the loss: project just those tokens to pixels.
        pred = self.decoder_pred(gather_patches(self._decode(tokens, keep), masked))
        target = gather_patches(x, masked)
        if cfg.norm_pix_loss:
            mean = target.mean(-1, keepdim=True)
            var = target.var(-1, keepdim=True, unbiased=False)
            target = (target - mean) / torch.sqrt(var + 1e-6)
        loss = F.mse_loss(pred, target)
        if cfg.aux_weight > 0:
            if targets is None:
                raise ValueError("MAE loss: aux_weight > 0 needs the targets (standardised w)")
            if cfg.train_mask != "fixed":
                tokens = self.encode(x[:, fixed], fixed)
            feat = self.channel_sum(tokens)
            err = (self.aux_head(feat) - targets.to(feat.dtype)).square()
            if cfg.aux_pose_weight != 1.0:  # quaternion (first 4) against wrench (last 6)
                wts = torch.ones(W_DIM, dtype=err.dtype, device=err.device)
                wts[:4] = cfg.aux_pose_weight
                aux = (err * wts).sum(-1).mean() / wts.sum()
            else:
                aux = err.mean()
            loss = loss + cfg.aux_weight * aux
        return loss


class MaeEncoder:
    """Inference wrapper: uint8 images -> 40-D features, with the fixed patch set of point 2.

    ``features(images)`` takes ``[B, 224, 224]`` uint8 and returns float64 ``[B, num_kept]``;
    ``feature_one(image)`` is the batch-of-one fast path used in the control loop. The fast path
    runs the same arithmetic on pre-arranged weights (transposed, the position code of the fixed
    patches and the 1/255 pixel scale folded into the patch embedding, fused attention heads) so
    that a frame costs a few dozen tensor calls; it agrees with the module to float32 rounding.
    """

    def __init__(self, model: MaskedAutoencoder, fixed_indices: NDArray) -> None:
        self.model = model.eval()
        self.fixed_indices = check_fixed_indices(fixed_indices, model.config.num_kept)
        self._idx_t = torch.from_numpy(self.fixed_indices)
        self._idx_np = self.fixed_indices
        for p in self.model.parameters():
            p.requires_grad_(False)
        self._build_fast()

    @property
    def dim(self) -> int:
        return int(self.fixed_indices.size)

    def _build_fast(self) -> None:
        m, cfg = self.model, self.model.config
        with torch.no_grad():
            r, c = np.divmod(self.fixed_indices, GRID)
            rows = (r[:, None] * 28 + np.arange(28)[None, :])  # [n, 28] pixel rows of patch
            cols = (c[:, None] * 28 + np.arange(28)[None, :])
            flat = rows[:, :, None] * 224 + cols[:, None, :]  # [n, 28, 28], row-major in patch
            self._flat = torch.from_numpy(flat.reshape(-1).astype(np.int64))
            self._we = (m.patch_embed.weight.T / 255.0).contiguous()
            self._be = (m.patch_embed.bias[None] + m.pos_embed[self._idx_t]).contiguous()
            self._blocks = []
            for b in m.blocks:
                self._blocks.append(tuple(t.detach().contiguous() for t in (
                    b.norm1.weight, b.norm1.bias, b.qkv.weight.T, b.qkv.bias, b.proj.weight.T,
                    b.proj.bias, b.norm2.weight, b.norm2.bias, b.fc1.weight.T, b.fc1.bias,
                    b.fc2.weight.T, b.fc2.bias)))
            g, bn = m.norm.weight.detach(), m.norm.bias.detach()
            if cfg.feature == "decoder_embed":
                self._readout = (g, bn, m.decoder_embed.weight.sum(0).detach(),
                                 float(m.decoder_embed.bias.sum()))
            elif cfg.feature == "readout":
                self._readout = (g, bn, m.readout.weight[0].detach().contiguous(),
                                 float(m.readout.bias[0]))
            elif cfg.feature == "postnorm":
                self._readout = (g, bn, torch.ones(cfg.embed_dim), 0.0)
            elif cfg.feature == "linear":
                self._readout = (g, bn, m.readout.weight.detach().T.contiguous(),
                                 m.readout.bias.detach().clone())
            else:
                self._readout = None
        self._heads, self._dim, self._feature = cfg.num_heads, cfg.embed_dim, cfg.feature

    def _kept_patches(self, images: NDArray[np.uint8]) -> torch.Tensor:
        b = images.shape[0]
        p = images.reshape(b, GRID, 28, GRID, 28).transpose(0, 1, 3, 2, 4).reshape(
            b, NUM_PATCHES, PATCH_DIM)[:, self._idx_np]
        return torch.from_numpy(p).float().mul_(1.0 / 255.0)

    def features(self, images: NDArray, batch_size: int = 256) -> NDArray[np.float64]:
        """Features of ``[B, 224, 224]`` uint8 images, ``[B, num_kept]`` float64, in chunks."""
        imgs = check_images(images)
        out = np.empty((imgs.shape[0], self.dim), dtype=np.float64)
        with torch.inference_mode():
            for s in range(0, imgs.shape[0], batch_size):
                chunk = np.ascontiguousarray(imgs[s:s + batch_size])
                out[s:s + batch_size] = self.model.features(
                    self._kept_patches(chunk), self._idx_t).numpy()
        return out

    def feature_one(self, image: NDArray[np.uint8]) -> NDArray[np.float64]:
        """Feature ``[num_kept]`` of one ``[224, 224]`` uint8 image (the fast path)."""
        if image.shape != (224, 224) or image.dtype != np.uint8:
            check_images(image, "image")
            raise PatchError(f"image: expected one [224, 224] uint8 image, got {image.shape}")
        n, d, nh = self.dim, self._dim, self._heads
        hd = d // nh
        scale = hd ** -0.5
        with torch.inference_mode():
            x = torch.from_numpy(np.ascontiguousarray(image)).view(-1).index_select(
                0, self._flat).view(n, PATCH_DIM).float()
            h = torch.addmm(self._be, x, self._we)
            for g1, b1, wqkv, bqkv, wo, bo, g2, b2, w1, bb1, w2, bb2 in self._blocks:
                y = F.layer_norm(h, (d,), g1, b1, 1e-6)
                qkv = torch.addmm(bqkv, y, wqkv).view(n, 3, nh, hd).permute(1, 2, 0, 3)
                a = torch.softmax(torch.bmm(qkv[0], qkv[1].transpose(1, 2)).mul_(scale), -1)
                o = torch.bmm(a, qkv[2]).transpose(0, 1).reshape(n, d)
                h = torch.addmm(bo, o, wo).add_(h)
                y = F.layer_norm(h, (d,), g2, b2, 1e-6)
                h = torch.addmm(bb2, F.gelu(torch.addmm(bb1, y, w1)), w2).add_(h)
            if self._readout is None:
                f = h.sum(-1)
            elif self._feature == "linear":
                g, b, a, c = self._readout
                f = torch.addmv(c, a.T, F.layer_norm(h, (d,), g, b, 1e-6).reshape(-1))
            else:
                g, b, u, c = self._readout
                f = F.layer_norm(h, (d,), g, b, 1e-6).mv(u).add_(c)
        return f.numpy().astype(np.float64)
