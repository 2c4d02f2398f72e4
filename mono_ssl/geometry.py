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
