"""The time-of-arrival front-end on measured real-room impulse responses: does the arrival it finds in the
audio agree with each RIR's own direct-path onset, up to one constant per room?

Each RIR (a folder of WAVs with ``metadata.csv``: ``file,distance_m,room``; read by
:func:`mono_ssl.datasets.real_rirs.load_rir_set`) is played as the data's README says
(:func:`mono_ssl.datasets.real_rirs.play`): folded modulo one chirp period, circularly convolved with one
period of the chirp and tiled, here for ``--seconds`` s, with white noise at ``--snr`` dB. The ``toa``
front-end runs on it as on a stationary robot. The RIR's own onset is the first local maximum of its
analytic envelope (band 0-8 kHz) within 20 dB of its strongest tap and 30 ms before it, refined by a
parabola: an independent reading of the same direct path. The table gives, per RIR, the front-end's
median pseudo-range ρ, ``c · onset``, their difference, and that difference less its room's median; the
acceptance bound is 3 cm on the last.

    python benchmarks/toa_real_rirs.py [--rirs ../shared/data/real_rirs] [--snr 20] [--seconds 3]
"""

from __future__ import annotations

import argparse
import platform
from pathlib import Path

import numpy as np
from scipy.signal import hilbert

from mono_ssl.datasets.real_rirs import load_rir_set, play
from mono_ssl.pipeline import RangeStream, replay
from mono_ssl.registry import build_frontend

FS = 16000
C = 343.0


def onset_samples(rir: np.ndarray, within_db: float = 20.0, search_ms: float = 50.0) -> float:
    """The RIR's direct-path onset (samples): the first maximum of its envelope within ``within_db`` of the
    strongest, at most ``search_ms`` before it, refined by a parabola through its neighbours. The envelope
    is that of the RIR band-limited by a Hann window over 0-8 kHz, which keeps the ripple of the measured
    onset (the loudspeaker's and the resampling filter's ringing, ~2 samples apart) from passing for
    arrivals."""
    spectrum = np.fft.rfft(rir)
    freqs = np.fft.rfftfreq(len(rir), 1.0 / FS)
    spectrum *= 0.5 - 0.5 * np.cos(2 * np.pi * freqs / (FS / 2))
    env = np.abs(hilbert(np.fft.irfft(spectrum, n=len(rir))))
    main = int(np.argmax(env))
    level = env[main] * 10 ** (-within_db / 20)
    first = main
    for k in range(max(main - int(search_ms * 1e-3 * FS), 1), main):
        if env[k] > level and env[k] >= env[k - 1] and env[k] >= env[k + 1]:
            first = k
            break
    y0, y1, y2 = env[first - 1], env[first], env[first + 1]
    return first + 0.5 * (y0 - y2) / (y0 - 2 * y1 + y2)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rirs", default="../shared/data/real_rirs", help="folder with metadata.csv and WAVs")
    parser.add_argument("--snr", type=float, default=20.0, help="noise, dB (default 20)")
    parser.add_argument("--seconds", type=float, default=3.0, help="audio per RIR, s (default 3)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    folder = Path(args.rirs)
    results = []
    for i, entry in enumerate(load_rir_set(folder)):
        rir = entry.rir
        audio = play(rir, args.seconds, args.snr, args.seed + i)
        frontend = build_frontend({"type": "toa"})
        stream = RangeStream(frontend, fs=FS)
        times = np.arange(0.0, args.seconds + 0.2, 0.1)
        ms = list(replay(stream, audio, times, np.zeros((len(times), 3))))
        rho = np.array([m.range for m in ms])
        sigma = np.array([m.sigma for m in ms])
        onset = onset_samples(rir)
        results.append({"file": entry.file, "room": entry.room, "distance": entry.distance,
                        "rho": float(np.median(rho)) if len(rho) else np.nan,
                        "spread": float(np.std(rho)) if len(rho) else np.nan,
                        "sigma": float(np.median(sigma)) if len(sigma) else np.nan,
                        "onset_m": C * onset / FS, "n": len(rho), "segments": stream.stats.segments})
    by_room: dict[str, list[dict]] = {}
    for r in results:
        r["difference"] = r["rho"] - r["onset_m"]
        by_room.setdefault(r["room"], []).append(r)
    worst = 0.0
    print(f"toa front-end on measured RIRs ({folder}), {args.snr:g} dB SNR, {args.seconds:g} s each; "
          f"{platform.processor() or platform.machine()}")
    print("| room | nominal d (m) | c·onset (m) | median ρ (m) | ρ spread (m) | stated σ (m) | ρ − c·onset (m) | "
          "less room median (cm) | measured/segments |")
    print("|---|---|---|---|---|---|---|---|---|")
    for room, group in by_room.items():
        constant = float(np.median([g["difference"] for g in group]))
        for g in group:
            dev = g["difference"] - constant
            worst = max(worst, abs(dev)) if np.isfinite(dev) else np.inf
            print(f"| {room} | {g['distance']:.2f} | {g['onset_m']:.4f} | {g['rho']:.4f} | {g['spread']:.4f} | "
                  f"{g['sigma']:.4f} | {g['difference']:.4f} | {100 * dev:+.2f} | {g['n']}/{g['segments']} |")
    print(f"\nworst deviation from the room's constant: {100 * worst:.2f} cm (bound 3 cm): "
          f"{'met' if worst <= 0.03 else 'NOT met'}")


if __name__ == "__main__":
    main()
