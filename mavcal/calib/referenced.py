"""The hybrid fit: shape from the field's magnitude, only the rotation from the rig.

Model: y_cal = R (S y + c) = K y + b with S symmetric (scale and non-orthogonality), c the offset and
R the sensor's rotation against the plate. The reference-free ellipsoid fit gives S and c; the rig's
attitudes give R by Wahba's problem (scipy's Rotation.align_vectors) and, for the magnetometer,
the field's direction in the rig's earth frame. A final joint Levenberg-Marquardt pass weighs each
reading's magnitude by the sensor noise and its direction by sensor noise plus the reference's
angular error ``sigma_ref``: with an exact rig (sigma_ref = 0) it is the efficient known-reference
estimate, with coarse encoders (shared/reference/anchors.md §0 items 6-7) the magnitudes dominate
and encoder errors touch only R.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import polar
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from mavcal.calib.ellipsoid import ELLIPSOID_NAMES, fit_ellipsoid, sym_from6, sym_to6
from mavcal.calib.linear import fit_forward, floored
from mavcal.calib.uncertainty import COND_WARN, condition_number, mad_outliers, numeric_jacobian

ROT_NAMES = ("rot1", "rot2", "rot3")
FIELD_NAMES = ("inclination", "declination")


def field_from_angles(radius: float, incl: float, decl: float) -> np.ndarray:
    h = radius * np.cos(incl)
    return np.array([h * np.cos(decl), h * np.sin(decl), radius * np.sin(incl)])


def angles_from_field(m: np.ndarray) -> tuple[float, float]:
    return float(np.arctan2(m[2], np.hypot(m[0], m[1]))), float(np.arctan2(m[1], m[0]))


def kb_from_theta(theta: np.ndarray) -> np.ndarray:
    """(K row-major, b) = (R S, R c) from the hybrid's parameters (rotvec, S as 6, c)."""
    r = Rotation.from_rotvec(theta[:3]).as_matrix()
    return np.concatenate([(r @ sym_from6(theta[3:9])).ravel(), r @ theta[9:12]])


@dataclass(frozen=True)
class ReferencedFit:
    K: np.ndarray
    b: np.ndarray
    field: np.ndarray  #: the reference field in the rig's earth frame (NED), SI
    theta: np.ndarray  #: rotvec(3), S(6), c(3)[, inclination, declination]
    jac: np.ndarray  #: whitened Jacobian with the estimated sigma_ref
    jac_noise_only: np.ndarray  #: the same with sigma_ref = 0: its inverse information is the noise bound
    residuals: np.ndarray  #: whitened, (n_used * 4,)
    scores: np.ndarray  #: per-point whitened residual RMS, ~1 for pure noise
    sigma_ref: float  #: rad, the reference direction error used
    used: np.ndarray  #: indices of the points kept
    rejected: np.ndarray
    names: tuple[str, ...]
    ellipsoid_jac: np.ndarray  #: Jacobian of the reference-free stage alone (observability check)


def _unpack(theta: np.ndarray, radius: float, field: np.ndarray, fit_field: bool):
    r = Rotation.from_rotvec(theta[:3])
    s = sym_from6(theta[3:9])
    c = theta[9:12]
    m = field_from_angles(radius, theta[12], theta[13]) if fit_field else field
    return r, s, c, m


def _residuals(theta, y, r_be, var_rad, var_tan_sensor, sigma_ref, radius, field, fit_field):
    r, s, c, m = _unpack(theta, radius, field, fit_field)
    u = r.apply(y @ s.T + c)
    v = r_be @ m
    nu = np.linalg.norm(u, axis=1)
    rad = (nu - radius) / np.sqrt(var_rad)
    vhat = v / radius
    e = (u / nu[:, None] - vhat) * radius
    e_tan = e - np.sum(e * vhat, axis=1)[:, None] * vhat
    tan = e_tan / np.sqrt(var_tan_sensor + (radius * sigma_ref) ** 2)[:, None]
    return np.concatenate([rad[:, None], tan], axis=1)


