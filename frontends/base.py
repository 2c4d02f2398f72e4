"""The abstract range front-end."""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence

import numpy as np

from mono_ssl.registry import Configurable
from mono_ssl.types import RangeEstimate, SegmentContext

__all__ = ["RangeFrontend", "SegmentContext"]


class RangeFrontend(Configurable, ABC):
    """Audio segment -> :class:`RangeEstimate` (range and sigma in metres), or ``None`` when the
    segment carries no usable signal (silence, all zeros, heavy clipping)."""

    @abstractmethod
    def estimate(self, audio: np.ndarray, fs: int, context: SegmentContext | None = None) -> RangeEstimate | None:
        """Estimate the source distance from one mono segment sampled at ``fs`` Hz."""

    def estimate_batch(self, segments: Sequence[np.ndarray], fs: int,
                       contexts: Sequence[SegmentContext | None] | None = None) -> list[RangeEstimate | None]:
        """Estimate many segments; subclasses override this with a batched forward pass."""
        contexts = contexts if contexts is not None else [None] * len(segments)
        return [self.estimate(seg, fs, ctx) for seg, ctx in zip(segments, contexts, strict=True)]
