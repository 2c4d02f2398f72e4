"""A landmark's position and clock from its pseudo-ranges alone, in numpy: where the smoothers
(:mod:`backends.smoother`) start a landmark's variables ``L(j)`` and ``K(j)``.

:func:`initialise_pseudoranges` solves the squared model linearly over a profile of the drift, then
polishes the best starts by Levenberg-Marquardt on the full model ``sqrt(|l - s|² + q) + b + β τ``
(:func:`polish_pseudoranges`); :func:`clock_from_position` fits a clock to pseudo-ranges of a landmark
whose position is known (located by ranges). The clock vectors are laid out as in
:func:`backends.factors.clock_dimension`, without a latency δ (it starts at 0).
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np

from .factors import clock_q


class PseudorangeInit(NamedTuple):
    """What :func:`initialise_pseudoranges` returns: the landmark ``position`` (2,) in m and its ``clock``
    vector, whether to accept them (``ok``), whether the Gauss-Newton polish ``converged``, the
    ``condition`` number of the whitened, column-normalised Jacobian there and the ``cost`` (the sum of
    squared whitened residuals and the clock priors')."""

    position: np.ndarray
    clock: np.ndarray
    ok: bool
    converged: bool
    condition: float
    cost: float


#: :func:`initialise_pseudoranges`: drifts tried (within this many prior sigmas) on a grid of so many, starts
#: polished, Levenberg-Marquardt iterations per start and the step (m, in range units) that counts as converged.
INIT_DRIFT_SIGMAS = 4.0
INIT_GRID = 41
INIT_STARTS = 3
INIT_LM_ITERATIONS = 20
INIT_TOLERANCE = 1e-4
#: Attempts whose best start is this many times ``max_condition`` or worse are abandoned before the polish.
INIT_HOPELESS = 4.0


def initialise_pseudoranges(sensors: np.ndarray, ranges: np.ndarray, taus: np.ndarray, sigmas: np.ndarray,
                            drift_sigma_: float, height_q: float | None, q_sigma: float, max_condition: float,
                            start: tuple[np.ndarray, np.ndarray] | None = None) -> PseudorangeInit:
    """A landmark's position and clock from its pseudo-ranges alone (known sensor positions, m; ``taus`` s).

    For a fixed drift β the model is linear once squared: with ``ρ' = ρ - β τ``,
    ``ρ'² - |s|² = -2 sᵀ l + 2 ρ' b + w`` (``w = |l|² + q - b²``) has the four linear unknowns (l, b, w),
    solved by weighted least squares (sensors centred on their mean); q follows from w (clipped to
    [0, 3 q_sigma], or ``height_q``). The nonlinear cost of that solution (with the priors β ~ N(0,
    drift_sigma_²) and q ~ N(0, q_sigma²)) is profiled over a grid of β within ±4 prior sigmas; its
    lowest local minima are refined on finer grids and each polished by Levenberg-Marquardt on the full
    model; the lowest cost wins. ``ok`` when that polish converged (its last Gauss-Newton step below
    1e-4 m in range units) and the condition number of the whitened Jacobian (prior rows included, each
    column scaled to unit length) is at most ``max_condition``. The caller checks the sensor spread
    (:class:`backends.clock.SensorSpread`): a straight path leaves the mirror image as likely.

    ``start``: the (position, clock) of a previous attempt on fewer of these pseudo-ranges, polished
    first, so that a long curved valley of the cost (a partial arc fixes the landmark poorly) is followed
    across attempts; the grid's starts then get a quarter of the iterations unless they do better.
    Not ok, the result still holds the best point reached (NaN where none was), for the next ``start``.
    """
    s = np.asarray(sensors, dtype=float).reshape(-1, 2)
    rho = np.asarray(ranges, dtype=float).reshape(-1)
    tau = np.asarray(taus, dtype=float).reshape(-1)
    weight = 1.0 / np.asarray(sigmas, dtype=float).reshape(-1) ** 2
    dim = 4 if height_q is not None else 5
    failed = PseudorangeInit(np.full(2, np.nan), np.full(dim - 2, np.nan), False, False, math.inf, math.inf)
    n = len(rho)
    if n < dim or not np.all(np.isfinite(rho)):
        return failed
    centre = (weight @ s) / weight.sum()
    s = s - centre  # the linear system is far better conditioned about the sensors' mean
    square = np.einsum("ij,ij->i", s, s)
    prior = _clock_prior_information(drift_sigma_, height_q, q_sigma)
    q_max = 3.0 * q_sigma

    def linear(betas: np.ndarray) -> np.ndarray | None:
        """The parameters (G, 5) [x, y, b, β, q] of the linear solution at each drift of ``betas``, or None."""
        r = rho[None, :] - betas[:, None] * tau[None, :]
        design = np.empty((len(betas), n, 4))
        design[:, :, 0] = -2.0 * s[:, 0]
        design[:, :, 1] = -2.0 * s[:, 1]
        design[:, :, 2] = 2.0 * r
        design[:, :, 3] = 1.0
        target = r * r - square
        weighted = design * weight[None, :, None]
        normal = np.einsum("gni,gnj->gij", weighted, design)
        try:
            x = np.linalg.solve(normal, np.einsum("gni,gn->gi", weighted, target)[..., None])[..., 0]
        except np.linalg.LinAlgError:
            return None
        if height_q is None:  # q = w - |l|² + b², clipped to a plausible range
            q = np.clip(x[:, 3] - x[:, 0] ** 2 - x[:, 1] ** 2 + x[:, 2] ** 2, 0.0, q_max)
        else:
            q = np.full(len(betas), height_q)
        return np.column_stack([x[:, 0], x[:, 1], x[:, 2], betas, q])

    def costs(params: np.ndarray) -> np.ndarray:
        """The full model's cost (G,) of each parameter row [x, y, b, β, q]."""
        dx = params[:, 0:1] - s[None, :, 0]
        dy = params[:, 1:2] - s[None, :, 1]
        distance = np.sqrt(np.maximum(dx * dx + dy * dy + params[:, 4:5], 1e-18))
        residual = distance + params[:, 2:3] + params[:, 3:4] * tau[None, :] - rho[None, :]
        total = (residual * residual) @ weight + prior[3] * params[:, 3] ** 2
        if height_q is None:
            total += prior[4] * params[:, 4] ** 2
        return total

    span = INIT_DRIFT_SIGMAS * drift_sigma_
    grid = np.linspace(-span, span, INIT_GRID)
    params = linear(grid)
    if params is None:
        return failed
    profile = costs(params)
    profile = np.where(np.isfinite(profile), profile, np.inf)
    left = np.concatenate([[np.inf], profile[:-1]])
    right = np.concatenate([profile[1:], [np.inf]])
    minima = np.flatnonzero((profile <= left) & (profile <= right) & np.isfinite(profile))
    minima = minima[np.argsort(profile[minima])][:INIT_STARTS]
    if len(minima) == 0:
        return failed
    # Far too ill-conditioned at the best start: the path does not fix the landmark yet; skip the polish.
    condition = _condition(_pseudorange_jacobian(params[minima[0]], s, tau, dim), weight, prior)
    if not condition <= INIT_HOPELESS * max_condition:
        return failed._replace(condition=condition)
    step = grid[1] - grid[0]
    best: tuple[float, np.ndarray, bool, np.ndarray] | None = None
    iterations = INIT_LM_ITERATIONS
    if start is not None and np.all(np.isfinite(start[0])) and np.all(np.isfinite(start[1])):
        clock = np.asarray(start[1], dtype=float)
        warm = np.array([start[0][0] - centre[0], start[0][1] - centre[1], clock[0], clock[-1],
                         clock_q(clock, height_q)])
        best = _polish_pseudoranges(warm, s, rho, tau, weight, prior, height_q)
        iterations = INIT_LM_ITERATIONS // 4 if best is not None else INIT_LM_ITERATIONS
    for index in minima:
        centre_beta, width = grid[index], step
        first = params[index]
        for _ in range(2):  # finer grids about the minimum: 1/10 of the spacing each time
            fine = np.linspace(centre_beta - width, centre_beta + width, 21)
            fine_params = linear(fine)
            if fine_params is None:
                break
            fine_costs = costs(fine_params)
            k = int(np.argmin(np.where(np.isfinite(fine_costs), fine_costs, np.inf)))
            if not math.isfinite(fine_costs[k]):
                break
            centre_beta, width, first = fine[k], width / 10.0, fine_params[k]
        polished = _polish_pseudoranges(first, s, rho, tau, weight, prior, height_q, iterations)
        if polished is not None and iterations < INIT_LM_ITERATIONS and best is not None and polished[0] < best[0]:
            polished = _polish_pseudoranges(polished[1], s, rho, tau, weight, prior, height_q)  # a better basin
        if polished is not None and (best is None or polished[0] < best[0]):
            best = polished
    if best is None:
        return failed
    cost, point, converged, jacobian = best
    condition = _condition(jacobian, weight, prior)
    if not math.isfinite(condition):
        return failed
    position = point[:2] + centre
    clock = _clock_vector(point, height_q)
    ok = bool(converged and math.isfinite(cost) and condition <= max_condition)
    return PseudorangeInit(position, np.array(clock, dtype=float), ok, converged, condition, cost)


def _pseudorange_jacobian(point: np.ndarray, s: np.ndarray, tau: np.ndarray, dim: int) -> np.ndarray:
    """The Jacobian (n, dim) of the pseudo-ranges over [x, y, b, β(, q)] at ``point`` [x, y, b, β, q]."""
    delta = point[:2][None, :] - s
    inverse = 1.0 / np.sqrt(np.maximum(np.einsum("ij,ij->i", delta, delta) + point[4], 1e-18))
    jacobian = np.empty((len(tau), dim))
    jacobian[:, 0:2] = delta * inverse[:, None]
    jacobian[:, 2] = 1.0
    jacobian[:, 3] = tau
    if dim == 5:
        jacobian[:, 4] = 0.5 * inverse
    return jacobian


def _condition(jacobian: np.ndarray, weight: np.ndarray, prior: np.ndarray) -> float:
    """Condition number of the whitened Jacobian with the prior rows (β, q), columns scaled to unit length."""
    scaled = np.vstack([jacobian * np.sqrt(weight)[:, None], np.diag(np.sqrt(prior))[3:]])
    norms = np.linalg.norm(scaled, axis=0)
    if not (np.all(norms > 0) and np.all(np.isfinite(scaled))):
        return math.inf
    return float(np.linalg.cond(scaled / norms))


def _clock_prior_information(drift_sigma_: float, height_q: float | None, q_sigma: float) -> np.ndarray:
    """The diagonal prior information over [x, y, b, β(, q)]: β's and q's (the offset's is negligible)."""
    prior = np.zeros(4 if height_q is not None else 5)
    prior[3] = 1.0 / drift_sigma_**2
    if height_q is None:
        prior[4] = 1.0 / q_sigma**2
    return prior


def polish_pseudoranges(sensors: np.ndarray, ranges: np.ndarray, taus: np.ndarray, sigmas: np.ndarray,
                        position: Any, clock: np.ndarray, drift_sigma_: float, height_q: float | None,
                        q_sigma: float) -> tuple[np.ndarray, np.ndarray, float, bool]:
    """Levenberg-Marquardt on the pseudo-ranges alone (the full model with the clock priors of
    :func:`initialise_pseudoranges`) from ``position`` (m) and ``clock``: (position, clock, cost, converged),
    the cost infinite where it cannot be evaluated."""
    s = np.asarray(sensors, dtype=float).reshape(-1, 2)
    weight = 1.0 / np.asarray(sigmas, dtype=float).reshape(-1) ** 2
    centre = (weight @ s) / weight.sum()
    clock = np.asarray(clock, dtype=float)
    start = np.array([float(position[0]) - centre[0], float(position[1]) - centre[1], clock[0], clock[-1],
                      clock_q(clock, height_q)])
    polished = _polish_pseudoranges(start, s - centre, np.asarray(ranges, dtype=float).reshape(-1),
                                    np.asarray(taus, dtype=float).reshape(-1), weight,
                                    _clock_prior_information(drift_sigma_, height_q, q_sigma), height_q)
    if polished is None:
        return np.asarray(position, dtype=float), clock, math.inf, False
    cost, point, converged, _ = polished
    return point[:2] + centre, _clock_vector(point, height_q), cost, converged


def _clock_vector(point: np.ndarray, height_q: float | None) -> np.ndarray:
    """The clock vector ``[b, q, β]`` (or ``[b, β]``) of the initialiser's parameters [x, y, b, β, q]."""
    return np.array([point[2], point[3]] if height_q is not None else [point[2], point[4], point[3]], dtype=float)


def _polish_pseudoranges(start: np.ndarray, s: np.ndarray, rho: np.ndarray, tau: np.ndarray, weight: np.ndarray,
                         prior: np.ndarray, height_q: float | None, iterations: int = INIT_LM_ITERATIONS
                         ) -> tuple[float, np.ndarray, bool, np.ndarray] | None:
    """Levenberg-Marquardt (at most ``iterations``) on the full pseudo-range model from ``start`` [x, y, b,
    β, q] (sensors ``s`` centred): (cost, parameters, converged, Jacobian (n, dim) at them), or None if it
    never evaluated."""
    dim = len(prior)
    point = np.array(start, dtype=float)
    if height_q is not None:
        point[4] = height_q
    tau_max = float(np.max(np.abs(tau))) if len(tau) else 0.0

    def evaluate(p: np.ndarray) -> tuple[float, np.ndarray]:
        delta = p[:2][None, :] - s
        distance = np.sqrt(np.maximum(np.einsum("ij,ij->i", delta, delta) + p[4], 1e-18))
        residual = distance + p[2] + p[3] * tau - rho
        cost = float((residual * residual) @ weight + prior[3] * p[3] ** 2)
        if dim == 5:
            cost += prior[4] * p[4] ** 2
        return cost, residual

    cost, residual = evaluate(point)
    if not math.isfinite(cost):
        return None
    damping = 1e-4
    converged = False
    for _ in range(iterations):
        jacobian = _pseudorange_jacobian(point, s, tau, dim)
        weighted = jacobian * weight[:, None]
        hessian = weighted.T @ jacobian + np.diag(prior)
        gradient = weighted.T @ residual + prior * point[:dim]  # the priors' means are 0 (b has none)
        try:
            gauss_newton = -np.linalg.solve(hessian, gradient)
        except np.linalg.LinAlgError:
            break
        # the step in range units: position, offset, drift over the span, q through 1 / (2 D)
        size = math.hypot(gauss_newton[0], gauss_newton[1]) + abs(gauss_newton[2]) + abs(gauss_newton[3]) * tau_max
        if dim == 5:
            size += abs(gauss_newton[4]) * float(jacobian[:, 4].max())
        if size <= INIT_TOLERANCE:
            converged = True
            point[:dim] += gauss_newton
            cost, residual = evaluate(point)
            break
        moved = False
        while damping < 1e8:
            step = gauss_newton if damping <= 1e-12 else -np.linalg.solve(
                hessian + damping * np.diag(np.diag(hessian)), gradient)
            trial = point.copy()
            trial[:dim] += step
            trial_cost, trial_residual = evaluate(trial)
            if trial_cost <= cost:
                point, cost, residual = trial, trial_cost, trial_residual
                damping = max(damping * 0.1, 1e-12)
                moved = True
                break
            damping *= 10.0
        if not moved:
            break
    return cost, point, converged, _pseudorange_jacobian(point, s, tau, dim)


def clock_from_position(position: Any, sensors: np.ndarray, ranges: np.ndarray, taus: np.ndarray,
                        sigmas: np.ndarray, drift_sigma_: float, height_q: float | None) -> np.ndarray:
    """A clock vector for pseudo-ranges to a landmark at a known ``position`` (m): q at ``height_q`` (or
    0, the prior's mean), and (b, β) by weighted least squares on ``ρ - sqrt(d² + q) = b + β τ`` with the
    drift prior N(0, drift_sigma_²) (so a single pseudo-range gives β = 0 and b from it)."""
    q = 0.0 if height_q is None else height_q
    s = np.asarray(sensors, dtype=float).reshape(-1, 2)
    tau = np.asarray(taus, dtype=float).reshape(-1)
    weight = 1.0 / np.asarray(sigmas, dtype=float).reshape(-1) ** 2
    delta = np.asarray(position, dtype=float)[None, :2] - s
    distance = np.sqrt(np.maximum(np.einsum("ij,ij->i", delta, delta) + q, 1e-18))
    z = np.asarray(ranges, dtype=float).reshape(-1) - distance
    a, b_, c = weight.sum(), weight @ tau, weight @ (tau * tau) + 1.0 / drift_sigma_**2
    u, v = weight @ z, (weight * tau) @ z
    det = a * c - b_ * b_
    offset, drift = (c * u - b_ * v) / det, (a * v - b_ * u) / det
    return np.array([offset, drift] if height_q is not None else [offset, q, drift], dtype=float)

