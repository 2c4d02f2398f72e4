"""What every backend shares about pseudo-ranges: the clock model, its parameters and read-out, and the
observability of a landmark from the sensor path.

A pseudo-range (:data:`mono_ssl.types.PSEUDORANGE`) to landmark ``j`` measured at time ``t`` is

    ρ = sqrt(d² + q) + b + β (t − t₀) + noise,

with ``d`` the horizontal sensor-landmark distance (m), ``q = Δh²`` the squared landmark-sensor height
difference (m²), ``b`` the clock offset at ``t₀`` (m), ``β`` the clock drift (m/s) and ``t₀`` the time of
the landmark's first pseudo-range. ``(b, β, q)`` is the landmark's *clock state*, estimated per landmark
next to its position; ``q`` rather than ``Δh`` because the model is linear in it (its Jacobian
``1 / (2 sqrt(d² + q))`` never vanishes, where that of ``Δh`` does at ``Δh = 0``). A fixed
``height_difference`` replaces the estimated ``q`` by a constant.

A loudspeaker whose clock runs fast by ε (relative) starts each period ε of a period early on the
microphone's clock, so its arrivals drift by ``β = −ε c`` (m/s); :func:`clock_info` reports
``drift_ppm = β / c · 1e6`` (the apparent range rate in ppm of the speed of sound, −ε in ppm) and
``source_clock_ppm = −drift_ppm``.

With ``latency_sigma`` > 0 the clock state also holds a latency δ (s) of the measurement times against
the poses, prior N(0, latency_sigma²): the sensor is taken where it was δ before the time stamp,
``m − δ ṁ`` (``ṁ`` the measurement's ``sensor_velocity``, 0 where unknown), so ``d = |l − m + δ ṁ|``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from mono_ssl.config import Param, non_negative, positive

#: The speed of sound (m/s) that converts drift between m/s and ppm, at 20 °C.
SPEED_OF_SOUND = 343.0


def _optional_non_negative(value: Any) -> bool:
    return value is None or value >= 0


#: Parameters of the clock state, shared by every backend (ekf, ukf, isam2, batch).
CLOCK_PARAMS: dict[str, Param] = {
    "clock_drift_sigma_ppm": Param(200.0, "float", "pseudo-ranges: prior sigma of the clock drift, ppm of the "
                                   "speed of sound (200 covers ordinary audio clocks)", check=positive,
                                   check_doc="> 0"),
    "clock_noise": Param(0.0, "float", "pseudo-ranges: random-walk rate of the clock offset, m²/s (0: a "
                         "constant drift)", check=non_negative, check_doc=">= 0"),
    "height_difference": Param(None, "float", "pseudo-ranges: the landmark-sensor height difference, m, when "
                               "known; null: estimated", nullable=True, check=_optional_non_negative,
                               check_doc=">= 0 or null"),
    "height_prior_sigma": Param(4.0, "float", "pseudo-ranges: prior sigma of the squared height difference q "
                                "around 0, m² (4: |Δh| up to about 2 m)", check=positive, check_doc="> 0"),
    "speed_of_sound": Param(SPEED_OF_SOUND, "float", "m/s, to report the clock drift in ppm", check=positive,
                            check_doc="> 0"),
    "latency_sigma": Param(0.1, "float", "pseudo-ranges: prior sigma of the latency of the measurement times "
                           "against the poses, s; 0: no latency estimated", check=non_negative, check_doc=">= 0"),
}


def drift_sigma(config: dict[str, Any]) -> float:
    """The drift prior's sigma in m/s from a parsed config holding :data:`CLOCK_PARAMS`."""
    return float(config["clock_drift_sigma_ppm"]) * 1e-6 * float(config["speed_of_sound"])


def pseudorange_distance(d2: float, q: float) -> float:
    """``sqrt(d² + q)`` (m) from the squared horizontal distance ``d2`` (m²), floored at 1e-9 m."""
    return math.sqrt(max(d2 + q, 1e-18))


def clock_info(offset: float, offset_sigma: float, drift: float, drift_sigma_: float, q: float,
               q_sigma: float | None, t0: float, speed_of_sound: float, latency_s: float | None = None,
               latency_sigma_s: float | None = None) -> dict[str, float | None]:
    """The clock estimate as ``Estimate.info["clock"]``: offset (m, at ``t0_s``), drift (m/s and ppm),
    the height difference (m; its sigma by the delta method, None where it is fixed) and their sigmas.
    ``latency_s`` and ``latency_sigma_s``: the latency δ of the measurement times against the poses and
    its sigma (s), None where no latency is estimated."""
    dh = math.sqrt(max(q, 0.0))
    if q_sigma is None:
        dh_sigma = None
    elif dh > 0.0:
        dh_sigma = q_sigma / (2.0 * dh)
    else:
        dh_sigma = math.sqrt(q_sigma)
    ppm = 1e6 / speed_of_sound
    return {"offset_m": float(offset), "offset_sigma_m": float(offset_sigma), "drift_m_per_s": float(drift),
            "drift_ppm": float(drift) * ppm, "drift_sigma_ppm": float(drift_sigma_) * ppm,
            "source_clock_ppm": -float(drift) * ppm, "height_difference_m": dh,
            "height_difference_sigma_m": None if dh_sigma is None else float(dh_sigma), "t0_s": float(t0),
            "latency_s": None if latency_s is None else float(latency_s),
            "latency_sigma_s": None if latency_sigma_s is None else float(latency_sigma_s)}


