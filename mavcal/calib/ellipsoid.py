"""Reference-free magnitude fit: the points y lie on an ellipsoid, ``|S @ y + c| = radius``.

S is symmetric positive definite (6 numbers) and c a 3-vector: exactly what a field of known
magnitude (gravity, the earth's field) tells about a sensor without knowing its attitude. The
residual is squared (the paper's eq. 3 lacks the square), started from an algebraic quadric fit,
then refined by Levenberg-Marquardt (scipy.optimize.least_squares). ``diagonal=True`` gives
ArduPilot's axis-aligned fit (offset and diagonal scale only).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import sqrtm
from scipy.optimize import least_squares

SYM_INDEX = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))
ELLIPSOID_NAMES = ("S11", "S12", "S13", "S22", "S23", "S33", "c1", "c2", "c3")


def sym_from6(p: np.ndarray) -> np.ndarray:
    s = np.empty((3, 3))
    for v, (i, j) in zip(p, SYM_INDEX, strict=True):
        s[i, j] = s[j, i] = v
    return s


def sym_to6(s: np.ndarray) -> np.ndarray:
    return np.array([s[i, j] for i, j in SYM_INDEX])


@dataclass(frozen=True)
class EllipsoidFit:
    S: np.ndarray  #: (3, 3) symmetric
    c: np.ndarray  #: (3,)
    jac: np.ndarray  #: whitened Jacobian at the solution, over ELLIPSOID_NAMES (or its diagonal subset)
    residuals: np.ndarray  #: (N,) whitened |S y + c| - radius
    names: tuple[str, ...]


def algebraic_start(y: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """S, c from a linear quadric fit; a sphere about the origin scaled to radius when that fails.

    The fallback suits an accelerometer (offsets are small against g) and too-few-point cases.
    """
    y = np.asarray(y, float)
    if len(y) >= 9:
        centre = y.mean(axis=0)
        x, yy, z = (y - centre).T
        d = np.stack([x * x, yy * yy, z * z, 2 * x * yy, 2 * x * z, 2 * yy * z, 2 * x, 2 * yy, 2 * z], axis=1)
        v, *_ = np.linalg.lstsq(d, np.ones(len(y)), rcond=None)
        a = np.array([[v[0], v[3], v[4]], [v[3], v[1], v[5]], [v[4], v[5], v[2]]])
        if np.all(np.linalg.eigvalsh(a) > 0):
            y0 = -np.linalg.solve(a, v[6:])
            k = 1.0 + y0 @ a @ y0
            if k > 0:
                s = np.real(sqrtm(a / k)) * radius
                s = 0.5 * (s + s.T)
                return s, -s @ (y0 + centre)
    return np.eye(3) * radius / np.mean(np.linalg.norm(y, axis=1)), np.zeros(3)


def fit_ellipsoid(
    y: np.ndarray, sigma: np.ndarray, radius: float, *, diagonal: bool = False, start: tuple | None = None
) -> EllipsoidFit:
    """Weighted fit of |S y + c| = radius; ``sigma`` (N,) is each point's radial standard deviation."""
    y = np.asarray(y, float)
    sigma = np.asarray(sigma, float)
    s0, c0 = start if start is not None else algebraic_start(y, radius)
    diag_idx = [0, 3, 5]

    def unpack(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if diagonal:
            return np.diag(p[:3]), p[3:]
        return sym_from6(p[:6]), p[6:]

    def residuals(p: np.ndarray) -> np.ndarray:
        s, c = unpack(p)
        return (np.linalg.norm(y @ s.T + c, axis=1) - radius) / sigma

    p0 = np.concatenate([np.diag(s0), c0]) if diagonal else np.concatenate([sym_to6(s0), c0])
    method = "lm" if len(y) >= p0.size else "trf"
    sol = least_squares(residuals, p0, method=method, x_scale="jac", xtol=1e-15, ftol=1e-15, gtol=1e-15)
    s, c = unpack(sol.x)
    names = tuple(ELLIPSOID_NAMES[i] for i in diag_idx) + ELLIPSOID_NAMES[6:] if diagonal else ELLIPSOID_NAMES
    return EllipsoidFit(S=s, c=c, jac=sol.jac, residuals=sol.fun, names=names)
