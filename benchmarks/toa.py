"""Localisation from the chirp's arrival time: every backend on toa pseudo-ranges, on neural ranges and on
both, over the demo scenario (the paper's room and circle) at Locations A-D, with a drifting loudspeaker
clock, in the project's simulator (both RIR modes) and in pyroomacoustics' image-source method.

Per run and backend: the final error, the time from which the error stays within 0.1 m, the final NEES
(2-D position, 95 % bound 5.99) and the estimated clock drift and height difference. Then per scenario
the summary the acceptance asks for: the best toa-fed backend's and the worst toa-fed backend's final
error over the locations, the median over locations of the time to 0.1 m of toa alone against fused (for
isam2 and for the EKF), and the final NEES. Usage::

    python benchmarks/toa.py [--scenario faithful calibrated ism zero_db] [--locations A B C D]
                             [--snr 10] [--laps 1] [--workers 2] [--csv out/toa.csv] [--neural-scales 3 5 10]
                             [--height-known]

``--neural-scales`` also runs the demo's two fused backends with the neural ranges' sigma scaled by each given
factor instead of the demo's (``fused-ekf-x5``, ...), and prints their median time to 0.1 m per scenario beside
toa alone: how much the neural ranges' weight decides what fusion gains. Those runs are not counted among the
toa-fed backends of the summary. ``--height-known`` gives every toa-fed backend the true source-microphone
height difference (``height_difference``) instead of estimating it: what knowing the loudspeaker's height is
worth.

Backends (labels as in ``configs/demo.yaml``): toa-{ekf,ukf,isam2,batch} take pseudo-ranges only,
fused-{ekf,isam2} take neural ranges and pseudo-ranges, isam2-scale the neural ranges only.
"""

from __future__ import annotations

import argparse
import csv
import os
import platform
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

# Run as a script, this folder comes first on sys.path, and benchmarks/backends.py would shadow the
# ``backends`` package.
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

LOCATIONS = {"A": (2.0, 2.5), "B": (2.5, 2.5), "C": (1.5, 2.5), "D": (2.0, 2.0)}
#: The loudspeaker clock skew (ppm) of each location's run: the acceptance asks for -60..+60.
SKEWS = {"A": 40.0, "B": -60.0, "C": 60.0, "D": -25.0}
SCENARIOS = ("faithful", "calibrated", "ism", "zero_db")
TOA_BACKENDS = ("toa-ekf", "toa-ukf", "toa-isam2", "toa-batch", "fused-ekf", "fused-isam2")
RADIUS = 0.1


