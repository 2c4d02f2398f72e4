"""Planar geometry for range-only estimation: sensor positions, pose interpolation, multilateration.

Units: metres and radians. A pose is ``(x, y, theta)``.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np


def wrap_angle(theta: np.ndarray | float) -> np.ndarray | float:
    """Wrap angle(s) to [-pi, pi)."""
    return (np.asarray(theta) + np.pi) % (2.0 * np.pi) - np.pi


def rotation(theta: float) -> np.ndarray:
    """The 2x2 rotation R(theta) taking robot-frame vectors to the global frame (paper eq. 2)."""
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s], [s, c]])


def sensor_positions(poses: np.ndarray, offset: np.ndarray | tuple[float, float] = (0.0, 0.0)) -> np.ndarray:
    """Global sensor positions R(theta) p_M + p for poses of shape (..., 3); returns (..., 2)."""
    poses = np.asarray(poses, dtype=float)
    ox, oy = np.asarray(offset, dtype=float)
    c, s = np.cos(poses[..., 2]), np.sin(poses[..., 2])
    return np.stack([poses[..., 0] + c * ox - s * oy, poses[..., 1] + s * ox + c * oy], axis=-1)


def compose(pose: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """SE(2) composition ``pose ⊕ delta`` with ``delta`` in the frame of ``pose``."""
    x, y, th = pose
    dx, dy, dth = delta
    c, s = np.cos(th), np.sin(th)
    return np.array([x + c * dx - s * dy, y + s * dx + c * dy, float(wrap_angle(th + dth))])


def between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """SE(2) relative pose ``a⁻¹ ⊕ b``: b expressed in the frame of a."""
    x, y, th = a
    c, s = np.cos(th), np.sin(th)
    dx, dy = b[0] - x, b[1] - y
    return np.array([c * dx + s * dy, -s * dx + c * dy, float(wrap_angle(b[2] - th))])


def interpolate_poses(times: np.ndarray, poses: np.ndarray, t: np.ndarray | float) -> np.ndarray:
    """Linearly interpolate poses (N, 3) stamped ``times`` (N,, increasing) at ``t``; heading on the circle.

    Times outside the stamped span are clamped to the first/last pose.
    """
    times = np.asarray(times, dtype=float)
    poses = np.asarray(poses, dtype=float)
    t_arr = np.atleast_1d(np.asarray(t, dtype=float))
    x = np.interp(t_arr, times, poses[:, 0])
    y = np.interp(t_arr, times, poses[:, 1])
    unwrapped = np.unwrap(poses[:, 2])
    th = wrap_angle(np.interp(t_arr, times, unwrapped))
    out = np.stack([x, y, th], axis=-1)
    return out[0] if np.ndim(t) == 0 else out


class Multilateration(NamedTuple):
    """Linear least-squares multilateration result.

    ``position`` (2,), ``ok`` whether the sensor geometry spans two dimensions well enough to trust it,
    ``condition`` the condition number of the linear system, ``spread`` the smaller principal
    standard deviation of the sensor positions (m).
    """

    position: np.ndarray
    ok: bool
    condition: float
    spread: float


def multilaterate(sensors: np.ndarray, ranges: np.ndarray, weights: np.ndarray | None = None,
                  min_spread: float = 0.05, max_condition: float = 1e4) -> Multilateration:
    """Closed-form 2-D position from ranges to known sensor positions (differences of squared ranges).

    ``||s - m_i||² = r_i²`` minus its weighted mean over i is linear in ``s``. The result is ``ok``
    only with at least three sensors whose positions are not (nearly) collinear: the smaller principal
    spread must exceed ``min_spread`` metres and the condition number stay below ``max_condition``.
    """
    m = np.asarray(sensors, dtype=float).reshape(-1, 2)
    r = np.asarray(ranges, dtype=float).reshape(-1)
    n = len(r)
    if n < 3:
        return Multilateration(np.full(2, np.nan), False, np.inf, 0.0)
    w = np.ones(n) if weights is None else np.asarray(weights, dtype=float)
    w = w / w.sum()
    mean_m = w @ m
    centred = m - mean_m
    cov = (centred * w[:, None]).T @ centred
    spread = float(np.sqrt(max(np.linalg.eigvalsh(cov)[0], 0.0)))
    # ||s||² - 2 m_i·s + ||m_i||² = r_i²; subtracting the weighted mean removes ||s||².
    b_full = np.sum(m**2, axis=1) - r**2
    a = 2.0 * centred
    b = b_full - w @ b_full
    sw = np.sqrt(w)[:, None]
    A, B = a * sw, b * sw[:, 0]
    try:
        sol, *_ = np.linalg.lstsq(A, B, rcond=None)
        cond = float(np.linalg.cond(A))
    except np.linalg.LinAlgError:
        return Multilateration(np.full(2, np.nan), False, np.inf, spread)
    ok = bool(np.all(np.isfinite(sol)) and spread >= min_spread and cond <= max_condition)
    return Multilateration(sol, ok, cond, spread)


class PositionFit(NamedTuple):
    """A weighted nonlinear least-squares position from ranges (:func:`fit_position`).

    ``position`` (2,) m and ``scale`` (1 when not estimated); ``covariance`` over ``(x, y)`` (2, 2), or over
    ``(x, y, scale)`` (3, 3) when the scale is estimated, in m² (and m, 1): the inverse Gauss-Newton information
    at the optimum scaled by ``max(1, chi2 / dof)``; ``chi2`` the sum of squared whitened residuals;
    ``converged`` whether the last Gauss-Newton step was below the tolerance.
    """

    position: np.ndarray
    covariance: np.ndarray
    chi2: float
    converged: bool
    scale: float = 1.0


def fit_position(sensors: np.ndarray, ranges: np.ndarray, sigmas: np.ndarray, start: np.ndarray,
                 scale_sigma: float | None = None, iterations: int = 50, tolerance: float = 1e-9) -> PositionFit:
    """Minimise ``sum(((k |s - m_i| - r_i) / sigma_i)²) + ((k - 1) / scale_sigma)²`` by Gauss-Newton from ``start``.

    Over the position s (m) with ``k = 1`` when ``scale_sigma`` is None, else over ``(s, k)``: a range scale
    shared by the ranges, with the prior ``k ~ N(1, scale_sigma²)``. Each step ``(Jᵀ W J + Π)⁻¹ (Jᵀ W r - Π
    (θ - θ₀))`` (rows of ``J``: ``(k u_i, |s - m_i|)``, ``u_i`` the unit vector from the sensor, ``W = diag(1 /
    sigma²)``, ``Π`` the prior information, ``r`` the residuals) is halved until the cost decreases. The
    covariance is ``(Jᵀ W J + Π)⁻¹`` at the optimum (the Laplace approximation; flat in s), scaled by the
    reduced chi-square ``chi2 / (n - 2)`` (``n - 3`` with the scale) where that exceeds 1: the spread the
    residuals show where it is larger than the sigmas claim. ``n >= 3`` sensors (4 with the scale).
    """
    m = np.asarray(sensors, dtype=float).reshape(-1, 2)
    r = np.asarray(ranges, dtype=float).reshape(-1)
    w = 1.0 / np.asarray(sigmas, dtype=float).reshape(-1) ** 2
    dim = 2 if scale_sigma is None else 3
    theta = np.ones(dim)
    theta[:2] = np.asarray(start, dtype=float).reshape(2)
    prior = np.zeros((dim, dim))
    if dim == 3:
        prior[2, 2] = 1.0 / float(scale_sigma) ** 2

    def terms(point: np.ndarray) -> tuple[np.ndarray, np.ndarray, float, float]:
        """(Jacobian (n, dim), residuals, data cost, prior cost) at ``point``."""
        delta = point[:2] - m
        d = np.maximum(np.hypot(delta[:, 0], delta[:, 1]), 1e-12)
        k = point[2] if dim == 3 else 1.0
        residual = r - k * d
        jacobian = k * delta / d[:, None] if dim == 2 else np.column_stack([k * delta / d[:, None], d])
        shift = point - 1.0
        return jacobian, residual, float(w @ (residual * residual)), float(shift[2:] @ prior[2:, 2:] @ shift[2:])

    jacobian, residual, data_cost, prior_cost = terms(theta)
    converged = False
    for _ in range(iterations):
        weighted = (jacobian * w[:, None]).T
        gradient = weighted @ residual
        if dim == 3:
            gradient[2] -= prior[2, 2] * (theta[2] - 1.0)
        try:
            step = np.linalg.solve(weighted @ jacobian + prior, gradient)
        except np.linalg.LinAlgError:
            break
        if float(np.linalg.norm(step)) <= tolerance:
            converged = True
            break
        for _ in range(30):
            trial = terms(theta + step)
            if trial[2] + trial[3] <= data_cost + prior_cost:
                theta = theta + step
                jacobian, residual, data_cost, prior_cost = trial
                break
            step = 0.5 * step
        else:
            converged = True  # no decrease along the step: at the minimum to rounding
            break
    try:
        covariance = np.linalg.inv((jacobian * w[:, None]).T @ jacobian + prior)
    except np.linalg.LinAlgError:
        covariance = np.full((dim, dim), np.inf)
    covariance = 0.5 * (covariance + covariance.T) * max(1.0, data_cost / max(len(r) - dim, 1))
    return PositionFit(theta[:2].copy(), covariance, data_cost, converged, float(theta[2]) if dim == 3 else 1.0)
