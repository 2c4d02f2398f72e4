"""mono-ssl: single-microphone sound-source localisation and range-only estimation.

Core API: the measurement types, the config loader and the registry. Heavy modules (gtsam, torch)
load only when a component that needs them is built.
"""

from ._version import __version__
from .config import ConfigMap, Param, load_config
from .errors import (
    ConfigError,
    EstimationError,
    MeasurementError,
    MonoSSLError,
    UnknownLandmarkError,
    UserError,
)
from .registry import build_backend, build_frontend, register
from .types import PSEUDORANGE, RANGE, Estimate, RangeEstimate, RangeMeasurement, SegmentContext

__all__ = [
    "ConfigError",
    "ConfigMap",
    "Estimate",
    "EstimationError",
    "MeasurementError",
    "MonoSSLError",
    "OnlineLocalizer",
    "PSEUDORANGE",
    "RANGE",
    "Param",
    "RangeEstimate",
    "RangeMeasurement",
    "SegmentContext",
    "UnknownLandmarkError",
    "UserError",
    "__version__",
    "build_backend",
    "build_frontend",
    "load_config",
    "register",
]


def __getattr__(name: str):  # lazy: the pipeline pulls in numpy-heavy code only when used
    if name == "OnlineLocalizer":
        from .pipeline import OnlineLocalizer

        return OnlineLocalizer
    raise AttributeError(f"module 'mono_ssl' has no attribute {name!r}")
