"""The ``ensemble`` front-end: several range front-ends on each segment, reported as their mixture.

Each member ``i`` (any front-end that returns ranges, e.g. ``neural`` models trained on different data)
gives ``(r_i, σ_i)`` for the segment. With weights ``w_i`` (``Σ w_i = 1``, equal by default) the ensemble
reports the mean and standard deviation of the mixture of the members' Gaussians:

    r = Σ w_i r_i,    σ² = Σ w_i σ_i² + Σ w_i (r_i − r)²,

the members' own variance plus their disagreement. In a room that none of the members has heard their
room-dependent biases differ, so they disagree, and the stated sigma widens where the members' own
sigmas, fitted on the rooms they learned, would be too narrow.

A segment for which any member returns ``None`` (silence, clipping, too short: the members apply the same
checks) gives ``None``; input the members refuse with a MeasurementError (NaN, bad shape) raises it. A
member that returns a pseudo-range (``toa``) is refused: the mixture is of ranges only.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from mono_ssl.config import Param
from mono_ssl.errors import ConfigError, MeasurementError
from mono_ssl.types import RANGE, RangeEstimate

from .base import RangeFrontend, SegmentContext

#: The members of ``{type: ensemble}`` without ``members``: the project's model and the paper authors'.
DEFAULT_MEMBERS = ({"type": "neural", "model": "shipped"}, {"type": "neural", "model": "paper-room"})
#: Front-end types whose estimates are not ranges.
PSEUDORANGE_TYPES = ("toa",)


def mixture(ranges: Sequence[float], sigmas: Sequence[float], weights: Sequence[float]) -> tuple[float, float]:
    """Mean and standard deviation (m) of the mixture ``Σ w_i N(r_i, σ_i²)`` (``weights`` sum to 1)."""
    r = np.asarray(ranges, dtype=float)
    s = np.asarray(sigmas, dtype=float)
    w = np.asarray(weights, dtype=float)
    mean = float(w @ r)
    variance = float(w @ (s * s) + w @ ((r - mean) ** 2))
    return mean, math.sqrt(variance)


class EnsembleFrontend(RangeFrontend):
    """Range front-ends combined as the mixture of their estimates (module docstring)."""

    type_name = "ensemble"
    params = {
        "members": Param(DEFAULT_MEMBERS, "any",
                         "the members' front-end configs (a list of at least two mappings with a 'type'); "
                         "default: the shipped and the paper-room neural models"),
        "weights": Param(None, "any", "each member's weight (a list of positive numbers, normalised to sum 1); "
                                      "null: equal", nullable=True),
    }

    def __init__(self, *, members: Any, weights: Any) -> None:
        from mono_ssl.registry import build_frontend

        owner = f"type {self.type_name!r}"
        if not isinstance(members, Sequence) or isinstance(members, (str, bytes)) or len(members) < 2:
            raise ConfigError(f"<config>: key 'members' of {owner} must be a list of at least two front-end "
                              f"configs, got {members!r}")
        for k, member in enumerate(members):
            if not isinstance(member, Mapping):
                raise ConfigError(f"<config>: member {k} of {owner} must be a front-end config (a mapping with a "
                                  f"'type'), got {member!r}")
            if member.get("type") in PSEUDORANGE_TYPES or member.get("type") == self.type_name:
                raise ConfigError(f"<config>: member {k} of {owner} is of type {member.get('type')!r}; an "
                                  f"ensemble combines front-ends that return ranges (e.g. 'neural')")
        n = len(members)
        if weights is None:
            w = np.full(n, 1.0 / n)
        else:
            try:
                w = np.array([float(x) for x in weights]) if not isinstance(weights, (str, bytes)) else None
            except (TypeError, ValueError):
                w = None
            if w is None or len(w) != n or not np.all(np.isfinite(w)) or not np.all(w > 0):
                raise ConfigError(f"<config>: key 'weights' of {owner} must be {n} positive numbers, one per "
                                  f"member, got {weights!r}")
            w = w / w.sum()
        self.weights = w
        self.member_configs = [dict(m) for m in members]
        self.members = [build_frontend(m) for m in members]
        #: True when every member states a calibrated sigma.
        self.sigma_calibrated = all(getattr(m, "sigma_calibrated", True) for m in self.members)
        self.fallback_sigma = max((getattr(m, "fallback_sigma", 0.0) for m in self.members), default=0.0)

    def _combine(self, estimates: Sequence[RangeEstimate | None]) -> RangeEstimate | None:
        if any(e is None for e in estimates):
            return None
        for k, e in enumerate(estimates):
            if e.kind != RANGE:  # type: ignore[union-attr]
                raise MeasurementError(f"ensemble member {k} ({self.member_configs[k].get('type')!r}) returned a "
                                       f"{e.kind}; an ensemble combines ranges only")  # type: ignore[union-attr]
        mean, sigma = mixture([e.range for e in estimates], [e.sigma for e in estimates],  # type: ignore[union-attr]
                              self.weights)
        return RangeEstimate(max(mean, 0.0), sigma)

    def estimate(self, audio: np.ndarray, fs: int, context: SegmentContext | None = None) -> RangeEstimate | None:
        """The members' mixture for one segment, or None if any member finds no usable signal."""
        return self._combine([m.estimate(audio, fs, context) for m in self.members])

    def estimate_batch(self, segments: Sequence[np.ndarray], fs: int,
                       contexts: Sequence[SegmentContext | None] | None = None) -> list[RangeEstimate | None]:
        """Like :meth:`estimate` for many segments, each member on the whole batch."""
        per_member = [m.estimate_batch(segments, fs, contexts) for m in self.members]
        return [self._combine(column) for column in zip(*per_member, strict=True)]

    def describe(self) -> dict[str, Any]:
        """The members (each one's own description), their weights, and what runs their segments one at a
        time (``small_batch_runner``: the members' runners joined by ``+``)."""
        members = [m.describe() if hasattr(m, "describe") else {"type": m.type_name} for m in self.members]
        runners = [str(d.get("small_batch_runner") or d.get("type")) for d in members]
        return {"type": self.type_name, "weights": self.weights.tolist(), "members": members,
                "small_batch_runner": "+".join(runners)}
