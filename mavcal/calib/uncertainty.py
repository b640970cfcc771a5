"""Uncertainty of a fit: covariance from the Jacobian, the noise-only Cramér-Rao bound, observability.

Every fit in mavcal.calib is a (weighted) least-squares problem whose residuals are whitened by the
measurement noise, so ``inv(J.T @ J)`` is the noise-only Cramér-Rao bound at the estimate; the
reported covariance is that bound scaled by ``max(1, chi2_red)`` so unmodelled errors (a rig's
encoder errors) widen the sigma instead of hiding. Parameters are then carried over to the
(K, b) of ``y_cal = K @ y_raw + b`` by a numeric Jacobian.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from mavcal.errors import FitQualityError

#: Above this condition number (of the column-normalised Jacobian) a parameter is poorly observable.
COND_WARN = 1e5

KB_NAMES = tuple(f"K{i + 1}{j + 1}" for i in range(3) for j in range(3)) + ("b1", "b2", "b3")


def kb_vector(k: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(K row-major, b) as one 12-vector, the order of every covariance in a SensorFit."""
    return np.concatenate([np.asarray(k, float).ravel(), np.asarray(b, float)])


def numeric_jacobian(fun: Callable[[np.ndarray], np.ndarray], x: np.ndarray, rel_step: float = 1e-6) -> np.ndarray:
    """Central-difference Jacobian of a smooth vector function."""
    x = np.asarray(x, float)
    f0 = np.asarray(fun(x), float)
    jac = np.empty((f0.size, x.size))
    for i in range(x.size):
        h = rel_step * max(1.0, abs(x[i]))
        xp, xm = x.copy(), x.copy()
        xp[i] += h
        xm[i] -= h
        jac[:, i] = (np.asarray(fun(xp), float) - np.asarray(fun(xm), float)) / (2 * h)
    return jac


def propagate(fun: Callable[[np.ndarray], np.ndarray], x: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """First-order covariance of fun(x) given cov(x); outputs touched by an unobservable input are inf."""
    jac = numeric_jacobian(fun, x)
    bad = ~np.isfinite(np.diag(cov))
    finite = np.where(np.isfinite(cov), cov, 0.0)
    finite[bad, :] = 0.0
    finite[:, bad] = 0.0
    out = jac @ finite @ jac.T
    touched = np.any(np.abs(jac[:, bad]) > 1e-12, axis=1) if bad.any() else np.zeros(len(out), bool)
    out[touched, :] = np.inf
    out[:, touched] = np.inf
    return out


def kb_covariances(
    to_kb: Callable[[np.ndarray], np.ndarray],
    theta: np.ndarray,
    jac: np.ndarray,
    jac_noise_only: np.ndarray,
    residuals: np.ndarray,
    dof: int,
) -> tuple[np.ndarray, np.ndarray, float]:
    """(cov, crb, chi2_red) over (K, b) from whitened Jacobians over the fit's own parameters theta.

    ``jac`` holds the fit's full weighting (reference errors included), ``jac_noise_only`` the
    sensor noise alone; ``dof`` is the number of independent residuals minus parameters.
    """
    chi2_red = float(np.sum(np.asarray(residuals) ** 2) / dof) if dof > 0 else float("nan")
    crb = propagate(to_kb, theta, information_inverse(jac_noise_only))
    cov = propagate(to_kb, theta, information_inverse(jac)) * max(1.0, chi2_red if np.isfinite(chi2_red) else 1.0)
    return cov, crb, chi2_red


def information_inverse(jac: np.ndarray) -> np.ndarray:
    """inv(J.T J) of whitened residuals; infinite variance for parameters in an unobservable direction."""
    n = jac.shape[1]
    _, s, vt = np.linalg.svd(jac, full_matrices=jac.shape[0] < n)  # thin: U of a long J is huge
    s_full = np.zeros(n)
    s_full[: s.size] = s
    ok = s_full > s_full[0] * 1e-12
    cov = (vt[ok].T / s_full[ok] ** 2) @ vt[ok]
    if not ok.all():
        weak = np.abs(vt[~ok]).max(axis=0) > 1e-6
        cov[weak, :] = np.inf
        cov[:, weak] = np.inf
    return cov


def condition_number(jac: np.ndarray) -> float:
    """Condition number of J after scaling every column to unit norm (units drop out)."""
    norms = np.linalg.norm(jac, axis=0)
    if jac.shape[0] < jac.shape[1] or np.any(norms == 0):
        return float("inf")
    s = np.linalg.svd(jac / norms, compute_uv=False)
    return float(s[0] / s[-1]) if s[-1] > 0 else float("inf")


def observability_warnings(jac: np.ndarray, names: tuple[str, ...], what: str) -> list[str]:
    """A warning naming the parameters a plan leaves poorly observable, with the condition number."""
    cond = condition_number(jac)
    if cond < COND_WARN:
        return []
    norms = np.linalg.norm(jac, axis=0)
    norms = np.where(norms == 0, 1.0, norms)
    _, s, vt = np.linalg.svd(jac / norms, full_matrices=jac.shape[0] < jac.shape[1])
    n_weak = max(1, jac.shape[1] - int(np.sum(s > s[0] / COND_WARN)))
    weak = np.linalg.norm(vt[-n_weak:], axis=0)  # how much of each parameter lies in the weak subspace
    culprits = [n for n, w in zip(names, weak, strict=True) if w > 0.5]
    return [
        f"{what}: poorly observable with these poses (condition number {cond:.3g}); "
        f"unresolved: {', '.join(culprits) or 'several parameters'}"
    ]


def require_spread(points: np.ndarray, what: str, min_ratio: float = 0.02) -> None:
    """FitQualityError unless the readings spread in all three directions by at least ``min_ratio`` of
    their typical magnitude (RMS along the weakest direction): a rig that did not move, or moved in a
    plane only, leaves a scale or offset unobservable."""
    pts = np.asarray(points, float)
    s = np.linalg.svd(pts - pts.mean(axis=0), compute_uv=False)
    scale = float(np.median(np.linalg.norm(pts, axis=1))) or 1.0
    ratio = s[-1] / np.sqrt(len(pts)) / scale if len(pts) >= 4 else 0.0
    if ratio < min_ratio:
        raise FitQualityError(
            f"{what}: the readings span too few directions (weakest spread {ratio:.1e} of the field); "
            "did the rig move between poses, and about more than one axis?"
        )


def mad_outliers(scores: np.ndarray, k: float = 5.0, floor: float = 4.0) -> np.ndarray:
    """Indices whose score (a whitened residual, ~1 for noise) lies beyond median + k*MAD and the floor."""
    scores = np.asarray(scores, float)
    med = np.median(scores)
    mad = 1.4826 * np.median(np.abs(scores - med))
    return np.flatnonzero(scores > max(med + k * mad, floor))
