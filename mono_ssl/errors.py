"""Exception types shared by every part of mono-ssl."""

from __future__ import annotations


class MonoSSLError(Exception):
    """Base class of every error mono-ssl raises on purpose."""


class ConfigError(MonoSSLError, ValueError):
    """A configuration is wrong: unknown or missing key, wrong type, unknown component name."""


class MeasurementError(MonoSSLError, ValueError):
    """A measurement is malformed (non-finite value, non-positive sigma, time going backwards)."""


class UnknownLandmarkError(MonoSSLError, KeyError):
    """A landmark id was asked for that the backend has never seen."""

    def __str__(self) -> str:  # KeyError quotes its message; keep it readable
        return str(self.args[0]) if self.args else ""


class EstimationError(MonoSSLError, RuntimeError):
    """The estimator could not produce an answer (for example an indeterminate factor graph)."""


class UserError(MonoSSLError):
    """A problem the command line reports as one line (missing file, bad audio) and exits non-zero."""
