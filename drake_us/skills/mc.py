"""The Monte Carlo (MC) baseline (DESIGN.md point 5): an MLP scorer plus sampling.

The scorer ``s(v, w)`` says how well a candidate ``w = (p, f)`` (quaternion + wrench, SI units)
fits an image feature ``v``. Online, N candidates are drawn uniformly from the training ``w``
(the empirical training distribution) and the best-scoring one is returned; N is configurable
(50 .. 10,000). Three training objectives (``objective``); write ``d2 = |w_c - w_i|^2 / 10`` for
the mean square distance, in standardised units, between a candidate ``w_c`` and the true
``w_i`` of ``v_i``. The two regressed objectives train on the same candidates: for each true
pair the ``group_size`` training ``w`` of its group (itself included) plus ``hard_negatives``
near misses ``w_i + noise`` (noise scales log-uniform in ``hard_scale``), so the scorer learns
to rank near misses, not only to tell the true pair from a random one.

- ``kernel`` (the default, :data:`drake_us.skills.recipe.MC_OBJECTIVE`): the score is a logit
  fitted by binary cross-entropy to the bounded similarity ``exp(-d2 / (2 kernel_width^2))``.
  The optimum is ``sigmoid(s) = E[exp(-d2 / 2s^2) | v]``, the posterior of ``w`` smoothed by a
  Gaussian of width ``kernel_width``: arg-max over more candidates approaches its mode, so
  best-of-N does not get worse with N, and the target's bound keeps the far, rarely trained
  candidates (where an MLP extrapolates) from out-scoring the near ones. Measured on
  intra-patient it improves or stays level from N = 50 to 10,000 (docs/skills.md).
- ``similarity``: the squared error against ``-d2``. Its optimum ``-E[d2 | v]`` has its arg-max
  at the candidate nearest the posterior mean -- *if* the scorer fits; the unbounded quadratic
  target is hard for a ReLU MLP far from the data, and on the benchmark best-of-N gets worse
  with N (docs/skills.md).
- ``infonce`` (the earlier default): the cross-entropy of picking ``w_i`` among its group's
  candidates (in-batch negatives drawn from the training ``w``). Its optimum is
  ``log p(w|v) / p(w)`` up to a per-image constant, whose arg-max over many candidates favours
  tail values of ``w`` (rare ``w`` get the largest ratio): alone, best-of-N degrades with N
  (measured, docs/skills.md). As an option the candidates are ranked by
  ``s(v, w) + prior_weight · log p̂(w)``, with ``p̂`` a Gaussian mixture fitted to the candidate
  pool (``prior_components``, full covariances, in standardised units): with
  ``prior_weight = 1`` that is ``log p(w|v)`` up to a constant, so best-of-N approaches the
  posterior mode as N grows. Measured on the benchmark it lowers the pose error but raises the
  force error (docs/skills.md), so its default is 0 (the uncorrected scorer). The prior applies
  to ``infonce`` only.

(Groups bound the cost: all-pairs scoring of a whole batch grows with its square.)

Inputs are standardised with the training mean/std. Inference runs in numpy with the first layer
split into a ``v`` part (computed once per image) and a ``w`` part (one per candidate).
"""

from __future__ import annotations

import numpy as np
import torch
from numpy.typing import ArrayLike, NDArray
from torch import nn

from drake_us.skills.policy import W_DIM, PolicyError, _as_matrix, canonical_w

FloatArray = NDArray[np.float64]
N_RANGE = (1, 100_000)
OBJECTIVES = ("kernel", "similarity", "infonce")


