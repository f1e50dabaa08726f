#!/usr/bin/env python
"""Fits the rational ``erf`` of ``drake_us.skills.kernels`` (not a test; prints coefficients).

``erf(x) ≈ x · P(x²) / Q(x²)`` on ``[0, 4]`` (odd, clamped beyond 4), ``P`` of degree 6 and
``Q`` of degree 5 with ``Q(0) = 1``, by least squares on ``x · P(u) − erf(x) · (Q(u) − 1) =
erf(x)`` reweighted by ``1 / Q`` (which makes it the least-squares fit of the ratio itself),
then the largest absolute error against ``scipy.special.erf`` over ``[-8, 8]`` and of the
shipped coefficients.

    .venv/bin/python benchmarks/fit_erf.py
"""

from __future__ import annotations

import numpy as np
from scipy.special import erf

from drake_us.skills.kernels import _ERF_P, _ERF_Q


def fit(deg_p: int = 6, deg_q: int = 5, iters: int = 10) -> tuple[np.ndarray, np.ndarray]:
    x = np.sort(np.concatenate([2.0 + 2.0 * np.cos(np.linspace(0.0, np.pi, 4000)),
                                np.linspace(0.0, 4.0, 4000)]))
    y = erf(x)
    u = x * x
    wts = np.ones_like(x)
    for _ in range(iters):
        a = np.concatenate([x[:, None] * u[:, None] ** np.arange(deg_p + 1),
                            -y[:, None] * u[:, None] ** np.arange(1, deg_q + 1)], axis=1)
        c, *_ = np.linalg.lstsq(a * wts[:, None], y * wts, rcond=None)
        p, q = c[:deg_p + 1], np.r_[1.0, c[deg_p + 1:]]
        wts = 1.0 / np.abs(np.polyval(q[::-1], u))
    return p, q


def max_error(p, q) -> float:
    xs = np.linspace(-8.0, 8.0, 400001)
    z = np.clip(xs, -4.0, 4.0)
    u = z * z
    return float(np.abs(z * np.polyval(np.asarray(p)[::-1], u)
                        / np.polyval(np.asarray(q)[::-1], u) - erf(xs)).max())


def main() -> None:
    p, q = fit()
    np.set_printoptions(precision=17)
    print("P:", repr(p))
    print("Q:", repr(q))
    print(f"fitted: max |error| {max_error(p, q):.2e}; shipped: {max_error(_ERF_P, _ERF_Q):.2e}")


if __name__ == "__main__":
    main()
