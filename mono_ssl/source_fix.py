"""Where the source stands, from the chirp's arrival time alone: the label of a recording for room adaptation
(``mono-ssl finetune --audio REC --poses POSES --source toa``) when nobody measured the source's position.

The ``toa`` front-end (:mod:`frontends.toa`) turns the recording into pseudo-ranges
``ρ = sqrt(d² + Δh²) + b + β (t − t₀)`` and an iSAM2 smoother estimates ``(x, y, b, β, Δh²)`` from them with the
backends' default priors, as ``toa-isam2`` does in the demo. The fix is accepted only if the smoother has
initialised the landmark and the 2σ radius of its position, ``2 sqrt(λ_max(C_xy))``, is at most ``max_radius``
(default 0.05 m): a network adapted on distances that are all off by δ learns a bias of δ, so the fix must be
far finer than the network's own error (decimetres). A path that leaves the position unobservable (a stationary
robot, a straight line, too short an arc) fails that test, with a one-line :class:`~mono_ssl.errors.UserError`.
The fix trusts the front-end's acquisition of the direct path: a track that followed a reflection from its first
segment (``benchmarks/toa_acquisition.py``: 8 of 45 random T60-calibrated scenes of the project's simulator, none
of the measured RIRs) locates that reflection's image source instead, as confidently.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .errors import UserError

#: The largest 2σ radius of the position (m) that :func:`locate_source` accepts by default.
MAX_RADIUS = 0.05


@dataclass(frozen=True)
class SourceFix:
    """The source position (x, y) (m, the poses' frame) found from the pseudo-ranges, its covariance (m², read
    only), the 2σ radius of that covariance's largest axis (m), how fast the loudspeaker's clock runs against the
    microphone's (ppm, as ``audio.source_clock_ppm`` of a demo config) and the number of pseudo-ranges used."""

    position: tuple[float, float]
    covariance: np.ndarray
    radius_2sigma: float
    source_clock_ppm: float
    measurements: int


def locate_source(audio: np.ndarray, fs: int, pose_times: np.ndarray, poses: np.ndarray, *,
                  start_time: float = 0.0, sensor_offset: Sequence[float] = (0.0, 0.0),
                  max_radius: float = MAX_RADIUS) -> SourceFix:
    """Localise the source of a moving-robot recording from its pseudo-ranges (module docstring).

    ``audio`` (1-D, sample ``n`` at ``start_time + n / fs`` on the poses' clock), ``pose_times`` and ``poses``
    (rows ``x, y, theta``) as :func:`mono_ssl.pipeline.localize_recording` takes them. UserError when the
    front-end measures no arrival, or when the fix is missing or coarser than ``max_radius``."""
    from .pipeline import localize_recording
    from .registry import build_backend, build_frontend

    if not max_radius > 0:
        raise UserError(f"max_radius must be > 0 m, got {max_radius!r}")
    backend = build_backend({"type": "isam2", "solve_interval": 1.0})
    result = localize_recording({"toa": build_frontend({"type": "toa"})}, {"toa-isam2": backend}, audio, fs,
                                np.asarray(pose_times, dtype=float), np.asarray(poses, dtype=float),
                                sensor_offset=tuple(sensor_offset), start_time=start_time)
    count = len(result.measurements)
    if count == 0:
        raise UserError("the chirp's arrival time was measured in no segment of the recording (silence, clipping, "
                        "or not the known chirp): give the source's position as --source X Y")
    est = backend.estimate(0)
    radius = 2.0 * float(np.sqrt(max(np.linalg.eigvalsh(est.covariance)[-1], 0.0)))
    initialised = bool(est.info.get("initialised", False))
    if not initialised or not radius <= max_radius:
        reason = (f"its 2-sigma radius is {radius:.3f} m, over {max_radius:g} m" if initialised else
                  "the path never fixed it (a stationary robot, a straight line or too short an arc)")
        raise UserError(f"the chirp's arrival time did not locate the source from {count} pseudo-ranges: {reason}; "
                        f"record a longer, curved path or give the source's position as --source X Y")
    clock = est.info.get("clock", {})
    covariance = np.array(est.covariance, dtype=float)
    covariance.setflags(write=False)
    return SourceFix((float(est.position[0]), float(est.position[1])), covariance, radius,
                     float(clock.get("source_clock_ppm", float("nan"))), count)