GEOMETRY_OK = "ok"
GEOMETRY_STATIONARY = "stationary"
GEOMETRY_COLLINEAR = "collinear"


class SensorSpread:
    """Running first and second moments of one landmark's sensor positions (m), O(1) per position.

    :meth:`geometry` classifies the path by the principal spreads (standard deviations, m) of the
    positions: ``stationary`` when the larger is below ``min_spread``, ``collinear`` when only the
    smaller is (a straight path leaves the landmark's mirror image across it just as likely), else
    ``ok``. Positions are centred on the first one, so the sums do not lose precision far from the origin.
    """

    __slots__ = ("n", "_origin", "_sx", "_sy", "_sxx", "_sxy", "_syy")

    def __init__(self) -> None:
        self.n = 0
        self._origin = (0.0, 0.0)
        self._sx = self._sy = self._sxx = self._sxy = self._syy = 0.0

    def add(self, x: float, y: float) -> None:
        if self.n == 0:
            self._origin = (x, y)
        x, y = x - self._origin[0], y - self._origin[1]
        self.n += 1
        self._sx += x
        self._sy += y
        self._sxx += x * x
        self._sxy += x * y
        self._syy += y * y

    def principal(self) -> tuple[float, float, np.ndarray, np.ndarray]:
        """``(major spread, minor spread, mean (2,), minor axis (2,))``, spreads in m."""
        n = max(self.n, 1)
        mx, my = self._sx / n, self._sy / n
        cxx = max(self._sxx / n - mx * mx, 0.0)
        cyy = max(self._syy / n - my * my, 0.0)
        cxy = self._sxy / n - mx * my
        values, vectors = np.linalg.eigh(np.array([[cxx, cxy], [cxy, cyy]]))
        mean = np.array([mx + self._origin[0], my + self._origin[1]])
        return (math.sqrt(max(values[1], 0.0)), math.sqrt(max(values[0], 0.0)), mean, vectors[:, 0])

    def geometry(self, min_spread: float) -> str:
        if self.n == 0:
            return GEOMETRY_STATIONARY
        major, minor, _, _ = self.principal()
        if major < min_spread:
            return GEOMETRY_STATIONARY
        if minor < min_spread:
            return GEOMETRY_COLLINEAR
        return GEOMETRY_OK

    def honest_covariance(self, position: np.ndarray, covariance: np.ndarray, min_spread: float,
                          prior_covariance: np.ndarray) -> tuple[np.ndarray, str]:
        """The covariance (m²) to report for ``position`` given the path's geometry, and the geometry.

        ``ok``: ``covariance`` as it is. ``collinear``: plus ``(2 e)² n nᵀ``, ``e`` the position's distance
        from the path's line and ``n`` its normal, so the 2-sigma ellipse reaches the mirror image.
        ``stationary``: plus ``prior_covariance`` (the path fixes no direction of the position).
        """
        kind = self.geometry(min_spread)
        cov = np.array(covariance, dtype=float)
        if kind == GEOMETRY_COLLINEAR:
            _, _, mean, normal = self.principal()
            e = float(abs((np.asarray(position, dtype=float) - mean) @ normal))
            cov = cov + (2.0 * e) ** 2 * np.outer(normal, normal)
        elif kind == GEOMETRY_STATIONARY:
            cov = cov + np.asarray(prior_covariance, dtype=float)
        return cov, kind


def spread_geometry(spread: SensorSpread, min_spread: float) -> str:
    """:meth:`SensorSpread.geometry` from the closed-form eigenvalues of the 2x2 moment matrix (no numpy),
    for read-outs made after every measurement."""
    if spread.n == 0:
        return GEOMETRY_STATIONARY
    n = spread.n
    mx, my = spread._sx / n, spread._sy / n
    cxx = max(spread._sxx / n - mx * mx, 0.0)
    cyy = max(spread._syy / n - my * my, 0.0)
    cxy = spread._sxy / n - mx * my
    half_trace, root = 0.5 * (cxx + cyy), math.hypot(0.5 * (cxx - cyy), cxy)
    if math.sqrt(max(half_trace + root, 0.0)) < min_spread:
        return GEOMETRY_STATIONARY
    if math.sqrt(max(half_trace - root, 0.0)) < min_spread:
        return GEOMETRY_COLLINEAR
    return GEOMETRY_OK
