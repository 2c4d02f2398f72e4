"""Real-time factor of the whole online loop (front-end + backend per hop), per backend.

RTF = compute time / audio time, through :class:`mono_ssl.OnlineLocalizer` fed 0.1 s audio chunks and
10 Hz poses as a robot would. Goal: <= 0.02 on one core (2 ms of compute per 100 ms hop). The audio is
a chirp train (timing does not depend on the content); by default one lap of the paper's circle
(157 s, 1,570 hops). A backend whose update re-solves every measurement so far (``batch``) costs more the
longer the run: its figure is the mean over the run. Usage::

    python benchmarks/pipeline.py [--frontend neural oracle] [--seconds 157] [--window 0.2] [--threads 1]
                                  [--checkpoint PATH]
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

# Run as a script, this folder comes first on sys.path, and benchmarks/backends.py would shadow the
# ``backends`` package.
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

BACKENDS = ("ekf", "ukf", "isam2", "batch")


def chirp_train(seconds: float, fs: int = 16000, period: float = 0.1) -> np.ndarray:
    """A 0-8 kHz linear chirp repeated every ``period`` s, RMS about -23 dBFS."""
    t = np.arange(int(round(period * fs))) / fs
    one = np.sin(np.pi * (fs / 2) / period * t**2)
    reps = int(np.ceil(seconds / period))
    return 0.1 * np.tile(one, reps)[: int(round(seconds * fs))]


def run_once(frontend_cfg: dict, backend: str, seconds: float, window: float) -> dict:
    from mono_ssl import OnlineLocalizer, build_backend, build_frontend
    from mono_ssl.trajectories import circle

    traj = circle(laps=min(1.0, seconds * 0.04 / (2 * np.pi)))
    audio = chirp_train(traj.duration)
    loc = OnlineLocalizer(build_frontend(frontend_cfg), build_backend({"type": backend}), window=window, hop=0.1)
    tic = time.perf_counter()
    loc.run(audio, traj.times, traj.poses)
    wall = time.perf_counter() - tic
    n = loc.stats.measured
    return {"audio_s": len(audio) / 16000, "wall_s": wall, "hops": n,
            "frontend_ms": 1e3 * loc.stats.frontend_seconds / max(n, 1),
            "backend_us": 1e6 * loc.backend_seconds / max(n, 1),
            "overhead_us": 1e6 * (wall - loc.stats.frontend_seconds - loc.backend_seconds) / max(n, 1),
            "rtf": wall / (len(audio) / 16000)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--frontend", nargs="+", default=["neural", "oracle"], choices=["neural", "oracle"])
    parser.add_argument("--backends", nargs="+", default=list(BACKENDS))
    parser.add_argument("--seconds", type=float, default=157.1, help="audio length, s (default: one lap)")
    parser.add_argument("--window", type=float, default=0.2, help="segment length, s")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (default 1: one core)")
    parser.add_argument("--checkpoint", default=None, help="neural front-end checkpoint (default: the shipped model)")
    args = parser.parse_args()

    import torch

    torch.set_num_threads(args.threads)
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, torch threads "
          f"{torch.get_num_threads()}; window {args.window} s, hop 0.1 s, {args.seconds:.0f} s of audio")
    head = (f"{'front-end':<10} {'backend':<8} {'hops':>5} {'front-end ms/hop':>17} {'backend us/upd':>15} "
            f"{'loop us/hop':>12} {'RTF':>8} {'goal 0.02':>10}")
    print(head)
    print("-" * len(head))
    for fe in args.frontend:
        cfg = {"type": "oracle", "source": [2.0, 2.5], "seed": 0} if fe == "oracle" else {"type": "neural"}
        if fe == "neural" and args.checkpoint:
            cfg["checkpoint"] = args.checkpoint
        for backend in args.backends:
            try:
                r = run_once(cfg, backend, args.seconds, args.window)
            except Exception as exc:  # a front-end not shipped yet, for example: report and go on
                print(f"{fe:<10} {backend:<8} unavailable: {type(exc).__name__}: {exc}")
                break
            verdict = "ok" if r["rtf"] <= 0.02 else "over"
            print(f"{fe:<10} {backend:<8} {r['hops']:>5} {r['frontend_ms']:>17.3f} {r['backend_us']:>15.1f} "
                  f"{r['overhead_us']:>12.1f} {r['rtf']:>8.4f} {verdict:>10}")


if __name__ == "__main__":
    main()
