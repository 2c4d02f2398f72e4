"""How much of a neural model's reading of a real room comes from the direct sound's level: the measured RIRs
of ``../shared/data/real_rirs/`` with their direct sound attenuated by 0-12 dB, played and read as
``mono-ssl evaluate --rirs`` does (20 segments of 0.2 s per RIR, 30 dB white noise, seed 0).

The direct sound is the RIR from 1 ms before to 2 ms after its onset, the first sample whose magnitude reaches
-20 dB of the RIR's peak (:func:`mono_ssl.datasets.real_rirs.direct_sound`); the rest (the reflections and the
reverberation) is left as measured. Attenuating it by ``x`` dB lowers the direct-to-reverberant ratio by ``x``
dB, which a distance read off that ratio (``DRR ∝ 1 / d²``) answers with ``10^(x / 20)`` times the distance. A
model that under-reads a room by a factor ``r`` and reads it right after ``x`` dB heard the direct sound ``x`` dB
louder, relative to the reverberation, than in the rooms it learned. Prints MAE and the median predicted/true
ratio per room. Usage::

    python benchmarks/real_rirs_direct_sound.py [--rirs ../shared/data/real_rirs] [--models shipped paper-room]
                                                [--checkpoints PATH ...]
"""

from __future__ import annotations

import argparse
import dataclasses
import platform
import sys
from pathlib import Path

import numpy as np

sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

ATTENUATIONS_DB = (0.0, 3.0, 6.0, 9.0, 12.0)


def attenuate_direct(rir: np.ndarray, db: float) -> np.ndarray:
    """``rir`` with its direct sound (:func:`mono_ssl.datasets.real_rirs.direct_sound`) scaled by -``db`` dB."""
    from mono_ssl.datasets.real_rirs import direct_sound

    h = np.asarray(rir, dtype=np.float64).copy()
    h[direct_sound(h)] *= 10 ** (-db / 20)
    return h


def main() -> None:
    from mono_ssl import build_frontend
    from mono_ssl.datasets.real_rirs import load_rir_set, predict_rirs

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rirs", default="../shared/data/real_rirs")
    parser.add_argument("--models", nargs="*", default=["shipped", "paper-room"])
    parser.add_argument("--checkpoints", nargs="*", default=[])
    args = parser.parse_args()
    rirs = load_rir_set(args.rirs)
    frontends = {m: build_frontend({"type": "neural", "model": m}) for m in args.models}
    frontends.update({Path(c).name: build_frontend({"type": "neural", "checkpoint": c}) for c in args.checkpoints})
    rooms = sorted({r.room for r in rirs})
    print(f"# {len(rirs)} RIRs from {args.rirs}, {platform.machine()}; MAE (m) and median predicted/true by room")
    print("\n| model | direct sound | MAE (m) | " + " | ".join(rooms) + " |")
    print("|---|---|---|" + "---|" * len(rooms))
    for name, frontend in frontends.items():
        for db in ATTENUATIONS_DB:
            played = [dataclasses.replace(r, rir=attenuate_direct(r.rir, db)) for r in rirs]
            p = predict_rirs(frontend, played, seed=0)
            room = np.array(p.room)
            ratios = " | ".join(f"{np.median(p.pred[room == k] / p.truth[room == k]):.2f}" for k in rooms)
            print(f"| {name} | -{db:g} dB | {np.abs(p.pred - p.truth).mean():.3f} | {ratios} |", flush=True)


if __name__ == "__main__":
    main()
