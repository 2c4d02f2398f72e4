"""How often the toa front-end acquires the direct path: random rooms, sources, clocks and noise.

Each scene draws a shoebox room (4-9 × 4-10 × 2.5-4 m), T60 0.3-1.0 s, either RIR mode of the project's
simulator, a source anywhere 0.4 m from the walls at 0.5-2 m height, an SNR of 0, 10, 20 or 30 dB and a
loudspeaker clock of -60..+60 ppm with a drawn start phase; the microphone (1.5 m high) starts near the
room's middle. The first arrival the front-end reports (its first measurement) is compared with the true
direct path's lag on the microphone's clock; within one sample counts as acquired. Prints the failures
and the rate. Usage::

    python benchmarks/toa_acquisition.py [--scenes 100] [--seed 1]
"""

from __future__ import annotations

import argparse

import numpy as np

from mono_ssl.registry import build_frontend
from mono_ssl.sim import simulate_recording
from mono_ssl.trajectories import circle
from mono_ssl.types import SegmentContext

C = 343.0
FS = 16000
P = 1600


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
                            f"{error:+.1f} samples")
    for line in failures:
        print(line)
    print(f"\nacquired the direct path in {tried - len(failures)} of {tried} scenes "
          f"(faithful: {by_mode[False][1] - by_mode[False][0]}/{by_mode[False][1]}, "
          f"T60-calibrated: {by_mode[True][1] - by_mode[True][0]}/{by_mode[True][1]})")


if __name__ == "__main__":
    main()
