"""How often the toa front-end acquires the direct path: random rooms, sources, clocks and noise.

Each scene draws a shoebox room (4-9 × 4-10 × 2.5-4 m), T60 0.3-1.0 s, either RIR mode of the project's
simulator, a source anywhere 0.4 m from the walls at 0.5-2 m height, an SNR of 0, 10, 20 or 30 dB and a
loudspeaker clock of -60..+60 ppm with a drawn start phase; the microphone (1.5 m high) starts near the
room's middle. The first arrival the front-end reports (its first measurement) is compared with the true
direct path's lag on the microphone's clock; within one sample counts as acquired. Prints the failures
and the rate. For each miss it also reads the tap the front-end took off the first segment's matched-filter
envelope: its level against the direct path's, how long after a direct path it arrives (for a tap before
the direct path: after the previous period's), and the level that spherical spreading alone allows a single
reflection that late, 20 log10(d / (d + c τ)). Usage::

    python benchmarks/toa_acquisition.py [--scenes 100] [--seed 1]
"""

from __future__ import annotations

import argparse

import numpy as np

from frontends.toa import chirp_period, tukey_band
from mono_ssl.registry import build_frontend
from mono_ssl.sim import simulate_recording
from mono_ssl.trajectories import circle
from mono_ssl.types import SegmentContext

C = 343.0
FS = 16000
P = 1600


def envelope(segment: np.ndarray) -> np.ndarray:
    """The Hann-tapered analytic envelope of ``segment`` folded modulo the period and circularly correlated
    with one chirp period (lag 0 at the segment's first sample), as the front-end's acquisition reads it."""
    spectrum = np.fft.rfft(segment[: len(segment) // P * P].reshape(-1, P).mean(axis=0))
    spectrum *= np.conj(np.fft.rfft(chirp_period(FS, 0.0, 8000.0, P / FS)))
    spectrum *= tukey_band(np.fft.rfftfreq(P, 1.0 / FS), 0.0, 8000.0, 1.0)
    weight = np.full(len(spectrum), 2.0)
    weight[0] = weight[-1] = 1.0
    return np.abs(np.fft.ifft(np.concatenate([spectrum * weight, np.zeros(P - len(spectrum))])))


def taken_tap(segment: np.ndarray, lag: float, true_lag: float, d3: float) -> str:
    """What the front-end took instead of the direct path: level, delay and the spreading bound."""
    env = envelope(segment)
    level = 20 * np.log10(env[int(round(lag)) % P] / env[int(round(true_lag)) % P])
    after = ((lag - true_lag) % P) / FS  # the tap's delay after a direct path (the previous period's if before)
    bound = 20 * np.log10(d3 / (d3 + C * after))
    return (f"took a tap {level:+.1f} dB re the direct path, {1e3 * after:.1f} ms after one "
            f"(spreading: <= {bound:.1f} dB)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenes", type=int, default=100)
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args()
    rng = np.random.default_rng(args.seed)
    trajectory = circle(1.0, 0.04, 10.0, 0.003, (0.0, 0.0, 0.0))  # 0.5 s
    failures, tried = [], 0
    by_mode = {False: [0, 0], True: [0, 0]}
    for i in range(args.scenes):
        dims = rng.uniform([4.0, 4.0, 2.5], [9.0, 10.0, 4.0])
        rt60 = float(rng.uniform(0.3, 1.0))
        calibrated = bool(rng.integers(2))
        origin = (dims[0] / 2 - 0.5 + rng.uniform(-0.5, 0.5), dims[1] / 2 - 1.0 + rng.uniform(-0.5, 0.5), 0.0)
        source = rng.uniform([0.4, 0.4, 0.5], [dims[0] - 0.4, dims[1] - 0.4, 2.0])
        snr = float(rng.choice([0.0, 10.0, 20.0, 30.0]))
        ppm = float(rng.uniform(-60.0, 60.0))
        try:
            rec = simulate_recording(dims, rt60, source, trajectory, frame_origin=origin, snr_db=snr,
                                     seed=args.seed * 1000 + i, source_clock_ppm=ppm, calibrate_t60=calibrated)
        except Exception:  # a scene the simulator refuses (the T60 too short for the distance): not counted
            continue
        tried += 1
        frontend = build_frontend({"type": "toa"})
        audio = rec.audio.astype(float)
        estimate, k = None, 0
        for k in range(3):
            estimate = frontend.estimate(audio[k * P:k * P + 2 * P], FS, SegmentContext(0.1 * k + 0.1))
            if estimate is not None:
                break
        t = 0.1 * k + 0.1
        d3 = float(np.hypot(rec.distance(t), source[2] - rec.mic_height))
        true_lag = ((d3 / C - rec.source_phase - ppm * 1e-6 * t) * FS) % P
        lag = (estimate.range / C * FS) % P if estimate is not None else np.nan
        error = (lag - true_lag + P / 2) % P - P / 2
        by_mode[calibrated][1] += 1
        if not abs(error) < 1.0:
            by_mode[calibrated][0] += 1
            failures.append(f"scene {i}: room {np.round(dims, 1).tolist()} m, T60 {rt60:.2f} s, "
                            f"{'T60-calibrated' if calibrated else 'faithful'}, {snr:g} dB, d {d3:.2f} m: "
                            f"{error:+.1f} samples; "
                            + (taken_tap(audio[k * P:k * P + 2 * P], lag, true_lag, d3) if estimate is not None
                               else "no arrival"))
    for line in failures:
        print(line)
    print(f"\nacquired the direct path in {tried - len(failures)} of {tried} scenes "
          f"(faithful: {by_mode[False][1] - by_mode[False][0]}/{by_mode[False][1]}, "
          f"T60-calibrated: {by_mode[True][1] - by_mode[True][0]}/{by_mode[True][1]})")


if __name__ == "__main__":
    main()
