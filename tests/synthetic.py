"""Synthetic inputs shared by several test files."""

from __future__ import annotations

import numpy as np

FS = 16000


def synthetic_rir(distance: float, seed: int, n: int = 4000) -> np.ndarray:
    """A direct path at d / c with amplitude 1 / d and an exponentially decaying diffuse tail (16 kHz)."""
    rng = np.random.default_rng(seed)
    h = np.zeros(n)
    delay = int(round(distance / 343.0 * FS))
    h[delay] = 1.0 / distance
    tail = np.arange(delay + 10, n)
    h[tail] += 0.05 * rng.standard_normal(tail.size) * np.exp(-(tail - delay) / 800)
    return h
