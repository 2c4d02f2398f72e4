"""Acoustic simulation: FRAM-RIR room impulse responses, the chirp source, moving-robot recordings and
the Sim1-Sim4 distance data sets (the paper's Section IV, Table I).

Units: metres, seconds, hertz; room coordinates have the origin in a corner of the shoebox.
``simulate_rir`` and the signal helpers need only numpy/scipy; the data sets load torch on first use.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from mono_ssl.errors import ConfigError

from .acoustics import drr_db, energy_decay_curve, schroeder_t60
from .fram import EARLY_RANGE, SPEED_OF_SOUND, early_part, fram_rir, fram_rirs
from .signals import chirp, chirp_train, periodic_response

METHODS = ("fram", "ism")

__all__ = [
    "EARLY_RANGE",
    "METHODS",
    "SPEED_OF_SOUND",
    "DatasetSpec",
    "DistanceDataset",
    "Recording",
    "chirp",
    "chirp_train",
    "drr_db",
    "early_part",
    "energy_decay_curve",
    "fram_rir",
    "fram_rirs",
    "load_dataset_spec",
    "periodic_response",
    "schroeder_t60",
    "simulate_ism_recording",
    "simulate_recording",
    "simulate_rir",
]

_LAZY = {
    "DatasetSpec": "datasets",
    "DistanceDataset": "datasets",
    "load_dataset_spec": "datasets",
    "Recording": "recording",
    "simulate_recording": "recording",
    "simulate_ism_recording": "ism",
}


def simulate_rir(room_dim: Any, rt60: Any, source: Any, mics: Any, fs: int = 16000, seed: Any = None,
                 method: str = "fram", calibrate_t60: bool = False) -> np.ndarray:
    """Room impulse responses (n_mics, n_samples) from one ``source`` (x, y, z) to ``mics`` (n_mics, 3).

    ``room_dim`` (Lx, Ly, Lz) and positions in metres (room coordinates), ``rt60`` in seconds, ``fs`` in
    Hz. ``method="fram"``: FRAM-RIR (:mod:`mono_ssl.sim.fram`), deterministic for a given ``seed``;
    ``calibrate_t60=False`` is the published recipe (its measured T60 is about 2.2-2.5x ``rt60``),
    ``True`` makes the measured T60 match ``rt60``. ``method="ism"``: pyroomacoustics' image-source
    method at full order (the optional ``ism`` extra; ``seed`` and ``calibrate_t60`` are ignored).
    Amplitude 1 is the direct path at 1 m; the direct path arrives at ``distance / SPEED_OF_SOUND``.
    """
    if method == "fram":
        return fram_rir(room_dim, rt60, source, mics, fs=fs, seed=seed, calibrate_t60=calibrate_t60)
    if method == "ism":
        from .ism import ism_rir

        return ism_rir(room_dim, rt60, source, mics, fs=fs)
    raise ConfigError(f"method must be one of {', '.join(repr(m) for m in METHODS)}; got {method!r}")


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module 'mono_ssl.sim' has no attribute {name!r}")