def run_one(job: tuple[str, str, float, float, int, tuple[float, ...], bool]) -> list[dict[str, Any]]:
    """One recording of ``scenario`` at ``location``; a row per backend."""
    scenario, location, snr, laps, periods, neural_scales, height_known = job
    import torch

    from mono_ssl import scene as scenes
    from mono_ssl.config import load_config
    from mono_ssl.paths import find_config
    from mono_ssl.pipeline import localize_recording
    from mono_ssl.sim.recording import global_to_room
    from mono_ssl.trajectories import circle

    torch.set_num_threads(1)
    plan = scenes.parse_demo(load_config(find_config("demo")), "configs/demo.yaml")
    source = {"position": LOCATIONS[location], "height": plan["source"]["height"]}
    audio = dict(plan["audio"], snr_db=0.0 if scenario == "zero_db" else snr, source_clock_ppm=SKEWS[location])
    room = dict(plan["room"], calibrate_t60=scenario == "calibrated")
    trajectory = circle(1.0, 0.04, 10.0, laps, (0.0, 0.0, 0.0))
    seed = 1000 + ord(location)
    tic = time.perf_counter()
    if scenario == "ism":
        from mono_ssl.sim.ism import simulate_ism_recording

        x, y = global_to_room(tuple(plan["frame_origin"]), source["position"])
        recording = simulate_ism_recording(room["dim"], room["rt60"], (float(x), float(y), source["height"]),
                                           trajectory, mic_offset=plan["microphone"]["offset"],
                                           mic_height=plan["microphone"]["height"],
                                           frame_origin=tuple(plan["frame_origin"]), fs=audio["fs"],
                                           snr_db=audio["snr_db"], seed=seed,
                                           source_clock_ppm=audio["source_clock_ppm"])
    else:
        recording = scenes.simulate(room, plan["frame_origin"], source, plan["microphone"], audio, trajectory, seed)
    sim_s = time.perf_counter() - tic
    frontend_cfgs = dict(plan["frontends"])
    frontend_cfgs["toa"] = dict(frontend_cfgs["toa"], periods=periods)
    frontends = scenes.build_frontends(frontend_cfgs)
    backend_cfgs = {k: v for k, v in plan["backends"].items() if k in (*TOA_BACKENDS, "isam2-scale")}
    routes = {k: v for k, v in plan["routes"].items() if k in backend_cfgs}
    for factor in neural_scales:
        for name in ("fused-ekf", "fused-isam2"):
            label = f"{name}-x{factor:g}"
            backend_cfgs[label] = plan["backends"][name]
            routes[label] = {**dict(routes[name]), "neural": float(factor)}
    true_dh = source["height"] - plan["microphone"]["height"]
    if height_known:
        backend_cfgs = {k: dict(v, height_difference=abs(true_dh)) if k != "isam2-scale" else v
                        for k, v in backend_cfgs.items()}
    backends = scenes.build_backends(backend_cfgs)
    t0 = float(recording.trajectory.times[0])
    result = localize_recording(frontends, backends, recording.audio, recording.fs, recording.trajectory.times,
                                recording.trajectory.poses, sensor_offset=plan["microphone"]["offset"],
                                start_time=t0, routes=routes, every=plan["every"])
    scores = scenes.score_traces(result, source["position"], RADIUS, start_time=t0)
    rows = []
    for name, s in scores.items():
        clock = s.get("clock") or {}
        rows.append({"scenario": scenario, "location": location, "skew_ppm": SKEWS[location],
                     "snr_db": audio["snr_db"], "periods": periods, "backend": name,
                     "final_error_m": s.get("final_error_m"), "convergence_0.1m_s": s.get("convergence_time_s"),
                     "final_nees": s.get("final_nees"), "updates": s.get("updates"),
                     "update_cost_us": s.get("update_cost_us"),
                     "drift_ppm": clock.get("drift_ppm"), "source_clock_ppm_estimated": clock.get("source_clock_ppm"),
                     "height_difference_m": clock.get("height_difference_m"), "true_height_difference_m": abs(true_dh),
                     "toa_measured": result.reports["toa"].stats.measured,
                     "toa_segments": result.reports["toa"].stats.segments, "simulation_s": sim_s})
    return rows