def _noise_split(y: np.ndarray, cov: np.ndarray, s: np.ndarray, c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Radial and (per-axis) tangential variance of each reading once mapped by S."""
    cov_cal = np.einsum("ij,njk,lk->nil", s, cov, s)
    n = y @ s.T + c
    n /= np.linalg.norm(n, axis=1)[:, None]
    var_rad = np.einsum("ni,nij,nj->n", n, cov_cal, n)
    var_tan = np.maximum((np.trace(cov_cal, axis1=1, axis2=2) - var_rad) / 2, 1e-300)
    return var_rad, var_tan


def _wahba(u: np.ndarray, r_be: np.ndarray, field: np.ndarray, fit_field: bool, weights: np.ndarray):
    """R (and the field direction) that best turn the shaped readings u onto the rig's reference."""
    r = Rotation.identity()
    m = field
    for _step in range(50 if fit_field else 1):
        if fit_field:
            w_earth = np.einsum("nji,nj->ni", r_be, r.apply(u))  # R_EB (R u): field estimates in NED
            m = np.average(w_earth, axis=0, weights=weights)
            m *= np.linalg.norm(field) / np.linalg.norm(m)
        r, _rssd = Rotation.align_vectors(r_be @ m, u, weights=weights)
    return r, m


def fit_referenced(
    y: np.ndarray,
    cov: np.ndarray,
    euler_r_be: np.ndarray,
    radius: float,
    field: np.ndarray,
    *,
    fit_field: bool = False,
    sigma_ref: float | None = None,
    reject: bool = True,
    min_points: int = 9,
) -> ReferencedFit:
    """Fit y_cal = K y + b with |y_cal| = radius and y_cal = R_BE_i @ field.

    ``euler_r_be`` is (N, 3, 3): R_BE of each point's reference attitude. ``field`` is the earth-frame
    reference (its direction is refined when ``fit_field``). ``sigma_ref`` (rad) is the reference's
    direction error; None estimates it robustly from the data.
    """
    y = np.asarray(y, float)
    cov = floored(cov, y)
    used = np.arange(len(y))
    rejected: list[int] = []
    for _ in range(3):
        fit = _fit_once(y[used], cov[used], euler_r_be[used], radius, field, fit_field, sigma_ref)
        if not reject:
            break
        out = mad_outliers(fit[4])
        if out.size == 0 or len(used) - out.size < min_points:
            break
        rejected.extend(int(i) for i in used[out])
        used = np.delete(used, out)
    theta, jac, jac0, res, scores, s_ref, ell_jac = fit
    r, s, c, m = _unpack(theta, radius, field, fit_field)
    rm = r.as_matrix()
    names = ROT_NAMES + ELLIPSOID_NAMES + (FIELD_NAMES if fit_field else ())
    return ReferencedFit(
        K=rm @ s,
        b=rm @ c,
        field=m,
        theta=theta,
        jac=jac,
        jac_noise_only=jac0,
        residuals=res,
        scores=scores,
        sigma_ref=s_ref,
        used=used,
        rejected=np.array(sorted(rejected), int),
        names=names,
        ellipsoid_jac=ell_jac,
    )


def _fit_once(y, cov, r_be, radius, field, fit_field, sigma_ref):
    # 1. shape and offset from the magnitudes alone
    s_rough = np.eye(3) * radius / np.mean(np.linalg.norm(y, axis=1))
    var_rad, _ = _noise_split(y, cov, s_rough, np.zeros(3))
    ell = fit_ellipsoid(y, np.sqrt(var_rad), radius)
    var_rad, var_tan = _noise_split(y, cov, ell.S, ell.c)
    # 2. rotation (and field direction) from the rig
    u = y @ ell.S.T + ell.c
    r, m = _wahba(u, r_be, np.asarray(field, float), fit_field, 1.0 / var_tan)
    theta0 = np.concatenate([r.as_rotvec(), sym_to6(ell.S), ell.c])
    if condition_number(ell.jac) > COND_WARN and not fit_field:
        # the magnitudes leave the shape open (e.g. six axis-aligned poses): start from the regression
        lin = fit_forward(r_be @ field, y, cov)
        k = np.linalg.inv(lin.M)
        rot, shape = polar(k, side="right")
        theta0 = np.concatenate([Rotation.from_matrix(rot).as_rotvec(), sym_to6(shape), rot.T @ (-k @ lin.o)])
    if fit_field:
        theta0 = np.concatenate([theta0, angles_from_field(m)])
    # 3. the reference's own angular error, robustly: median |e_tan|^2 of a 2-D Gaussian is 2 ln2 sigma^2
    if sigma_ref is None:
        e = _residuals(theta0, y, r_be, var_rad, var_tan, 0.0, radius, m, fit_field)[:, 1:]
        excess = np.median(np.sum(e**2, axis=1) * var_tan) / (2 * np.log(2)) - np.median(var_tan)
        sigma_ref = float(np.sqrt(max(excess, 0.0))) / radius

    def fun(t: np.ndarray, s_ref: float) -> np.ndarray:
        return _residuals(t, y, r_be, var_rad, var_tan, s_ref, radius, field, fit_field).ravel()

    sol = least_squares(fun, theta0, args=(sigma_ref,), method="lm", x_scale="jac", xtol=1e-15, ftol=1e-15, gtol=1e-15)
    jac = numeric_jacobian(lambda t: fun(t, sigma_ref), sol.x)
    jac0 = numeric_jacobian(lambda t: fun(t, 0.0), sol.x)
    scores = np.sqrt(np.mean(sol.fun.reshape(-1, 4) ** 2, axis=1))
    # the plan's own observability for the magnitude fit: at S = I, c = 0 on the rig's directions
    _, _, _, m_fit = _unpack(sol.x, radius, field, fit_field)
    directions = r_be @ m_fit
    ell_jac = numeric_jacobian(
        lambda t: np.linalg.norm(directions @ sym_from6(t[:6]).T + t[6:], axis=1) / radius,
        np.concatenate([sym_to6(np.eye(3)), np.zeros(3)]),
    )
    return sol.x, jac, jac0, sol.fun, scores, sigma_ref, ell_jac
