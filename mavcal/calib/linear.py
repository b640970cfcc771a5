"""Known-reference linear model y = M @ x + o (the paper's eq. 2), by generalised least squares.

The paper regresses the reference on the raw readings (x = K y + b). We fit the forward model
instead, whitened by each point's own covariance: that is the maximum-likelihood estimate when the
noise is in the readings, and for noise-free data both forms give the same K = inv(M), b = -K o.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Covariances are floored at this fraction of the typical reading, so noise-free data stays solvable.
COV_FLOOR_REL = 1e-9

FORWARD_NAMES = tuple(f"M{i + 1}{j + 1}" for i in range(3) for j in range(3)) + ("o1", "o2", "o3")


def floored(cov: np.ndarray, y: np.ndarray) -> np.ndarray:
    """(N, 3, 3) covariances with a tiny isotropic floor relative to the readings' scale."""
    scale = float(np.median(np.linalg.norm(np.asarray(y, float), axis=1))) or 1.0
    return np.asarray(cov, float) + np.eye(3) * (COV_FLOOR_REL * scale) ** 2


def whitener(cov: np.ndarray) -> np.ndarray:
    """(N, 3, 3) inverse Cholesky factors: W @ r has unit covariance when cov(r) = cov."""
    return np.linalg.inv(np.linalg.cholesky(cov))


@dataclass(frozen=True)
class LinearFit:
    M: np.ndarray
    o: np.ndarray
    jac: np.ndarray  #: whitened design matrix over FORWARD_NAMES
    design: np.ndarray  #: unweighted design matrix: what the plan alone makes observable
    residuals: np.ndarray  #: (N, 3) whitened
    raw_residuals: np.ndarray  #: (N, 3) SI


def fit_forward(x: np.ndarray, y: np.ndarray, cov: np.ndarray) -> LinearFit:
    """GLS of y_i = M x_i + o with cov(y_i) = cov[i]; x (N, 3) references, y (N, 3) readings."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    n = len(x)
    design = np.zeros((n, 3, 12))
    for r in range(3):
        design[:, r, 3 * r : 3 * r + 3] = x
        design[:, r, 9 + r] = 1.0
    w = whitener(floored(cov, y))
    a = np.einsum("nij,njk->nik", w, design).reshape(3 * n, 12)
    rhs = np.einsum("nij,nj->ni", w, y).reshape(3 * n)
    theta, *_ = np.linalg.lstsq(a, rhs, rcond=None)
    m, o = theta[:9].reshape(3, 3), theta[9:]
    raw = y - x @ m.T - o
    plain = design.reshape(3 * n, 12)
    return LinearFit(M=m, o=o, jac=a, design=plain, residuals=np.einsum("nij,nj->ni", w, raw), raw_residuals=raw)