def _fmt(value: Any, spec: str) -> str:
    return "—" if value is None or (isinstance(value, float) and not np.isfinite(value)) else format(value, spec)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenario", nargs="+", default=list(SCENARIOS), choices=SCENARIOS)
    parser.add_argument("--locations", nargs="+", default=list(LOCATIONS), choices=list(LOCATIONS))
    parser.add_argument("--snr", type=float, default=10.0, help="SNR of every scenario but zero_db, dB")
    parser.add_argument("--laps", type=float, default=1.0)
    parser.add_argument("--periods", type=int, default=None, help="toa averaging (default: the front-end's)")
    parser.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1))
    parser.add_argument("--csv", default=None, help="also write every row here")
    parser.add_argument("--neural-scales", type=float, nargs="*", default=[],
                        help="also run the fused backends with the neural sigma scaled by each of these")
    parser.add_argument("--height-known", action="store_true",
                        help="give the toa-fed backends the true height difference instead of estimating it")
    args = parser.parse_args()
    from frontends.toa import ToaFrontend

    periods = args.periods or ToaFrontend.params["periods"].default
    jobs = [(sc, loc, args.snr, args.laps, periods, tuple(args.neural_scales), args.height_known)
            for sc in args.scenario for loc in args.locations]
    tic = time.perf_counter()
    with ProcessPoolExecutor(args.workers) as pool:
        rows = [row for rows in pool.map(run_one, jobs) for row in rows]
    elapsed = time.perf_counter() - tic
    print(f"# toa benchmark: {len(jobs)} recordings, {args.laps:g} lap(s), toa averaging {periods} periods; "
          f"{'height difference known; ' if args.height_known else ''}{elapsed:.0f} s on {args.workers} "
          f"worker(s), {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs\n")
    print("| scenario | loc | skew (ppm) | backend | final error (m) | within 0.1 m from (s) | final NEES | "
          "drift est. (ppm) | Δh est. (m) |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['scenario']} | {r['location']} | {r['skew_ppm']:+.0f} | {r['backend']} | "
              f"{_fmt(r['final_error_m'], '.4f')} | {_fmt(r['convergence_0.1m_s'], '.1f')} | "
              f"{_fmt(r['final_nees'], '.2f')} | {_fmt(r['source_clock_ppm_estimated'], '+.2f')} | "
              f"{_fmt(r['height_difference_m'], '.3f')} |")
    print("\n| scenario | best toa-fed, worst location (m) | worst toa-fed backend, worst location (m) | "
          "median time to 0.1 m (s): toa-isam2 / fused-isam2 | toa-ekf / fused-ekf | max NEES of toa-fed | "
          "toa-fed runs with NEES <= 5.99 |")
    print("|---|---|---|---|---|---|---|")
    for sc in args.scenario:
        sel = [r for r in rows if r["scenario"] == sc and r["backend"] in TOA_BACKENDS]
        best = max(min(_num(r["final_error_m"]) for r in sel if r["location"] == loc) for loc in args.locations)
        worst = max(_num(r["final_error_m"]) for r in sel)
        conv = {b: np.median([_num(r["convergence_0.1m_s"]) for r in sel if r["backend"] == b])
                for b in ("toa-isam2", "fused-isam2", "toa-ekf", "fused-ekf")}
        nees = [_num(r["final_nees"]) for r in sel]
        print(f"| {sc} | {best:.4f} | {worst:.4f} | {conv['toa-isam2']:.1f} / {conv['fused-isam2']:.1f} | "
              f"{conv['toa-ekf']:.1f} / {conv['fused-ekf']:.1f} | {max(nees):.2f} | "
              f"{sum(n <= 5.99 for n in nees)}/{len(nees)} |")
    if args.neural_scales:
        demo = {name: dict(demo_routes).get("neural") for name, demo_routes in _demo_routes().items()}
        print("\nmedian time to 0.1 m over the locations (s), by the neural ranges' sigma factor "
              f"(the demo's: fused-ekf x{demo['fused-ekf']:g}, fused-isam2 x{demo['fused-isam2']:g}); "
              "in brackets the worst final error (mm):\n")
        labels = [("toa-ekf", "toa-ekf"), ("toa-isam2", "toa-isam2")] + [
            (f"{name} x{f:g}", f"{name}-x{f:g}") for name in ("fused-ekf", "fused-isam2") for f in args.neural_scales]
        print("| backend | " + " | ".join(args.scenario) + " |")
        print("|---|" + "---|" * len(args.scenario))
        for text, label in labels:
            cells = []
            for sc in args.scenario:
                sel = [r for r in rows if r["scenario"] == sc and r["backend"] == label]
                cells.append(f"{np.median([_num(r['convergence_0.1m_s']) for r in sel]):.1f} "
                             f"({1e3 * max(_num(r['final_error_m']) for r in sel):.1f})")
            print(f"| {text} | " + " | ".join(cells) + " |")
    if args.csv:
        Path(args.csv).parent.mkdir(parents=True, exist_ok=True)
        with open(args.csv, "w", newline="") as fh:
            writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
            writer.writeheader()
            writer.writerows(rows)


def _demo_routes() -> dict[str, Any]:
    """The routes of the demo's fused backends (front-end label -> sigma factor)."""
    from mono_ssl import scene as scenes
    from mono_ssl.config import load_config
    from mono_ssl.paths import find_config

    plan = scenes.parse_demo(load_config(find_config("demo")), "configs/demo.yaml")
    return {name: plan["routes"][name] for name in ("fused-ekf", "fused-isam2")}


def _num(value: Any) -> float:
    return float("inf") if value is None else float(value)


if __name__ == "__main__":
    main()
