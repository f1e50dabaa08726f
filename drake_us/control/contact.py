"""Online estimate of the probe-tissue contact stiffness and damping along the probe axis.

The contact is modelled as a linear spring-damper along the probe's beam axis ``z_P``::

    fz = k · d + b · ḋ + c

with ``fz`` the measured normal force (N, the wrench's ``fz`` in T: the force the probe applies to
the patient, pressing > 0), ``d`` the probe-face displacement along the probe axis (m, any fixed
origin: the offset ``c`` absorbs where the skin is), ``ḋ`` its rate (m/s), ``k`` the stiffness
(N/m), ``b`` the damping (N·s/m) and ``c`` the offset (N).

``θ = (k, b, c)`` is estimated by exponentially weighted least squares with a prior, in
information form (a 3×3 matrix and a 3-vector, so no covariance wind-up)::

    Λ ← λ Λ + (1 − λ) Λ₀ + φ φᵀ / σ²        η ← λ η + (1 − λ) Λ₀ θ₀ + φ fz / σ²        θ = Λ⁻¹ η

with regressor ``φ = (d, ḋ, 1)``, forgetting factor ``λ``, prior ``θ₀`` with information ``Λ₀``
and measurement noise ``σ``. The ``(1 − λ) Λ₀`` term ("stabilised forgetting") keeps ``Λ ≥ Λ₀``
at all times: without excitation (the probe held still) the estimate relaxes toward the prior
instead of drifting. ``k`` and ``b`` are projected onto configured bounds after every update.

Samples are used only in contact (``fz`` above a threshold): out of contact the force is zero
whatever the displacement, which is not the model. On every new contact the offset prior is
re-seeded so that the prior model passes through the first contact sample.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from drake_us.control.config import ContactEstimatorConfig
from drake_us.control.kernels import estimator_update

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class ContactEstimate:
    """Current contact model: ``fz ≈ stiffness · d + damping · ḋ + offset`` (N/m, N·s/m, N)."""

    stiffness: float
    damping: float
    offset: float
    #: Whether the last sample was in contact (and used).
    in_contact: bool
    #: Number of contact samples used since construction or ``reset``.
    samples: int


class ContactStiffnessEstimator:
    """Recursive (forgetting) least-squares estimate of contact stiffness and damping.

    Deterministic, no allocation beyond 3×3 arrays per update; call ``update`` once per control
    tick with the probe displacement along its axis, its rate and the measured normal force.
    """

    def __init__(self, config: ContactEstimatorConfig | None = None) -> None:
        self.config = config or ContactEstimatorConfig()
        c = self.config
        self._prior_info = np.diag(
            [c.stiffness_prior_std**-2, c.damping_prior_std**-2, c.offset_prior_std**-2]
        )
        self.reset()

    def reset(self) -> None:
        """Back to the prior; forgets all samples."""
        c = self.config
        self._theta0 = np.array([c.stiffness_prior, c.damping_prior, 0.0])
        self._info = self._prior_info.copy()
        self._eta = self._prior_info @ self._theta0
        self._theta = self._theta0.copy()
        self._in_contact = False
        self._samples = 0

    @property
    def estimate(self) -> ContactEstimate:
        k, b, off = self._theta.tolist()
        return ContactEstimate(k, b, off, self._in_contact, self._samples)

    def update(self, displacement: float, velocity: float, force: float) -> ContactEstimate:
        """Adds one sample: displacement d (m) and rate ḋ (m/s) along the probe axis, normal force
        fz (N). Non-finite samples are rejected (ValueError): the caller's fault handling decides.
        """
        d, dd, f = float(displacement), float(velocity), float(force)
        if not (math.isfinite(d) and math.isfinite(dd) and math.isfinite(f)):
            raise ValueError(
                f"ContactStiffnessEstimator.update: non-finite sample d={d}, ḋ={dd}, fz={f}"
            )
        c = self.config
        if f < c.contact_threshold:
            self._in_contact = False
            return self.estimate
        if not self._in_contact:
            # New contact: the offset prior makes the current (k, b) pass through this sample,
            # so the first samples refine k instead of being explained away by c.
            k, b, _ = self._theta
            self._theta0 = np.array([c.stiffness_prior, c.damping_prior, f - k * d - b * dd])
            self._eta = self._eta + self._info @ (
                np.array([0.0, 0.0, (f - k * d - b * dd) - self._theta[2]])
            )
            self._in_contact = True
        (k_lo, k_hi), (b_lo, b_hi) = c.stiffness_bounds, c.damping_bounds
        estimator_update(self._info, self._eta, self._theta0, self._theta, self._prior_info,
                         float(c.forgetting), float(c.noise_std) ** -2, float(k_lo), float(k_hi),
                         float(b_lo), float(b_hi), d, dd, f)
        self._samples += 1
        return self.estimate

    def to_vector(self) -> FloatArray:
        """State as a flat vector (for a Drake context): info (9), eta (3), theta0 (3), theta (3),
        in_contact, samples — 20 entries."""
        out = np.empty(20)
        out[:9] = self._info.ravel()
        out[9:12] = self._eta
        out[12:15] = self._theta0
        out[15:18] = self._theta
        out[18], out[19] = float(self._in_contact), float(self._samples)
        return out

    def set_from_vector(self, x: FloatArray) -> None:
        """Inverse of ``to_vector``."""
        a = np.asarray(x, dtype=np.float64)
        if a.shape != (20,) or not np.isfinite(a).all():
            raise ValueError(f"ContactStiffnessEstimator state: expected 20 finite values, got {a}")
        self._info = a[:9].reshape(3, 3).copy()
        self._eta = a[9:12].copy()
        self._theta0 = a[12:15].copy()
        self._theta = a[15:18].copy()
        self._in_contact = bool(a[18] > 0.5)
        self._samples = int(a[19])