class McBaseline:
    """MLP scorer of (v, w) pairs, and best-of-N sampling.

    Parameters:
        hidden: widths of the hidden layers (ReLU).
        n_candidates: default N of :meth:`predict`.
        epochs, batch_size, lr, weight_decay: training (AdamW) settings.
        group_size: candidates per contrastive choice (1 true + group_size - 1 mismatched).
        temperature: InfoNCE temperature.
        objective: ``kernel`` (regressed bounded similarity), ``similarity`` (regressed
            negative squared distance) or ``infonce`` (contrastive; see the module docstring).
        hard_negatives: near-miss candidates per true pair (``kernel``, ``similarity``).
        hard_scale: (low, high) standard deviations, in standardised units, of the near misses.
        kernel_width: width ``s`` of the ``kernel`` target ``exp(-d2 / 2 s^2)``, standardised
            units (root mean square per component of ``w``).
        prior_weight: weight of the pool density's log in the ranking (``infonce``; 0: off).
        prior_components: Gaussian components of that density.
        max_pool: at most this many training ``w`` are kept as the candidate pool (evenly spaced).
        seed: seeds initialisation, batching and candidate sampling.
    """

    def __init__(self, hidden: tuple[int, ...] = (256, 64), n_candidates: int = 50,
                 epochs: int = 10, batch_size: int = 256, group_size: int = 32,
                 lr: float = 1e-3, weight_decay: float = 1e-4, temperature: float = 1.0,
                 max_pool: int = 20000, seed: int = 0, objective: str = "kernel",
                 hard_negatives: int = 16, hard_scale: tuple[float, float] = (0.03, 1.0),
                 kernel_width: float = 0.5, prior_weight: float = 0.0,
                 prior_components: int = 16) -> None:
        self.hidden = tuple(int(h) for h in hidden)
        self.n_candidates = int(n_candidates)
        self.epochs = int(epochs)
        self.batch_size = int(batch_size)
        self.group_size = int(group_size)
        if self.group_size < 2 or not self.hidden or min(self.hidden) < 1:
            raise PolicyError("MC: group_size must be >= 2 and hidden widths >= 1")
        self.lr = float(lr)
        self.weight_decay = float(weight_decay)
        self.temperature = float(temperature)
        self.max_pool = int(max_pool)
        self.seed = int(seed)
        if objective not in OBJECTIVES:
            raise PolicyError(f"MC: objective must be one of {OBJECTIVES}, got {objective!r}")
        self.objective = objective
        self.hard_negatives = int(hard_negatives)
        lo, hi = (float(x) for x in hard_scale)
        if self.hard_negatives < 0 or not 0 < lo <= hi:
            raise PolicyError("MC: hard_negatives must be >= 0 and 0 < hard_scale[0] <= [1]")
        self.hard_scale = (lo, hi)
        self.kernel_width = float(kernel_width)
        if not (np.isfinite(self.kernel_width) and self.kernel_width > 0):
            raise PolicyError(f"MC: kernel_width must be finite and > 0, got {kernel_width!r}")
        self.prior_weight = float(prior_weight)
        self.prior_components = int(prior_components)
        if not (np.isfinite(self.prior_weight) and self.prior_weight >= 0) \
                or self.prior_components < 1:
            raise PolicyError("MC: prior_weight must be finite and >= 0, prior_components >= 1; "
                              f"got {prior_weight!r}, {prior_components!r}")
        self._fitted = False
        self._rng = np.random.default_rng(seed)

    def settings(self) -> dict:
        return {"hidden": list(self.hidden), "n_candidates": self.n_candidates,
                "epochs": self.epochs, "batch_size": self.batch_size,
                "group_size": self.group_size, "lr": self.lr,
                "weight_decay": self.weight_decay, "temperature": self.temperature,
                "max_pool": self.max_pool, "seed": self.seed, "objective": self.objective,
                "hard_negatives": self.hard_negatives, "hard_scale": list(self.hard_scale),
                "kernel_width": self.kernel_width, "prior_weight": self.prior_weight,
                "prior_components": self.prior_components}

    def _build(self, v_dim: int) -> nn.Sequential:
        layers: list[nn.Module] = []
        d = v_dim + W_DIM
        for h in self.hidden:
            layers += [nn.Linear(d, h), nn.ReLU()]
            d = h
        layers.append(nn.Linear(d, 1))
        return nn.Sequential(*layers)

    def fit(self, V: ArrayLike, W: ArrayLike, progress: bool = False) -> McBaseline:
        """Train on true pairs ``V [N, dv]``, ``W [N, 10]``; keeps a candidate pool of ``W``."""
        V = _as_matrix(V, np.shape(V)[-1], "V (image features)")
        W = canonical_w(_as_matrix(W, W_DIM, "W (quaternion + wrench)"))
        if V.shape[0] != W.shape[0] or V.shape[0] < 2:
            raise PolicyError(f"MC fit: need matching V, W with >= 2 rows, got {V.shape[0]} and "
                              f"{W.shape[0]}")
        self.v_mean_, self.v_scale_ = V.mean(0), np.where(V.std(0) > 1e-9, V.std(0), 1.0)
        self.w_mean_, self.w_scale_ = W.mean(0), np.where(W.std(0) > 1e-9, W.std(0), 1.0)
        g = torch.Generator().manual_seed(self.seed)
        torch.manual_seed(self.seed)
        net = self._build(V.shape[1])
        vt = torch.from_numpy((V - self.v_mean_) / self.v_scale_).float()
        wt = torch.from_numpy((W - self.w_mean_) / self.w_scale_).float()
        opt = torch.optim.AdamW(net.parameters(), lr=self.lr, weight_decay=self.weight_decay)
        n = vt.shape[0]
        g_size = min(self.group_size, n)
        bs = max(g_size, min(self.batch_size, n) // g_size * g_size)
        self.loss_history_: list[float] = []
        from tqdm import tqdm

        bar = tqdm(range(self.epochs), desc="MC scorer", disable=not progress)
        for _ in bar:
            perm = torch.randperm(n, generator=g)
            total, count = 0.0, 0
            for s in range(0, n - bs + 1, bs):
                idx = perm[s:s + bs].reshape(-1, g_size)
                if self.objective == "infonce":
                    scores = self._pair_scores(net, vt[idx], wt[idx]) / self.temperature
                    loss = nn.functional.cross_entropy(scores.reshape(-1, g_size),
                                                       torch.arange(g_size).repeat(idx.shape[0]))
                else:
                    loss = self._regression_loss(net, vt[idx], wt[idx], g)
                opt.zero_grad()
                loss.backward()
                opt.step()
                total += loss.detach().item() * bs
                count += bs
            self.loss_history_.append(total / max(count, 1))
            bar.set_postfix(loss=f"{self.loss_history_[-1]:.4f}")
        self._set_arrays([(lin.weight.detach().double().numpy(), lin.bias.detach().double().numpy())
                          for lin in net if isinstance(lin, nn.Linear)], V.shape[1])
        pool = np.linspace(0, n - 1, min(n, self.max_pool)).astype(np.int64)
        self.pool_ = W[pool]
        self.pool_log_prior_ = self._pool_log_prior() if self.prior_weight > 0 else None
        self._fitted = True
        return self

    def _pool_log_prior(self) -> FloatArray:
        """``log p̂(w)`` of every pool point: a Gaussian mixture fitted to the pool (standardised;
        deterministic in ``seed``)."""
        from sklearn.mixture import GaussianMixture

        z = (self.pool_ - self.w_mean_) / self.w_scale_
        k = min(self.prior_components, z.shape[0])
        if z.shape[0] < 2:
            return np.zeros(z.shape[0])
        gm = GaussianMixture(k, covariance_type="full", reg_covar=1e-4, random_state=self.seed)
        return gm.fit(z).score_samples(z)

    def _regression_loss(self, net: nn.Sequential, v: torch.Tensor, w: torch.Tensor,
                         g: torch.Generator) -> torch.Tensor:
        """The regressed objectives (``similarity``, ``kernel``) on the in-group and near-miss
        candidates of each true pair; ``v [G, n, dv]``, ``w [G, n, 10]`` standardised.

        ``d2 = |w_c - w_i|^2 / 10`` (mean square per standardised component). ``similarity``:
        squared error against ``-d2``. ``kernel``: binary cross-entropy of the score (a logit)
        against ``exp(-d2 / (2 kernel_width^2))``.
        """
        scores = self._pair_scores(net, v, w)  # [G, n, n]
        d2 = ((w[:, :, None, :] - w[:, None, :, :]) ** 2).sum(-1) / W_DIM
        loss = self._target_loss(scores, d2)
        if self.hard_negatives > 0:
            gg, n, _ = w.shape
            lo, hi = np.log(self.hard_scale[0]), np.log(self.hard_scale[1])
            sig = torch.exp(lo + (hi - lo) * torch.rand(gg, n, self.hard_negatives, 1,
                                                        generator=g))
            noise = torch.randn(gg, n, self.hard_negatives, W_DIM, generator=g) * sig
            cand = w[:, :, None, :] + noise  # [G, n, H, 10]
            first = net[0]
            dv = v.shape[-1]
            h = (v @ first.weight[:, :dv].T)[:, :, None, :] + cand @ first.weight[:, dv:].T \
                + first.bias
            s_hard = net[1:](h).squeeze(-1)  # [G, n, H]
            # Both sets weigh alike: near misses are what arg-max over many samples must rank.
            loss = 0.5 * loss + 0.5 * self._target_loss(s_hard, (noise ** 2).sum(-1) / W_DIM)
        return loss

    def _target_loss(self, scores: torch.Tensor, d2: torch.Tensor) -> torch.Tensor:
        if self.objective == "kernel":
            target = torch.exp(-d2 / (2.0 * self.kernel_width ** 2))
            return nn.functional.binary_cross_entropy_with_logits(scores, target)
        return ((scores + d2) ** 2).mean()

    @staticmethod
    def _pair_scores(net: nn.Sequential, v: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
        """All-pairs scores within groups: ``v [G, n, dv]``, ``w [G, n, 10]`` -> ``[G, n, n]``
        (row i of a group: image i against every candidate of the group)."""
        first = net[0]
        dv = v.shape[-1]
        h = (v @ first.weight[:, :dv].T)[:, :, None, :] \
            + (w @ first.weight[:, dv:].T)[:, None, :, :] + first.bias
        return net[1:](h).squeeze(-1)

    def _set_arrays(self, layers: list[tuple[np.ndarray, np.ndarray]], v_dim: int) -> None:
        self.layers_ = [(np.asarray(W, np.float64), np.asarray(b, np.float64)) for W, b in layers]
        W0, b0 = self.layers_[0]
        self.v_dim_ = int(v_dim)
        # Fold the standardisation into the first layer: raw v, w in, same score out.
        self._Av = (W0[:, :v_dim] / self.v_scale_[None]).T  # [dv, h]
        self._Aw = (W0[:, v_dim:] / self.w_scale_[None]).T  # [10, h]
        self._b0 = b0 - self._Av.T @ self.v_mean_ - self._Aw.T @ self.w_mean_

    # ------------------------------------------------------------------ state
    def get_params_arrays(self) -> dict[str, np.ndarray]:
        self._check_fitted()
        out = {"v_mean": self.v_mean_, "v_scale": self.v_scale_, "w_mean": self.w_mean_,
               "w_scale": self.w_scale_, "pool": self.pool_,
               "v_dim": np.array(self.v_dim_, dtype=np.int64)}
        if self.pool_log_prior_ is not None:
            out["pool_log_prior"] = self.pool_log_prior_
        for i, (W, b) in enumerate(self.layers_):
            out[f"layer{i}_weight"] = W
            out[f"layer{i}_bias"] = b
        return out

    @classmethod
    def from_arrays(cls, settings: dict, arrays: dict[str, np.ndarray]) -> McBaseline:
        settings = dict(settings)
        settings.setdefault("objective", "infonce")  # models saved before the objective existed
        mc = cls(**settings)
        need = {"v_mean", "v_scale", "w_mean", "w_scale", "pool", "v_dim"}
        missing = need - set(arrays)
        if missing:
            raise PolicyError(f"MC arrays: missing {sorted(missing)}")
        v_dim = int(arrays["v_dim"])
        dims = [v_dim + W_DIM, *mc.hidden, 1]
        layers = []
        for i in range(len(dims) - 1):
            W, b = arrays.get(f"layer{i}_weight"), arrays.get(f"layer{i}_bias")
            if W is None or b is None or np.shape(W) != (dims[i + 1], dims[i]) \
                    or np.shape(b) != (dims[i + 1],):
                raise PolicyError(f"MC arrays: layer {i} must be weight {(dims[i + 1], dims[i])} "
                                  f"and bias {(dims[i + 1],)}")
            layers.append((W, b))
        for k, a in arrays.items():
            if not np.all(np.isfinite(a)):
                raise PolicyError(f"MC arrays: {k} contains NaN or inf")
        if np.shape(arrays["pool"])[1:] != (W_DIM,) or len(arrays["pool"]) < 1:
            raise PolicyError(
                f"MC arrays: pool must be [N, {W_DIM}], got {np.shape(arrays['pool'])}")
        for k, n in (("v_mean", v_dim), ("v_scale", v_dim), ("w_mean", W_DIM), ("w_scale", W_DIM)):
            if np.shape(arrays[k]) != (n,):
                raise PolicyError(f"MC arrays: {k} must have shape ({n},)")
        mc.v_mean_, mc.v_scale_ = np.asarray(arrays["v_mean"], float), np.asarray(
            arrays["v_scale"], float)
        mc.w_mean_, mc.w_scale_ = np.asarray(arrays["w_mean"], float), np.asarray(
            arrays["w_scale"], float)
        mc.pool_ = np.asarray(arrays["pool"], np.float64)
        if "pool_log_prior" in arrays:
            mc.pool_log_prior_ = np.asarray(arrays["pool_log_prior"], np.float64)
            if mc.pool_log_prior_.shape != (len(mc.pool_),):
                raise PolicyError(f"MC arrays: pool_log_prior must have shape ({len(mc.pool_)},)")
        else:  # saved without it (prior off, or before the option): fitted when first needed
            mc.pool_log_prior_ = None
        mc._set_arrays(layers, v_dim)
        mc._fitted = True
        return mc

    def _check_fitted(self) -> None:
        if not self._fitted:
            raise PolicyError("McBaseline is not fitted: call fit() or load a model")

    # ------------------------------------------------------------------ online stage
    def score(self, V: ArrayLike, candidates: ArrayLike) -> FloatArray:
        """Scores ``[B, N]`` of candidates ``[B, N, 10]`` (or shared ``[N, 10]``) for ``V``."""
        self._check_fitted()
        V = _as_matrix(V, self.v_dim_, "V (image features)")
        c = np.asarray(candidates, dtype=np.float64)
        hv = V @ self._Av + self._b0  # [B, h]
        hw = c @ self._Aw  # [N, h] or [B, N, h]
        h = np.maximum(hv[:, None, :] + (hw[None] if hw.ndim == 2 else hw), 0.0)
        layers = self.layers_[1:]
        for i, (W, b) in enumerate(layers):
            h = h @ W.T + b
            if i < len(layers) - 1:
                np.maximum(h, 0.0, out=h)
        return h[..., 0]

    def predict(self, V: ArrayLike, n_candidates: int | None = None,
                rng: np.random.Generator | None = None) -> tuple[FloatArray, FloatArray]:
        """Best of N candidates per row of ``V [B, dv]``: ``(w [B, 10], score [B])``.

        Candidates are drawn with replacement from the training pool, independently per row,
        from ``rng`` (default: the instance's own seeded generator).
        """
        self._check_fitted()
        n = self.n_candidates if n_candidates is None else int(n_candidates)
        if not N_RANGE[0] <= n <= N_RANGE[1]:
            raise PolicyError(f"MC: n_candidates must be in {N_RANGE[0]}..{N_RANGE[1]}, got {n}")
        V = _as_matrix(V, self.v_dim_, "V (image features)")
        g = self._rng if rng is None else rng
        idx = g.integers(0, self.pool_.shape[0], size=(V.shape[0], n))
        cand = self.pool_[idx]  # [B, N, 10]
        s = self.score(V, cand)
        if self.objective == "infonce" and self.prior_weight > 0:
            if self.pool_log_prior_ is None:
                self.pool_log_prior_ = self._pool_log_prior()
            s = s + self.prior_weight * self.pool_log_prior_[idx]  # -> log p(w|v) + const
        best = np.argmax(s, axis=1)
        rows = np.arange(V.shape[0])
        return cand[rows, best], s[rows, best]
