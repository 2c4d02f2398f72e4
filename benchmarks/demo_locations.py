"""The neural front-end's models on the demo scene: every neural-fed backend of ``configs/demo.yaml`` at the
paper's Locations A-D, in both RIR modes of the project's simulator, one model after another.

Per model, RIR mode and location: the front-end's range MAE over the lap and each backend's final error; then
per model the mean final error per backend. The recordings are the demo's (its SNR and loudspeaker clock),
seeded per location. Usage::

    python benchmarks/demo_locations.py [--models shipped paper-room ensemble CKPT.pt] [--modes faithful calibrated]
                                        [--locations A B C D] [--every K] [--workers 2]
"""

from __future__ import annotations

import argparse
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
MODES = ("faithful", "calibrated")
#: ``--models`` name of the ``ensemble`` front-end with its default members (the shipped and paper-room models).
ENSEMBLE = "ensemble"


def run_one(job: tuple[str, str, str, int | None]) -> dict[str, Any]:
    """One recording at ``location`` in RIR ``mode``, localised from ``model``'s ranges (on every ``every``-th
    segment; None: the demo's) by every backend of the demo config that takes only neural ranges."""
    model, mode, location, every = job
    import torch

    from mono_ssl import scene
    from mono_ssl.config import load_config
    from mono_ssl.paths import find_config
    from mono_ssl.pipeline import localize_recording

    torch.set_num_threads(1)
    plan = scene.parse_demo(load_config(find_config("demo")), "configs/demo.yaml")
    neural = [label for label, cfg in plan["frontends"].items() if cfg.get("type") in ("neural", "ensemble")][0]
    backends = {name: cfg for name, cfg in plan["backends"].items() if list(plan["routes"].get(name, ())) == [neural]}
    source = dict(plan["source"], position=LOCATIONS[location])
    room = dict(plan["room"], calibrate_t60=mode == "calibrated")
    recording = scene.simulate(room, plan["frame_origin"], source, plan["microphone"], plan["audio"],
                               plan["trajectory"], plan["seed"] + ord(location))
    if model == ENSEMBLE:  # the ensemble front-end with its default members
        config: dict[str, Any] = {"type": "ensemble"}
    else:  # a checkpoint file, or a shipped model's name
        config = {"type": "neural", "checkpoint" if model.endswith(".pt") else "model": model}
    frontend = scene.build_frontends({neural: config})
    t0 = float(recording.trajectory.times[0])
    result = localize_recording(frontend, scene.build_backends(backends), recording.audio, recording.fs,
                                recording.trajectory.times, recording.trajectory.poses,
                                sensor_offset=plan["microphone"]["offset"], start_time=t0,
                                routes={name: plan["routes"][name] for name in backends},
                                every={neural: every or plan["every"].get(neural, 1)})
    scores = scene.score_traces(result, source["position"], plan["scoring"]["radius"], start_time=t0)
    truth = np.asarray(source["position"])
    ranges = np.array([m.range for m in result.measurements])
    true = np.array([np.hypot(*(np.asarray(m.sensor_xy) - truth)) for m in result.measurements])
    return {"model": model, "mode": mode, "location": location, "range_mae_m": float(np.mean(np.abs(ranges - true))),
            "final_error_m": {name: s.get("final_error_m") for name, s in scores.items()}}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--models", nargs="+", default=["shipped", "paper-room"],
                        help="shipped model names, checkpoint files (.pt), or 'ensemble' (the ensemble front-end "
                             "of the shipped and paper-room models)")
    parser.add_argument("--modes", nargs="+", default=list(MODES), choices=MODES)
    parser.add_argument("--locations", nargs="+", default=list(LOCATIONS), choices=list(LOCATIONS))
    parser.add_argument("--every", type=int, default=None,
                        help="the neural front-end on every k-th segment (default: configs/demo.yaml's)")
    parser.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1))
    args = parser.parse_args()
    if args.every is not None and args.every < 1:
        parser.error(f"--every must be >= 1, got {args.every}")
    jobs = [(m, mode, loc, args.every) for m in args.models for mode in args.modes for loc in args.locations]
    tic = time.perf_counter()
    with ProcessPoolExecutor(args.workers) as pool:
        rows = list(pool.map(run_one, jobs))
    machine = platform.processor() or platform.machine()
    print(f"# demo scene at Locations {', '.join(args.locations)}: {len(jobs)} recordings in "
          f"{time.perf_counter() - tic:.0f} s on {args.workers} worker(s), {machine}\n")
    names = list(rows[0]["final_error_m"])
    print("| model | RIR mode | location | range MAE (m) | " + " | ".join(names) + " |")
    print("|---|---|---|---|" + "---|" * len(names))
    for r in rows:
        cells = ["—" if r["final_error_m"][n] is None else f"{r['final_error_m'][n]:.3f}" for n in names]
        print(f"| {r['model']} | {r['mode']} | {r['location']} | {r['range_mae_m']:.2f} | " + " | ".join(cells) + " |")
    print("\n| model | RIR mode | mean range MAE (m) | " + " | ".join(f"{n} mean (max)" for n in names) + " |")
    print("|---|---|---|" + "---|" * len(names))
    for model in args.models:
        for mode in args.modes:
            sel = [r for r in rows if r["model"] == model and r["mode"] == mode]
            cells = []
            for n in names:
                errs = [r["final_error_m"][n] for r in sel if r["final_error_m"][n] is not None]
                cells.append(f"{np.mean(errs):.2f} ({np.max(errs):.2f})" if errs else "—")
            mae = np.mean([r["range_mae_m"] for r in sel])
            print(f"| {model} | {mode} | {mae:.2f} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
