"""The direct-to-reverberant ratio by octave band: the measured RIRs of ``../shared/data/real_rirs/`` beside the
project's FRAM-RIR simulation of the same rooms, distances and T30s, with an omnidirectional loudspeaker and with
an aimed directional one that is omnidirectional below a crossover (``augment: directivity_hz``); beside them
each RIR's early decay time and T20 (Schroeder integral from the direct sound, fits over 0 to -10 and -5 to
-25 dB).

A learned distance estimator reads, above all, how loud the direct sound is against the reverberation. Where a
real room's ratio is above the simulation's at the same distance, a model trained on the simulation hears the
source nearer than it is. The band-by-band difference tells the causes apart: a room whose reverberation the
simulator gets wrong shifts every band alike, while a loudspeaker that beams its treble at the microphone raises
the upper bands only.

Direct sound: from 1 ms before to 2 ms after the onset (the first sample within 20 dB of the RIR's peak:
:func:`mono_ssl.datasets.real_rirs.direct_sound`); reverberation: everything after it. Bands: octaves at 0.25-4 kHz and
5.7-7.9 kHz, fourth-order Butterworth, zero phase. Simulated rooms: shoeboxes with the dimensions published with
the AIR database (booth 3.0 x 1.8 x 2.2 m, meeting room 8.0 x 5.0 x 3.1 m; the Aula Carolina, a former church,
approximated as 19 x 30 x 12 m), the file's T30 as the T60, source and microphone 1.5 m high, placed about the
room's centre along its long axis (along the diagonal where that is too short), each figure the mean of
``--seeds`` FRAM draws. The directional loudspeaker faces the microphone with the pattern ``a`` (``--pattern``,
0.25: hypercardioid, +6 dB on axis) above the crossover (``--crossover-hz``): its direct sound is the
omnidirectional one times ``G(f) = 1 + (g - 1) w(f)`` (:func:`mono_ssl.sim.augment.directivity_weight`), so its
ratio in a band is the omnidirectional one plus ``10 log10`` of the band's mean ``|G|²``. Usage::

    python benchmarks/real_rirs_drr.py [--rirs ../shared/data/real_rirs] [--seeds 8] [--pattern 0.25]
                                       [--crossover-hz 1000]
"""

from __future__ import annotations

import argparse
import csv
import math
import platform
import sys
from pathlib import Path

import numpy as np

sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

FS = 16000
BANDS_HZ = ((177.0, 354.0), (354.0, 707.0), (707.0, 1414.0), (1414.0, 2828.0), (2828.0, 5657.0), (5657.0, 7900.0))
ROOMS_M = {"booth": (3.0, 1.8, 2.2), "meeting": (8.0, 5.0, 3.1), "aula_carolina": (19.0, 30.0, 12.0)}
HEIGHT_M = 1.5


def band_drr(rir: np.ndarray) -> np.ndarray:
    """Broadband and per-band DRR (dB) of ``rir``: (1 + len(BANDS_HZ),)."""
    from scipy.signal import butter, sosfiltfilt

    from mono_ssl.datasets.real_rirs import direct_sound

    h = np.asarray(rir, dtype=np.float64)
    window = direct_sound(h, FS)
    lo, hi = window.start, window.stop

    def ratio(x: np.ndarray) -> float:
        return float(10 * np.log10(np.sum(x[lo:hi] ** 2) / np.sum(x[hi:] ** 2)))

    out = [ratio(h)]
    for f1, f2 in BANDS_HZ:
        out.append(ratio(sosfiltfilt(butter(4, [f1, f2], btype="band", fs=FS, output="sos"), h)))
    return np.array(out)


def decay_times(rir: np.ndarray) -> tuple[float, float]:
    """(EDT, T20) of ``rir`` in seconds from its Schroeder integral from the direct sound's start: the line fitted
    over 0 to -10 dB and over -5 to -25 dB, extrapolated to -60 dB (nan where the integral does not reach it)."""
    from mono_ssl.datasets.real_rirs import direct_sound

    h = np.asarray(rir, dtype=np.float64)
    energy = h[direct_sound(h, FS).start:] ** 2
    edc = 10 * np.log10(np.maximum(np.cumsum(energy[::-1])[::-1] / energy.sum(), 1e-30))
    t = np.arange(len(edc)) / FS

    def fit(lo: float, hi: float) -> float:
        inside = (edc <= lo) & (edc >= hi)
        if inside.sum() < 8:
            return float("nan")
        slope = np.polyfit(t[inside], edc[inside], 1)[0]
        return float(-60.0 / slope) if slope < 0 else float("nan")

    return fit(-0.01, -10.0), fit(-5.0, -25.0)


