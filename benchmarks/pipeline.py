"""Real-time factor of the whole online loop (front-end + backend per hop), per backend.

RTF = compute time / audio time, through :class:`mono_ssl.OnlineLocalizer` fed 0.1 s audio chunks and
10 Hz poses as a robot would. Goal: <= 0.02 on one core (2 ms of compute per 100 ms hop). The audio is
the demo's simulated recording (the paper's room, Location A; the front-end's cost does not depend on
the content, the backends' does), by default one lap of the paper's circle (157 s, 1,570 hops); the
simulation itself is not timed. A backend whose update re-solves every measurement so far (``batch``)
costs more the longer the run: its figure is the mean over the run. ``--fused`` also times the demo's two
front-ends (neural and toa, each on the segments ``configs/demo.yaml`` gives it: ``every``) feeding one backend
that takes both, for each backend; ``--loop`` the default demo's whole loop (every front-end and backend of
``configs/demo.yaml`` on one stream). Usage::

    python benchmarks/pipeline.py [--frontend neural toa oracle] [--fused] [--loop] [--seconds 157] [--window 0.2]
                                  [--threads 1]
                                  [--checkpoint PATH] [--audio demo|chirp] [--runner auto|onnxruntime|torchscript]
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


def demo_plan() -> dict:
    """The parsed ``configs/demo.yaml`` (scene, front-ends, backends and their routes)."""
    from mono_ssl import scene as scenes
    from mono_ssl.config import load_config
    from mono_ssl.paths import find_config

    return scenes.parse_demo(load_config(find_config("demo")), "configs/demo.yaml")


def scene(kind: str, seconds: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, float, tuple[float, float]]:
    """(audio, pose times, poses, start time, source) of the benchmark run.

    ``demo``: the demo's simulated recording (configs/demo.yaml: the paper's room, Location A, the
    circle), cut to ``seconds``, so the backends see the ranges the shipped model really gives;
    ``chirp``: the dry chirp train with no room (every range comes out alike: a worst case for batch
    estimators, whose fit never settles).
    """
    from mono_ssl.trajectories import circle

    if kind == "chirp":
        traj = circle(laps=min(1.0, seconds * 0.04 / (2 * np.pi)))
        return chirp_train(traj.duration), traj.times, traj.poses, 0.0, (2.0, 2.5)
    from mono_ssl import scene as scenes

    plan = demo_plan()
    rec = scenes.simulate(plan["room"], plan["frame_origin"], plan["source"], plan["microphone"], plan["audio"],
                        plan["trajectory"], plan["seed"])
    n = min(len(rec.audio), int(round(seconds * rec.fs)))
    t0 = float(rec.trajectory.times[0])
    return rec.audio[:n], rec.trajectory.times, rec.trajectory.poses, t0, tuple(plan["source"]["position"])


def run_once(frontend_cfg: dict, backend: str, window: float, data: tuple) -> dict:
    from mono_ssl import OnlineLocalizer, build_backend, build_frontend
    from mono_ssl.scene import frontend_runner

    audio, times, poses, t0, _ = data
    frontend = build_frontend(frontend_cfg)
    loc = OnlineLocalizer(frontend, build_backend({"type": backend}), window=window, hop=0.1)
    tic = time.perf_counter()
    loc.run(audio, times, poses, start_time=t0)
    wall = time.perf_counter() - tic
    n = loc.stats.measured
    return {"audio_s": len(audio) / 16000, "wall_s": wall, "hops": n,
            "frontend_ms": 1e3 * loc.stats.frontend_seconds / max(n, 1),
            "backend_us": 1e6 * loc.backend_seconds / max(n, 1),
            "overhead_us": 1e6 * (wall - loc.stats.frontend_seconds - loc.backend_seconds) / max(n, 1),
            "rtf": wall / (len(audio) / 16000),
            "runner": frontend_runner(frontend) or ""}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--frontend", nargs="+", default=["neural", "toa", "oracle"],
                        choices=["neural", "toa", "oracle"])
    parser.add_argument("--loop", action="store_true",
                        help="also time the demo's whole loop: every front-end and backend of configs/demo.yaml "
                             "on the same stream (the RTF of the default demo)")
    parser.add_argument("--fused", action="store_true",
                        help="also time both front-ends (the demo's neural and toa) feeding one backend, for each "
                             "backend: fused as the demo's fused-ekf and fused-isam2 are")
    parser.add_argument("--backends", nargs="+", default=list(BACKENDS))
    parser.add_argument("--seconds", type=float, default=157.1, help="audio length, s (default: one lap)")
    parser.add_argument("--window", type=float, default=0.2, help="segment length, s")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (default 1: one core)")
    parser.add_argument("--checkpoint", default=None, help="neural front-end checkpoint (default: the shipped model)")
    parser.add_argument("--runner", choices=("auto", "onnxruntime", "torchscript", "folded", "eager"), default="auto",
                        help="the neural front-end's small-batch runner (its 'runner' key; default auto: onnxruntime "
                             "on the CPU)")
    parser.add_argument("--audio", choices=("demo", "chirp"), default="demo",
                        help="demo: the demo's simulated recording (default); chirp: a dry chirp train")
    args = parser.parse_args()

    import torch

    torch.set_num_threads(args.threads)
    data = scene(args.audio, args.seconds)
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, torch threads "
          f"{torch.get_num_threads()}; window {args.window} s, hop 0.1 s, {len(data[0]) / 16000:.0f} s of "
          f"{args.audio} audio")
    head = (f"{'front-end':<10} {'backend':<8} {'hops':>5} {'front-end ms/hop':>17} {'backend us/upd':>15} "
            f"{'loop us/hop':>12} {'RTF':>8} {'goal 0.02':>10}  runner")
    print(head)
    print("-" * len(head))
    for fe in args.frontend:
        cfg = {"type": "oracle", "source": list(data[4]), "seed": 0} if fe == "oracle" else {"type": fe}
        if fe == "neural" and args.checkpoint:
            cfg["checkpoint"] = args.checkpoint
        if fe == "neural":
            cfg["runner"] = args.runner
        for backend in args.backends:
            try:
                r = run_once(cfg, backend, args.window, data)
            except Exception as exc:  # a front-end not shipped yet, for example: report and go on
                print(f"{fe:<10} {backend:<8} unavailable: {type(exc).__name__}: {exc}")
                break
            verdict = "ok" if r["rtf"] <= 0.02 else "over"
            print(f"{fe:<10} {backend:<8} {r['hops']:>5} {r['frontend_ms']:>17.3f} {r['backend_us']:>15.1f} "
                  f"{r['overhead_us']:>12.1f} {r['rtf']:>8.4f} {verdict:>10}  {r['runner']}".rstrip())
    if args.fused:
        fused_loops(data, args.backends)
    if args.loop:
        whole_loop(data)


def fused_loops(data: tuple, backends: list[str]) -> None:
    """Both of the demo's front-ends on one stream feeding one backend that takes both, for each backend: the
    demo's own fused configuration where it has one for that type (``fused-ekf``, ``fused-isam2``), else the
    type's defaults with the neural sigma scaled as the demo's fused backends scale it."""
    from mono_ssl import scene as scenes
    from mono_ssl.pipeline import localize_recording

    audio, times, poses, t0, _ = data
    seconds = len(audio) / 16000
    plan = demo_plan()
    demo_fused = {cfg["type"]: (name, cfg) for name, cfg in plan["backends"].items() if "fused" in name}
    default_route = plan["routes"][next(iter(demo_fused.values()))[0]]
    print(f"\nboth front-ends ({', '.join(plan['frontends'])}) feeding one backend ({seconds:.0f} s):")
    head = (f"{'backend':<8} {'config':<12} {'neural ms/seg':>14} {'toa ms/seg':>11} {'backend us/hop':>15} "
            f"{'RTF':>8} {'goal 0.02':>10}")
    print(head)
    print("-" * len(head))
    for backend in backends:
        name, cfg = demo_fused.get(backend, (f"fused-{backend}", {"type": backend}))
        frontends = scenes.build_frontends(plan["frontends"])
        built = scenes.build_backends({name: cfg})
        tic = time.perf_counter()
        result = localize_recording(frontends, built, audio, 16000, times, poses, start_time=t0,
                                    routes={name: plan["routes"].get(name, default_route)}, every=plan["every"])
        wall = time.perf_counter() - tic
        per = {label: 1e3 * r.stats.frontend_seconds / max(r.stats.segments, 1) for label, r in result.reports.items()}
        trace = result.traces[name]
        hops = max(result.hops, 1)
        rtf = wall / seconds
        print(f"{backend:<8} {name:<12} {per.get('neural', float('nan')):>14.3f} {per.get('toa', float('nan')):>11.3f} "
              f"{1e6 * float(np.sum(trace.update_seconds)) / hops:>15.1f} {rtf:>8.4f} "
              f"{'ok' if rtf <= 0.02 else 'over':>10}", flush=True)


def whole_loop(data: tuple) -> None:
    """The default demo's loop: its front-ends and routed backends on one stream, in 0.1 s chunks."""
    from mono_ssl import scene as scenes
    from mono_ssl.pipeline import localize_recording

    audio, times, poses, t0, _ = data
    plan = demo_plan()
    frontends = scenes.build_frontends(plan["frontends"])
    backends = scenes.build_backends(plan["backends"])
    tic = time.perf_counter()
    result = localize_recording(frontends, backends, audio, 16000, times, poses, start_time=t0,
                                routes=plan["routes"], every=plan["every"])
    wall = time.perf_counter() - tic
    seconds = len(audio) / 16000
    print(f"\nthe demo's whole loop ({len(frontends)} front-ends, {len(backends)} backends, {seconds:.0f} s): "
          f"RTF {wall / seconds:.4f} (goal 0.02: {'ok' if wall / seconds <= 0.02 else 'over'})")
    for label, report in result.reports.items():
        s = report.stats
        print(f"  front-end {label:<8} {1e3 * s.frontend_seconds / max(s.segments, 1):8.3f} ms/segment")
    for name, trace in result.traces.items():
        print(f"  backend {name:<12} {1e6 * float(np.mean(trace.update_seconds)):8.1f} us/update "
              f"({len(trace.update_seconds)} updates)")


if __name__ == "__main__":
    main()
