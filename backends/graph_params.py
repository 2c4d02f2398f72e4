"""Parameters and noise models of the gtsam range-only smoothers (``isam2`` and ``batch``,
:mod:`backends.smoother`).

:data:`GRAPH_PARAMS` are the parameters both smoothers take, :func:`check_graph_config` the checks
that span several of them. A range or pseudo-range factor has a 1-D Gaussian noise model of the
measurement's sigma, optionally wrapped in an m-estimator (:func:`robust_noise`); :func:`robust_weights`
gives the weights with which gtsam linearises such a robust factor, for the numpy re-folds.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import gtsam
import numpy as np

from mono_ssl.config import Param, non_negative, positive, where
from mono_ssl.errors import ConfigError

from .base import LANDMARK_PRIOR_PARAMS
from .clock import CLOCK_PARAMS
from .consistency import CONSISTENCY_PARAMS

POSE_MODES = ("known", "odometry")
ROBUST_MODES = ("none", "huber", "cauchy", "tukey")
CALIBRATION_MODES = ("none", "offset", "scale", "scale_offset")

#: The usual 95 %-efficiency tuning constants (in sigmas) used when ``robust_param`` is null.
DEFAULT_ROBUST_PARAM = {"huber": 1.345, "cauchy": 2.3849, "tukey": 4.6851}


def _positive_triple(value: Any) -> bool:
    return all(v > 0 for v in value)


def optional_positive(value: Any) -> bool:
    """A ``Param`` check: None (unset) or a number > 0."""
    return value is None or value > 0


#: Parameters shared by ``isam2`` and ``batch``.
GRAPH_PARAMS: dict[str, Param] = {
    "poses": Param("known", "str", "known: robot poses are constants (the paper); odometry: range-only SLAM "
                   "with pose variables linked by add_odometry()", choices=POSE_MODES),
    **LANDMARK_PRIOR_PARAMS,
    "prior": Param(False, "bool", "add the landmark prior N(initial_position, initial_covariance) as a factor; "
                   "false: none, the landmark starts from its multilateration and only the measurements place it; "
                   "either way the prior is the estimate reported before a landmark is initialised"),
    "robust": Param("none", "str", "robust noise model of the range factors (tukey ignores large residuals "
                    "outright, so it needs a good first guess)", choices=ROBUST_MODES),
    "robust_param": Param(None, "float", "m-estimator threshold k in sigmas; null: 1.345 (huber), "
                          "2.3849 (cauchy), 4.6851 (tukey)", nullable=True, check=optional_positive,
                          check_doc="> 0"),
    "calibration": Param("none", "str", "unknown range scale and/or offset shared by all measurements",
                         choices=CALIBRATION_MODES),
    "scale_prior_sigma": Param(0.2, "float", "sigma of the scale prior around 1; null: no prior",
                               nullable=True, check=optional_positive, check_doc="> 0"),
    "offset_prior_sigma": Param(1.0, "float", "sigma of the offset prior around 0, m; null: no prior",
                                nullable=True, check=optional_positive, check_doc="> 0"),
    "initial_pose": Param(None, "vector", "odometry mode: the start pose (x, y, theta), m and rad; null: the "
                          "first measurement's robot_pose, or (0, 0, 0) if odometry comes first",
                          length=3, nullable=True),
    "pose_prior_sigmas": Param((1e-3, 1e-3, 1e-3), "vector", "odometry mode: sigmas of the start-pose prior "
                               "(m, m, rad)", length=3, check=_positive_triple, check_doc="three numbers > 0"),
    "solve_interval": Param(0.0, "float", "solve at most once per this many seconds of measurement time: an "
                            "update in between queues its measurement and returns the last solved estimate "
                            "(estimate() always solves); 0: every update", check=non_negative,
                            check_doc=">= 0"),
    "min_spread": Param(0.05, "float", "multilateration: smallest principal spread of the sensor positions "
                        "before a landmark is initialised, m", check=positive, check_doc="> 0"),
    "max_condition": Param(1e4, "float", "multilateration: largest condition number accepted",
                           check=positive, check_doc="> 0"),
    **CLOCK_PARAMS,
    **CONSISTENCY_PARAMS,
}


def robust_noise(sigma: float, robust: str = "none", robust_param: float | None = None) -> gtsam.noiseModel.Base:
    """A 1-D noise model of standard deviation ``sigma`` (m), wrapped in an m-estimator unless ``none``."""
    base = gtsam.noiseModel.Isotropic.Sigma(1, float(sigma))
    if robust == "none":
        return base
    k = DEFAULT_ROBUST_PARAM[robust] if robust_param is None else float(robust_param)
    estimator = {
        "huber": gtsam.noiseModel.mEstimator.Huber,
        "cauchy": gtsam.noiseModel.mEstimator.Cauchy,
        "tukey": gtsam.noiseModel.mEstimator.Tukey,
    }[robust].Create(k)
    return gtsam.noiseModel.Robust.Create(estimator, base)


def robust_weights(robust: str, robust_param: float | None, whitened: np.ndarray) -> np.ndarray | None:
    """The m-estimator weights w(e) of whitened errors ``e`` (gtsam's ``mEstimator`` ``weight``: Huber
    ``min(1, k / |e|)``, Cauchy ``k² / (k² + e²)``, Tukey ``(1 - (e / k)²)²`` within k, else 0), or None for
    ``none``. gtsam linearises a robust factor as ``sqrt(w)`` times the Gaussian one."""
    if robust == "none":
        return None
    k = DEFAULT_ROBUST_PARAM[robust] if robust_param is None else float(robust_param)
    e = np.abs(whitened)
    if robust == "huber":
        return np.minimum(1.0, k / np.maximum(e, 1e-300))
    if robust == "cauchy":
        return k * k / (k * k + e * e)
    inside = 1.0 - (e / k) ** 2
    return np.where(e <= k, inside * inside, 0.0)


def check_graph_config(config: Mapping[str, Any], type_name: str, source: Mapping[str, Any]) -> None:
    """The checks that span several parameters of ``config``: ``robust_param`` only with a robust model, and
    no clock random walk (the smoothers model a constant drift); otherwise a ConfigError that says where in
    ``source`` (the config as read) the key is."""
    if config["robust"] == "none" and config["robust_param"] is not None:
        raise ConfigError(f"{where(source, 'robust_param')}: key 'robust_param' of type {type_name!r} is "
                          f"{config['robust_param']!r} but robust is 'none'; set robust to one of "
                          f"{', '.join(repr(r) for r in ROBUST_MODES[1:])} or remove robust_param")
    if config["clock_noise"] > 0:
        raise ConfigError(f"{where(source, 'clock_noise')}: key 'clock_noise' of type {type_name!r} is "
                          f"{config['clock_noise']!r}, but the smoothers model a constant clock drift: a random "
                          f"walk of the clock offset is not supported by {type_name!r} yet; set clock_noise to 0")