def positions(dims: tuple[float, float, float], distance: float) -> tuple[np.ndarray, np.ndarray]:
    """(source, microphone) ``distance`` apart at ``HEIGHT_M``, about the centre along the long axis, or along
    the floor's diagonal from 0.3 m off a corner where the long axis leaves less than 0.2 m to a wall."""
    lx, ly, _ = dims
    long_axis = np.array([1.0, 0.0]) if lx >= ly else np.array([0.0, 1.0])
    centre = np.array([lx, ly]) / 2
    if distance + 0.4 <= max(lx, ly):
        a, b = centre - long_axis * distance / 2, centre + long_axis * distance / 2
    else:
        u = np.array([lx - 0.6, ly - 0.6]) / math.hypot(lx - 0.6, ly - 0.6)
        a = np.array([0.3, 0.3])
        b = a + u * distance
    return np.r_[b, HEIGHT_M], np.r_[a, HEIGHT_M]


def directional_gain_db(pattern: float, crossover_hz: float) -> np.ndarray:
    """``10 log10`` of the mean ``|G(f)|²`` over the whole band and each of ``BANDS_HZ`` for an aimed pattern."""
    from mono_ssl.sim.augment import directivity_weight

    g = 1.0 / math.sqrt(pattern**2 + (1.0 - pattern) ** 2 / 3.0)  # on axis: 1 / the pattern's rms
    n = 16000
    f = np.fft.rfftfreq(n, 1 / FS)
    power = (1.0 + (g - 1.0) * directivity_weight(FS, n, crossover_hz)) ** 2
    out = [power[(f > 80) & (f < 7900)].mean()] + [power[(f >= f1) & (f < f2)].mean() for f1, f2 in BANDS_HZ]
    return 10 * np.log10(np.array(out))


def main() -> None:
    from mono_ssl.datasets.real_rirs import load_rir_set
    from mono_ssl.sim.fram import fram_rirs

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rirs", default="../shared/data/real_rirs")
    parser.add_argument("--seeds", type=int, default=8, help="FRAM draws averaged per simulated figure")
    parser.add_argument("--pattern", type=float, default=0.25, help="the directional pattern's omni part a")
    parser.add_argument("--crossover-hz", type=float, default=1000.0)
    args = parser.parse_args()
    rirs = load_rir_set(args.rirs)
    with open(Path(args.rirs) / "metadata.csv", newline="") as f:
        t30 = {row["file"]: float(row["t30_s"]) for row in csv.DictReader(f)}
    directional = directional_gain_db(args.pattern, args.crossover_hz)
    bands = " | ".join(f"{math.sqrt(a * b) / 1000:.2g} kHz" for a, b in BANDS_HZ)
    print(f"# DRR (dB) of {len(rirs)} measured RIRs and their simulations, {platform.machine()}; simulated: mean of "
          f"{args.seeds} FRAM draws; directional: a = {args.pattern:g} aimed, crossover {args.crossover_hz:g} Hz")
    print(f"\n| room | distance (m) | T30 (s) | RIR | EDT (s) | T20 (s) | broadband | {bands} |")
    print("|---|---|---|---|---|---|---|" + "---|" * len(BANDS_HZ))
    excess = {}
    for r in rirs:
        dims = ROOMS_M.get(r.room)
        rows = {"measured": band_drr(r.rir)}
        times = {"measured": decay_times(r.rir)}
        if dims is not None:
            source, mic = positions(dims, r.distance)
            for name, calibrated in (("FRAM faithful, omni", False), ("FRAM calibrated, omni", True)):
                hs = fram_rirs(dims, t30[r.file], np.repeat(source[None], args.seeds, 0),
                               np.repeat(mic[None], args.seeds, 0), fs=FS, seed=0, calibrate_t60=calibrated)
                rows[name] = np.mean([band_drr(h) for h in hs], axis=0)
                times[name] = tuple(np.nanmean([decay_times(h) for h in hs], axis=0))
            rows["FRAM faithful, directional"] = rows["FRAM faithful, omni"] + directional
            times["FRAM faithful, directional"] = times["FRAM faithful, omni"]
            excess.setdefault(r.room, []).append(rows["measured"] - rows["FRAM faithful, omni"])
        for i, (name, values) in enumerate(rows.items()):
            head = f"| {r.room} | {r.distance:g} | {t30[r.file]:.2f}" if i == 0 else "| | |"
            edt, t20 = times[name]
            print(f"{head} | {name} | {edt:.2f} | {t20:.2f} | " + " | ".join(f"{v:+.1f}" for v in values) + " |",
                  flush=True)
    print(f"\n| room | measured − FRAM faithful omni, mean over distances (dB): broadband | {bands} |")
    print("|---|---|" + "---|" * len(BANDS_HZ))
    for room, rows in excess.items():
        print(f"| {room} | " + " | ".join(f"{v:+.1f}" for v in np.mean(rows, axis=0)) + " |")
    print("| directional − omni (the model) | " + " | ".join(f"{v:+.1f}" for v in directional) + " |")


if __name__ == "__main__":
    main()
