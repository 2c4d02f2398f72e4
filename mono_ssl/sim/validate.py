"""Checks of simulation inputs, each raising an error that names the parameter and its value.

Units: metres, seconds, hertz. Room coordinates have the origin in a corner, ``0 <= x <= Lx`` etc.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from mono_ssl.errors import ConfigError

#: Sabine's constant 24 ln(10) / c in s/m (c = 343 m/s): T60 = SABINE * V / (S * alpha).
SABINE = 0.161


def room_dims(room_dim: Any) -> np.ndarray:
    """``room_dim`` as a float array (3,) of positive, finite lengths in metres."""
    try:
        dims = np.asarray(room_dim, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise ConfigError(f"room_dim must be three lengths in metres, got {room_dim!r}") from None
    if dims.shape != (3,):
        raise ConfigError(f"room_dim must be three lengths (Lx, Ly, Lz) in metres, got {room_dim!r}")
    if not np.all(np.isfinite(dims)) or np.any(dims <= 0):
        raise ConfigError(f"room_dim must be positive and finite, got {tuple(dims.tolist())!r}")
    return dims


def mean_free_radius(dims: np.ndarray) -> float:
    """``R = V / S = 1 / (2 (1/Lx + 1/Ly + 1/Lz))`` in metres (a quarter of the mean free path)."""
    return float(1.0 / (2.0 * np.sum(1.0 / dims)))


def min_rt60(dims: np.ndarray) -> float:
    """The shortest T60 (s) a shoebox allows: Sabine's formula with every wall fully absorbing."""
    return SABINE * mean_free_radius(dims)


def rt60_value(rt60: Any, dims: np.ndarray) -> float:
    """``rt60`` (s) as a float, positive and at least the room's fully-absorbing Sabine T60."""
    try:
        value = float(rt60)
    except (TypeError, ValueError):
        raise ConfigError(f"rt60 must be a number of seconds, got {rt60!r}") from None
    if not math.isfinite(value) or value <= 0:
        raise ConfigError(f"rt60 must be > 0 s, got {rt60!r}")
    shortest = min_rt60(dims)
    if value < shortest:
        raise ConfigError(f"rt60={value!r} s is shorter than room {tuple(dims.tolist())!r} allows "
                          f"(Sabine with fully absorbing walls gives {shortest:.3f} s)")
    return value


def sample_rate(fs: Any) -> int:
    """``fs`` (Hz) as a positive int."""
    if isinstance(fs, bool) or not isinstance(fs, (int, float, np.integer, np.floating)):
        raise ConfigError(f"fs must be a positive sampling rate in Hz, got {fs!r}")
    if not math.isfinite(float(fs)) or fs <= 0 or float(fs) != int(fs):
        raise ConfigError(f"fs must be a positive integer sampling rate in Hz, got {fs!r}")
    return int(fs)


def points_in_room(name: str, points: Any, dims: np.ndarray) -> np.ndarray:
    """``points`` as an array (n, 3) of positions strictly inside the room (metres)."""
    try:
        arr = np.asarray(points, dtype=float)
    except (TypeError, ValueError):
        raise ConfigError(f"{name} must be (x, y, z) positions in metres, got {points!r}") from None
    if arr.ndim == 1:
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != 3 or len(arr) == 0:
        raise ConfigError(f"{name} must be one or more (x, y, z) positions in metres, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ConfigError(f"{name} must be finite, got {arr.tolist()!r}")
    outside = np.any((arr <= 0) | (arr >= dims), axis=1)
    if np.any(outside):
        k = int(np.argmax(outside))
        label = name if len(arr) == 1 else f"{name}[{k}]"
        raise ConfigError(f"{label}={tuple(arr[k].tolist())!r} is outside room {tuple(dims.tolist())!r} "
                          f"(coordinates must lie strictly between 0 and the room's dimensions)")
    return arr
