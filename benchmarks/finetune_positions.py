"""Room adaptation along a path, tested at the room's other source positions: does what a lap with the
source at one place teaches the neural model carry over to the source standing elsewhere in the same room?

Per simulator (the project's, in either RIR mode, whose reflections are drawn anew for every recording, and
pyroomacoustics' image-source method, ``ism``, one deterministic shoebox room) and per adaptation location L of
the paper's A-D: the demo's scene (its room, circle, SNR and loudspeaker clock) with the source at L is recorded
once (a seed of its own); ``--positions`` pieces of 3 s along the lap, labelled with their distances to the
source (``--labels truth``: its true position; ``toa``: where :func:`mono_ssl.source_fix.locate_source` finds it
from the lap's chirp, as ``--source toa`` does), fine-tune the demo's neural model as ``mono-ssl finetune --audio
REC --poses POSES --source X Y`` does
(``--steps`` at lr 1e-4, ``--layers``, ``--sigma start``). Then at each other location, on the recording that
``benchmarks/demo_locations.py`` makes there (``ism``: the same scene in the image-source room), the start model
and the adapted one each feed the demo's neural-only backends: the ranges' MAE, median predicted/true and share
within 2σ, and the paper's EKF's and iSAM2's final errors, before -> after. Usage::

    python benchmarks/finetune_positions.py [--modes faithful calibrated ism] [--adapt A B C D] [--positions 40]
                                            [--steps 200] [--layers all] [--labels truth] [--workers 2]
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

LOCATIONS = {"A": (2.0, 2.5), "B": (2.5, 2.5), "C": (1.5, 2.5), "D": (2.0, 2.0)}
MODES = ("faithful", "calibrated", "ism")
ADAPT_SEED = 100  # the adaptation lap's seed: the demo's plus this plus the location's code


def _neural_run(plan: dict[str, Any], recording: Any, config: dict[str, Any], truth: tuple[float, float]
                ) -> dict[str, Any]:
    """The demo's neural-only backends on ``config``'s ranges over ``recording``: range errors and final errors."""
    from mono_ssl import scene
    from mono_ssl.pipeline import localize_recording

    neural = [label for label, cfg in plan["frontends"].items() if cfg.get("type") == "neural"][0]
    backends = {name: cfg for name, cfg in plan["backends"].items() if list(plan["routes"].get(name, ())) == [neural]}
    t0 = float(recording.trajectory.times[0])
    result = localize_recording(scene.build_frontends({neural: config}), scene.build_backends(backends),
                                recording.audio, recording.fs, recording.trajectory.times, recording.trajectory.poses,
                                sensor_offset=plan["microphone"]["offset"], start_time=t0,
                                routes={name: plan["routes"][name] for name in backends},
                                every={neural: plan["every"].get(neural, 1)})
    scores = scene.score_traces(result, truth, plan["scoring"]["radius"], start_time=t0)
    r = np.array([m.range for m in result.measurements])
    s = np.array([m.sigma for m in result.measurements])
    d = np.array([np.hypot(*(np.asarray(m.sensor_xy) - np.asarray(truth))) for m in result.measurements])
    return {"mae": float(np.mean(np.abs(r - d))), "ratio": float(np.median(r / d)),
            "within_2sigma": float(np.mean(np.abs(r - d) <= 2 * s)),
            "final": {name: float(sc["final_error_m"]) if sc.get("final_error_m") is not None else float("nan")
                      for name, sc in scores.items()}}


def run_one(job: tuple[str, str, int, int, str, str]) -> dict[str, Any]:
    """Adapt at location ``adapt`` in RIR ``mode`` on ``positions`` pieces (``steps`` Adam steps of ``layers``,
    distances to the source's ``labels`` position); score the other locations."""
    mode, adapt, positions, steps, layers, labels = job
    import torch

    from mono_ssl import scene
    from mono_ssl.config import load_config
    from mono_ssl.datasets.real_rirs import recordings_along_a_path
    from mono_ssl.paths import find_config
    from mono_ssl.training.finetune import FinetuneSettings, finetune, write_finetuned

    torch.set_num_threads(1)
    plan = scene.parse_demo(load_config(find_config("demo")), "configs/demo.yaml")
    neural = {key: value for key, value in [cfg for cfg in plan["frontends"].values()
                                            if cfg.get("type") == "neural"][0].items() if key != "every"}
    start = neural["model"]
    room = dict(plan["room"], calibrate_t60=mode == "calibrated")

    def record(location: str, seed: int) -> Any:
        source = dict(plan["source"], position=LOCATIONS[location])
        if mode != "ism":
            return scene.simulate(room, plan["frame_origin"], source, plan["microphone"], plan["audio"],
                                  plan["trajectory"], seed)
        from mono_ssl.sim.ism import simulate_ism_recording
        from mono_ssl.sim.recording import global_to_room

        x, y = global_to_room(tuple(plan["frame_origin"]), source["position"])
        audio = plan["audio"]
        return simulate_ism_recording(room["dim"], room["rt60"], (float(x), float(y), source["height"]),
                                      plan["trajectory"], mic_offset=plan["microphone"]["offset"],
                                      mic_height=plan["microphone"]["height"],
                                      frame_origin=tuple(plan["frame_origin"]), fs=audio["fs"],
                                      snr_db=audio["snr_db"], seed=seed, source_clock_ppm=audio["source_clock_ppm"])

    began = time.perf_counter()
    lap = record(adapt, plan["seed"] + ADAPT_SEED + ord(adapt))
    t0 = float(lap.trajectory.times[0])
    source = LOCATIONS[adapt]
    if labels == "toa":
        from mono_ssl.source_fix import locate_source

        source = locate_source(lap.audio, lap.fs, lap.trajectory.times, lap.trajectory.poses, start_time=t0,
                               sensor_offset=plan["microphone"]["offset"]).position
    pieces = recordings_along_a_path(lap.audio, lap.fs, lap.trajectory.times, lap.trajectory.poses, source,
                                     positions=positions, seconds=3.0, start_time=t0,
                                     sensor_offset=tuple(plan["microphone"]["offset"]), name=f"lap-{adapt}")
    adapted = finetune(start, pieces, FinetuneSettings(steps=steps, layers=layers, sigma="start"))
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        path = write_finetuned(adapted, Path(tmp) / "adapted.pt")
        for location in LOCATIONS:
            if location == adapt:
                continue
            recording = record(location, plan["seed"] + ord(location))  # as benchmarks/demo_locations.py
            before = _neural_run(plan, recording, dict(neural), LOCATIONS[location])
            own = {key: value for key, value in neural.items() if key != "model"} | {"checkpoint": str(path)}
            after = _neural_run(plan, recording, own, LOCATIONS[location])
            rows.append({"location": location, "before": before, "after": after})
    return {"mode": mode, "adapt": adapt, "start": start,
            "label_error": float(np.hypot(source[0] - LOCATIONS[adapt][0], source[1] - LOCATIONS[adapt][1])),
            "heldout": (adapted.adaptation["heldout_before"]["heldout_mae"],
                        adapted.adaptation["heldout_after"]["heldout_mae"]),
            "rows": rows, "seconds": time.perf_counter() - began}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--modes", nargs="+", default=list(MODES), choices=MODES)
    parser.add_argument("--adapt", nargs="+", default=list(LOCATIONS), choices=list(LOCATIONS))
    parser.add_argument("--positions", type=int, default=40, help="pieces of the lap to adapt on (default 40)")
    parser.add_argument("--steps", type=int, default=200, help="fine-tuning steps (default 200)")
    parser.add_argument("--layers", default="all", choices=("all", "head"), help="layers fine-tuned (default all)")
    parser.add_argument("--labels", default="truth", choices=("truth", "toa"),
                        help="the source position the lap is labelled with (default truth)")
    parser.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1))
    args = parser.parse_args()
    jobs = [(mode, loc, args.positions, args.steps, args.layers, args.labels) for mode in args.modes
            for loc in args.adapt]
    with ProcessPoolExecutor(args.workers) as pool:
        results = list(pool.map(run_one, jobs))
    print(f"# {platform.processor() or platform.machine()}, {os.cpu_count()} cores; start model "
          f"{results[0]['start']}; {args.positions} pieces of 3 s per adaptation lap, {args.steps} steps, "
          f"layers {args.layers}, labels from the {args.labels} source position; "
          f"{sum(r['seconds'] for r in results):.0f} s of work")
    print("\n| mode | adapted at | label source error (mm) | lap held-out MAE (m) | tested at | MAE (m) | "
          "pred/true | within 2σ | EKF final (m) | iSAM2 final (m) |")
    print("|" + "---|" * 10)
    for res in results:
        for row in res["rows"]:
            b, a = row["before"], row["after"]
            print(f"| {res['mode']} | {res['adapt']} | {1e3 * res['label_error']:.1f} | "
                  f"{res['heldout'][0]:.3f} → {res['heldout'][1]:.3f} | "
                  f"{row['location']} | "
                  f"{b['mae']:.3f} → {a['mae']:.3f} | {b['ratio']:.2f} → {a['ratio']:.2f} | "
                  f"{100 * b['within_2sigma']:.0f} → {100 * a['within_2sigma']:.0f} % | "
                  f"{b['final']['ekf']:.3f} → {a['final']['ekf']:.3f} | "
                  f"{b['final']['isam2']:.3f} → {a['final']['isam2']:.3f} |")
    print("\n| mode | tests | MAE mean (m) | MAE median (m) | within 2σ | EKF final median (m) | EKF ≤ 0.5 m | "
          "iSAM2 final median (m) | iSAM2 ≤ 0.5 m |")
    print("|" + "---|" * 9)
    for mode in args.modes:
        rows = [row for res in results if res["mode"] == mode for row in res["rows"]]

        def pair(key: str, fn: Any, rows: list[dict[str, Any]] = rows) -> str:
            return " → ".join(f"{fn([r[when][key] for r in rows]):.3f}" for when in ("before", "after"))

        def final(backend: str, rows: list[dict[str, Any]] = rows) -> tuple[str, str]:
            med = " → ".join(f"{np.median([r[w]['final'][backend] for r in rows]):.3f}" for w in ("before", "after"))
            ok = " → ".join(f"{sum(r[w]['final'][backend] <= 0.5 for r in rows)}/{len(rows)}"
                            for w in ("before", "after"))
            return med, ok

        cover = " → ".join(f"{100 * np.mean([r[w]['within_2sigma'] for r in rows]):.0f}" for w in ("before", "after"))
        ekf, isam2 = final("ekf"), final("isam2")
        print(f"| {mode} | {len(rows)} | {pair('mae', np.mean)} | {pair('mae', np.median)} | {cover} % | "
              f"{ekf[0]} | {ekf[1]} | {isam2[0]} | {isam2[1]} |")


if __name__ == "__main__":
    main()
