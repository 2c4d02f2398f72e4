"""The image-source method (pyroomacoustics, an optional extra) behind the FRAM-RIR interface.

Lets a model trained on FRAM-RIR be tested on rooms from a different simulator. Wall absorption and the
reflection order come from Sabine's formula for the requested T60 (``pyroomacoustics.inverse_sabine``),
at full order. The output is aligned with :func:`~mono_ssl.sim.fram.fram_rir`: the direct path arrives at
``distance / c`` (pyroomacoustics' fractional-delay lead-in is removed) with amplitude ``1 / distance``,
as pyroomacoustics scales it.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from mono_ssl.errors import ConfigError

from . import validate
from .fram import SPEED_OF_SOUND


def available() -> bool:
    """Whether pyroomacoustics can be imported."""
    try:
        import pyroomacoustics  # noqa: F401
    except ImportError:
        return False
    return True


def ism_rir(room_dim: Any, rt60: Any, source: Any, mics: Any, fs: int = 16000,
            max_order: int | None = None) -> np.ndarray:
    """Image-source RIRs (n_mics, n) from one ``source`` (x, y, z) to ``mics`` (n_mics, 3), metres.

    ``max_order`` defaults to the order pyroomacoustics derives for ``rt60`` (full order).
    """
    dims = validate.room_dims(room_dim)
    t60 = validate.rt60_value(rt60, dims)
    fs = validate.sample_rate(fs)
    src = validate.points_in_room("source", source, dims)
    if len(src) != 1:
        raise ConfigError(f"source must be one (x, y, z) position, got {len(src)}")
    mic = validate.points_in_room("mics", mics, dims)
    try:
        import pyroomacoustics as pra
    except ImportError:
        raise ConfigError("method='ism' needs pyroomacoustics: pip install 'mono-ssl[ism]'") from None
    try:
        absorption, order = pra.inverse_sabine(t60, dims.tolist(), c=SPEED_OF_SOUND)
    except ValueError as exc:
        raise ConfigError(f"rt60={t60!r} s is not reachable in room {tuple(dims.tolist())!r}: {exc}") from None
    room = pra.ShoeBox(dims.tolist(), fs=fs, materials=pra.Material(absorption),
                       max_order=order if max_order is None else int(max_order))
    room.set_sound_speed(SPEED_OF_SOUND)
    room.add_source(src[0].tolist())
    room.add_microphone_array(pra.MicrophoneArray(mic.T, fs))
    room.compute_rir()
    lead = pra.constants.get("frac_delay_length") // 2
    rirs = [np.asarray(room.rir[m][0], dtype=float)[lead:] for m in range(len(mic))]
    n = max(len(r) for r in rirs)
    out = np.zeros((len(mic), n))
    for m, r in enumerate(rirs):
        out[m, :len(r)] = r
    return out
