"""Interactive imitation (DAgger) for the relative-target skill: the numerics, no simulator.

DAgger (Ross, Gordon & Bagnell 2011) runs the learned policy, asks the expert what it would do in
the states the *policy* reaches, and refits on the demonstrations plus those aggregated labels.
Here the expert is the synthetic sonographer (``drake_us.demos.strategy``) running as a *shadow*
beside the learned skill in the Drake loop (``drake_us.systems.dagger``): it reads the same label
maps and the measured probe pose, starts its examination from the measured angles when the
supervisor enters SCAN, and keeps its own plan (phase, search memory, commanded angles) while the
learned skill drives. Its command is never applied.

The label of tick ``t`` is the node of a relative model (``drake_us.skills.targets``) with the
expert's plan in place of the demonstration's future pose::

    v_t (40, the encoder's feature of the image the skill saw at t)
    q_rel = q_SP_measured(t)⁻¹ ⊗ q_SP_expert(t + H)      (canonical, w >= 0)
    wrench = expert's wrench command at t + H              (0, 0, f, 0, 0, 0) N in T

i.e. "from where the probe is now, the rotation (in the probe's own axes) to where the expert
would have it H s from now, and the force it would press with then". The label map is read only
by the expert, while collecting; the refitted policy sees images only.

``aggregate_nodes`` mixes the demonstrations' nodes with the aggregated DAgger nodes (evenly
spaced demonstration nodes, so that the DAgger nodes make at least a given share of the fit), and
``refit_policy`` fits a fresh ``GmmSkillPolicy`` with the base policy's settings on them.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from drake_us.geometry import quat_canonical, quat_geodesic_deg, quat_relative
from drake_us.skills.policy import GmmSkillPolicy

W_DIM = 10
#: The settings a refitted policy copies from the base policy.
POLICY_PARAMS = ("n_components", "reg_covar", "n_init", "max_iter", "tol", "init_params",
                 "m_sigma", "reading", "condition_on_state", "seed")


class DaggerError(ValueError):
    """Bad DAgger input (shapes, horizons, fractions); the message names it."""


def expert_relative_targets(q_measured: ArrayLike, q_expert: ArrayLike, f_expert: ArrayLike,
                            episode: ArrayLike, horizon: int, usable: ArrayLike | None = None,
                            max_angle_deg: float | None = None
                            ) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """The DAgger labels of a sequence of policy ticks (see the module docstring).

    Args:
      q_measured: ``[N, 4]`` measured probe orientation q_SP (w, x, y, z) at each tick.
      q_expert: ``[N, 4]`` the shadow expert's commanded q_SP after reading tick's image.
      f_expert: ``[N]`` the expert's commanded normal force (N).
      episode: ``[N]`` episode id per tick; ticks of an episode consecutive, in time order.
      horizon: look-ahead in ticks (>= 1), the model's ``H`` at the image rate.
      usable: ``[N]`` bool, ticks that may be a node's start or end (e.g. SCAN phase with a
        valid feature); default all.
      max_angle_deg: drop nodes whose rotation exceeds this (deg; the shadow's plan can run far
        from where the learner took the probe); None keeps all.

    Returns ``(rows, W)``: the ticks ``t`` with ``t`` and ``t + horizon`` usable and in the same
    episode, and ``[len(rows), 10]`` targets ``(q_rel, 0, 0, f_expert(t + h), 0, 0, 0)``.
    """
    qm = np.asarray(q_measured, dtype=np.float64)
    qe = np.asarray(q_expert, dtype=np.float64)
    f = np.asarray(f_expert, dtype=np.float64).reshape(-1)
    ep = np.asarray(episode).reshape(-1)
    n = qm.shape[0] if qm.ndim == 2 else -1
    if qm.shape != (n, 4) or qe.shape != (n, 4) or f.shape != (n,) or ep.shape != (n,):
        raise DaggerError(f"expert_relative_targets: q_measured and q_expert must be [N, 4], "
                          f"f_expert and episode [N]; got {qm.shape}, {qe.shape}, {f.shape}, "
                          f"{ep.shape}")
    ok = np.ones(n, bool) if usable is None else np.asarray(usable, dtype=bool).reshape(-1)
    if ok.shape != (n,):
        raise DaggerError(f"expert_relative_targets: usable must be [{n}], got {ok.shape}")
    if isinstance(horizon, bool) or int(horizon) != horizon or horizon < 1:
        raise DaggerError(f"expert_relative_targets: horizon must be an integer >= 1 tick, "
                          f"got {horizon!r}")
    if max_angle_deg is not None and not (np.isfinite(max_angle_deg) and max_angle_deg > 0):
        raise DaggerError(f"expert_relative_targets: max_angle_deg must be > 0, got "
                          f"{max_angle_deg!r}")
    h = int(horizon)
    finite = (np.all(np.isfinite(qm), axis=1) & np.all(np.isfinite(qe), axis=1)
              & np.isfinite(f) & (np.linalg.norm(qm, axis=1) > 1e-9)
              & (np.linalg.norm(qe, axis=1) > 1e-9))
    ok = ok & finite
    if n <= h:
        return np.zeros(0, np.int64), np.zeros((0, W_DIM))
    rows = np.flatnonzero((ep[:-h] == ep[h:]) & ok[:-h] & ok[h:]).astype(np.int64)
    a = qm[rows] / np.linalg.norm(qm[rows], axis=1, keepdims=True)
    b = qe[rows + h] / np.linalg.norm(qe[rows + h], axis=1, keepdims=True)
    q_rel = quat_canonical(quat_relative(a, b))
    W = np.zeros((rows.size, W_DIM))
    W[:, :4] = q_rel
    W[:, 6] = f[rows + h]
    if max_angle_deg is not None and rows.size:
        ang = quat_geodesic_deg(np.tile([1.0, 0, 0, 0], (rows.size, 1)), q_rel)
        keep = np.asarray(ang) <= max_angle_deg
        rows, W = rows[keep], W[keep]
    return rows, W


def aggregate_nodes(V_demo: ArrayLike, W_demo: ArrayLike, V_dagger: ArrayLike,
                    W_dagger: ArrayLike, *, max_nodes: int | None = None,
                    dagger_fraction: float = 0.0
                    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]]:
    """Demonstration nodes + DAgger nodes for one fit.

    Every DAgger node is kept (at most ``max_nodes`` of them, evenly spaced); the demonstration
    nodes are evenly spaced down to ``min(max_nodes - n_dagger, n_dagger (1 - f) / f)`` for
    ``f = dagger_fraction`` (0: keep as many as ``max_nodes`` allows), so that the DAgger nodes
    are at least that share of the fit. Returns ``(V, W, is_dagger)``.
    """
    Vd, Wd = np.asarray(V_demo, np.float64), np.asarray(W_demo, np.float64)
    Va, Wa = np.asarray(V_dagger, np.float64), np.asarray(W_dagger, np.float64)
    if Vd.ndim != 2 or Wd.shape != (Vd.shape[0], W_DIM):
        raise DaggerError(f"aggregate_nodes: demonstration nodes V [N, d], W [N, 10]; got "
                          f"{Vd.shape}, {Wd.shape}")
    if Va.shape[0] == 0:
        Va = np.zeros((0, Vd.shape[1]))
        Wa = np.zeros((0, W_DIM))
    if Va.ndim != 2 or Va.shape[1] != Vd.shape[1] or Wa.shape != (Va.shape[0], W_DIM):
        raise DaggerError(f"aggregate_nodes: DAgger nodes must be [M, {Vd.shape[1]}] and "
                          f"[M, 10] like the demonstrations'; got {Va.shape}, {Wa.shape}")
    if not (0.0 <= dagger_fraction < 1.0):
        raise DaggerError(f"aggregate_nodes: dagger_fraction must be in [0, 1), got "
                          f"{dagger_fraction!r}")
    if max_nodes is not None and max_nodes < 2:
        raise DaggerError(f"aggregate_nodes: max_nodes must be >= 2, got {max_nodes!r}")
    m = Va.shape[0]
    if max_nodes is not None and m > max_nodes // 2:
        sel = np.linspace(0, m - 1, max_nodes // 2).astype(np.int64)
        Va, Wa, m = Va[sel], Wa[sel], sel.size
    n_demo = Vd.shape[0]
    if max_nodes is not None:
        n_demo = min(n_demo, max_nodes - m)
    if dagger_fraction > 0 and m > 0:
        n_demo = min(n_demo, int(np.ceil(m * (1.0 - dagger_fraction) / dagger_fraction)))
    n_demo = max(n_demo, 0)
    g = np.linspace(0, Vd.shape[0] - 1, n_demo).astype(np.int64) if n_demo < Vd.shape[0] \
        else np.arange(Vd.shape[0])
    V = np.concatenate([Vd[g], Va])
    W = np.concatenate([Wd[g], Wa])
    is_dagger = np.r_[np.zeros(g.size, bool), np.ones(m, bool)]
    return V, W, is_dagger


def refit_policy(base: GmmSkillPolicy, V: ArrayLike, W: ArrayLike) -> GmmSkillPolicy:
    """A fresh ``GmmSkillPolicy`` with ``base``'s settings (K, regularisation, m-sigma, seed)
    fitted on the nodes ``(V, W)``."""
    if getattr(base, "condition_on_state", False):
        raise DaggerError("refit_policy: DAgger nodes are (v, w_rel); a state-conditioned base "
                          "policy is not supported")
    kw = {k: getattr(base, k) for k in POLICY_PARAMS}
    return GmmSkillPolicy(**kw).fit(V, W)


@dataclass
class DaggerNodes:
    """Aggregated DAgger nodes: features ``V [M, d]``, targets ``W [M, 10]``, and per node the
    round (1, 2, ...), volunteer and placement case of the episode it came from."""

    V: NDArray[np.float64]
    W: NDArray[np.float64]
    round: NDArray[np.int64]
    volunteer: NDArray[np.int64]
    case: NDArray[np.int64]

    @classmethod
    def empty(cls, dim: int) -> DaggerNodes:
        z = np.zeros(0, np.int64)
        return cls(np.zeros((0, dim)), np.zeros((0, W_DIM)), z, z.copy(), z.copy())

    def __len__(self) -> int:
        return int(self.V.shape[0])

    def extend(self, V, W, round_: int, volunteer: int, case: int) -> DaggerNodes:
        V = np.asarray(V, np.float64).reshape(-1, self.V.shape[1])
        W = np.asarray(W, np.float64).reshape(-1, W_DIM)
        if V.shape[0] != W.shape[0]:
            raise DaggerError(f"DaggerNodes.extend: {V.shape[0]} features, {W.shape[0]} targets")
        k = V.shape[0]
        return DaggerNodes(np.concatenate([self.V, V]), np.concatenate([self.W, W]),
                           np.r_[self.round, np.full(k, round_)].astype(np.int64),
                           np.r_[self.volunteer, np.full(k, volunteer)].astype(np.int64),
                           np.r_[self.case, np.full(k, case)].astype(np.int64))

    def save(self, path: str | Path) -> Path:
        p = Path(path)
        np.savez_compressed(p, V=self.V, W=self.W, round=self.round, volunteer=self.volunteer,
                            case=self.case)
        return p

    @classmethod
    def load(cls, path: str | Path) -> DaggerNodes:
        p = Path(path)
        try:
            with np.load(p, allow_pickle=False) as z:
                d = {k: np.asarray(z[k]) for k in ("V", "W", "round", "volunteer", "case")}
        except (OSError, KeyError, ValueError) as e:
            raise DaggerError(f"{p}: not a DAgger node file ({e})") from None
        n = d["V"].shape[0]
        if d["V"].ndim != 2 or d["W"].shape != (n, W_DIM) or any(
                d[k].shape != (n,) for k in ("round", "volunteer", "case")):
            raise DaggerError(f"{p}: inconsistent DAgger node arrays")
        return cls(d["V"].astype(np.float64), d["W"].astype(np.float64),
                   d["round"].astype(np.int64), d["volunteer"].astype(np.int64),
                   d["case"].astype(np.int64))
