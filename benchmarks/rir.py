"""RIRs per second: FRAM-RIR (one at a time and batched) against pyroomacoustics' image-source method.

The Sim1 room (5.9 x 6.9 x 2.9 m, T60 0.6 s), random source/microphone pairs 0.5 m from the walls.
Prints wall-clock and CPU rates (the CPU rate is the fairer one on a shared machine), the ratio to
pyroomacoustics, the Schroeder (T20) T60 of each method's RIRs, and the data-set samples per second of
one process against the training step rate.

    python benchmarks/rir.py [--n 200] [--n-ism 5] [--batch 64] [--samples 400]
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import numpy as np

from mono_ssl.sim import DistanceDataset, fram_rir, fram_rirs, schroeder_t60
from mono_ssl.sim.ism import available, ism_rir

ROOM = np.array([5.9, 6.9, 2.9])
RT60 = 0.6
FS = 16000
TRAINING_RATE = 200.0  # samples/s the front-end's training consumes (benchmarks/training.py)


def _pairs(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    return rng.uniform(0.5, ROOM - 0.5, (n, 3)), rng.uniform(0.5, ROOM - 0.5, (n, 3))


def _timed(fn):
    wall, cpu = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - wall, time.process_time() - cpu


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=200, help="FRAM-RIRs per measurement")
    parser.add_argument("--n-ism", type=int, default=5, help="pyroomacoustics RIRs")
    parser.add_argument("--batch", type=int, default=64, help="pairs per batched call")
    parser.add_argument("--samples", type=int, default=400, help="data-set samples")
    args = parser.parse_args()
    src, mic = _pairs(args.n)
    fram_rir(ROOM, RT60, src[0], mic[:1], seed=0)  # warm-up: imports, filter tables

    rows = []
    for calibrate in (False, True):
        label = "calibrated" if calibrate else "faithful"
        rirs, wall, cpu = _timed(lambda c=calibrate: [fram_rir(ROOM, RT60, s, m[None], seed=i, calibrate_t60=c)[0]
                                                      for i, (s, m) in enumerate(zip(src, mic))])
        rows.append((f"FRAM-RIR {label}, one at a time", args.n / wall, args.n / cpu,
                     np.nanmean([schroeder_t60(h, FS) for h in rirs])))

        def batched(c=calibrate):
            return [fram_rirs(ROOM, RT60, src[a:a + args.batch], mic[a:a + args.batch], seed=a, calibrate_t60=c)
                    for a in range(0, args.n, args.batch)]

        out, wall, cpu = _timed(batched)
        rows.append((f"FRAM-RIR {label}, batches of {args.batch}", args.n / wall, args.n / cpu,
                     np.nanmean([np.nanmean(schroeder_t60(h, FS)) for h in out])))
    ism_rate = None
    if available():
        ism_rir(ROOM, RT60, src[0], mic[:1], fs=FS)  # warm-up
        out, wall, cpu = _timed(lambda: [ism_rir(ROOM, RT60, s, m[None], fs=FS)[0]
                                         for s, m in zip(src[:args.n_ism], mic[:args.n_ism])])
        ism_rate = (args.n_ism / wall, args.n_ism / cpu)
        rows.append(("pyroomacoustics ISM, full order", *ism_rate, np.nanmean([schroeder_t60(h, FS) for h in out])))

    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, load average {load:.1f}; "
          f"room {tuple(ROOM.tolist())} m, nominal T60 {RT60} s, fs {FS} Hz")
    print(f"{'method':<40} {'RIR/s wall':>11} {'RIR/s CPU':>10} {'x ISM (CPU)':>12} {'T60 (s)':>8} {'T60/nominal':>12}")
    for name, wall_rate, cpu_rate, t60 in rows:
        ratio = f"{cpu_rate / ism_rate[1]:.0f}x" if ism_rate else "n/a"
        print(f"{name:<40} {wall_rate:>11.1f} {cpu_rate:>10.1f} {ratio:>12} {t60:>8.3f} {t60 / RT60:>12.2f}")
    if ism_rate is None:
        print("pyroomacoustics is not installed (pip install 'mono-ssl[ism]'): no ISM comparison")

    import torch

    torch.set_num_threads(1)
    print(f"\n{'data set (1 process)':<40} {'samples/s wall':>15} {'samples/s CPU':>14} {'x training rate':>16}")
    for mode in (False, True, "mix"):
        ds = DistanceDataset("sim3", "train", calibrate_t60=mode)
        step = max(1, len(ds) // args.samples)
        ds[0]
        _, wall, cpu = _timed(lambda d=ds, s=step: [d[i * s] for i in range(args.samples)])
        name = {False: "faithful", True: "calibrated", "mix": "mix"}[mode]
        print(f"{'Sim3 train, ' + name:<40} {args.samples / wall:>15.1f} {args.samples / cpu:>14.1f} "
              f"{args.samples / wall / TRAINING_RATE:>15.1f}x")


if __name__ == "__main__":
    main()
