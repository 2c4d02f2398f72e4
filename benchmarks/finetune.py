"""Room adaptation on simulated rooms that no training set holds: MAE before and after fine-tuning on 5 positions.

Rooms are drawn as the data-set specs ``configs/sim/sim4.yaml`` (the shipped model's kind of room) and
``configs/sim/wide.yaml`` (offices to halls) draw theirs, with seeds of their own (``--seed``), so that neither
Sim4's nor Wide's rooms are among them. In each room one microphone stands at a random place (the spec's wall
margin and height); ``--adapt`` sources (default 5) and ``--test`` other sources are placed as the spec places
them (:func:`mono_ssl.sim.datasets.place_source`), labelled with the horizontal distance. Each position's RIR
is FRAM-RIR's published mode (:func:`mono_ssl.sim.simulate_rir`), heard through the periodic chirp
(:func:`mono_ssl.datasets.real_rirs.play`, 30 dB white noise): the adaptation positions give ``--seconds`` s
recordings for :func:`mono_ssl.training.finetune.finetune`; the test positions are measured with
:func:`mono_ssl.datasets.real_rirs.predict_rirs` (``--segments`` random 0.2 s windows each) before and after,
with each layer choice (``--layers``). The table gives per room the test MAE, and the fraction of test errors
within 2 stated sigmas, before and after.

    python benchmarks/finetune.py [--rooms 2] [--steps 150] [--layers all head] [--sigma cv] [--model shipped]
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
import time
from pathlib import Path

import numpy as np

from mono_ssl.datasets.real_rirs import KnownDistanceRecording, MeasuredRir, play, predict_rirs
from mono_ssl.registry import build_frontend
from mono_ssl.sim import simulate_rir
from mono_ssl.sim.datasets import load_dataset_spec, place_source
from mono_ssl.training.finetune import FinetuneSettings, finetune, write_finetuned

SNR_DB = 30.0


def draw_room(spec_name: str, seed: int, index: int, n_adapt: int, n_test: int
              ) -> tuple[str, list[MeasuredRir], list[MeasuredRir]]:
    """A room of ``spec_name``'s kind under ``seed``: its label, adaptation RIRs and test RIRs."""
    spec = dataclasses.replace(load_dataset_spec(spec_name), seed=seed)
    dims, rt60 = spec.room(index)
    rng = np.random.default_rng([seed, index, 7])
    m = spec.mic_wall_margin
    height = rng.uniform(*spec.mic_height) if isinstance(spec.mic_height, tuple) else spec.mic_height
    mic = np.array([rng.uniform(m, dims[0] - m), rng.uniform(m, dims[1] - m), height])
    label = f"{spec_name}-{seed}-{index} ({dims[0]:.1f}x{dims[1]:.1f}x{dims[2]:.1f} m, T60 {rt60:.2f} s)"
    rirs = []
    for k in range(n_adapt + n_test):
        src = place_source(rng, spec, dims, mic)
        rir = simulate_rir(dims, rt60, src, mic[None], seed=[seed, index, k])[0]
        rirs.append(MeasuredRir(f"p{k}", float(np.hypot(*(src[:2] - mic[:2]))), label, rir))
    return label, rirs[:n_adapt], rirs[n_adapt:]


def measure(config: dict, test: list[MeasuredRir], segments: int) -> tuple[float, float]:
    """Test MAE (m) and the fraction of errors within 2 sigma of the front-end ``config``."""
    result = predict_rirs(build_frontend(config), test, segments=segments, snr_db=SNR_DB, seed=99)
    err = np.abs(result.pred - result.truth)
    return float(err.mean()), float(np.mean(err <= 2 * result.sigma))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", default="shipped", help="start model: a shipped name or a checkpoint path")
    parser.add_argument("--specs", nargs="+", default=["sim4", "wide"], help="room kinds (configs/sim names)")
    parser.add_argument("--rooms", type=int, default=2, help="rooms per kind")
    parser.add_argument("--seed", type=int, default=7100, help="room seed (Sim4's is 1003, Wide's 2001)")
    parser.add_argument("--adapt", type=int, default=5, help="adaptation positions per room")
    parser.add_argument("--test", type=int, default=8, help="test positions per room")
    parser.add_argument("--seconds", type=float, default=3.0, help="length of each adaptation recording, s")
    parser.add_argument("--segments", type=int, default=10, help="test windows per test position")
    parser.add_argument("--steps", type=int, default=150, help="fine-tuning steps")
    parser.add_argument("--lr", type=float, default=None, help="learning rate (default: the settings' for all "
                                                               "layers, 10x that for the head only)")
    parser.add_argument("--layers", nargs="+", default=["all", "head"], choices=("all", "head"))
    parser.add_argument("--sigma", default="cv", choices=("cv", "heldout"), help="sigma calibration residuals")
    args = parser.parse_args()

    import torch

    torch.set_num_threads(1)
    start = {"type": "neural", "model": args.model} if not Path(args.model).is_file() else \
        {"type": "neural", "checkpoint": args.model}
    rows = []
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        for spec_name in args.specs:
            for index in range(args.rooms):
                label, adapt, test = draw_room(spec_name, args.seed, index, args.adapt, args.test)
                recordings = [KnownDistanceRecording(r.file, r.distance, play(r.rir, args.seconds, SNR_DB, k))
                              for k, r in enumerate(adapt)]
                row = {"room": label, "adapt_m": [round(r.distance, 2) for r in adapt],
                       "before": measure(start, test, args.segments)}
                for layers in args.layers:
                    lr = args.lr or FinetuneSettings.lr * (10 if layers == "head" else 1)
                    settings = FinetuneSettings(steps=args.steps, lr=lr, layers=layers, seed=index, sigma=args.sigma)
                    result = finetune(args.model, recordings, settings)
                    path = write_finetuned(result, Path(tmp) / f"{spec_name}-{index}-{layers}.pt")
                    row[layers] = measure({"type": "neural", "checkpoint": str(path)}, test, args.segments)
                    row[f"{layers}_best_step"] = result.adaptation["best_step"]
                rows.append(row)
                print(_format_row(row, args.layers), flush=True)
    print()
    print(f"start model {args.model}; {args.adapt} adaptation positions ({args.seconds:g} s each) and {args.test} "
          f"test positions ({args.segments} windows each) per room; {args.steps} steps; sigma {args.sigma}; "
          f"{time.perf_counter() - t0:.0f} s in all")
    header = "| room | adaptation distances (m) | MAE before (m) | " + " | ".join(
        f"MAE after, {layers} (m)" for layers in args.layers) + " |"
    print(header)
    print("|" + "---|" * (3 + len(args.layers)))
    for row in rows:
        print(_format_row(row, args.layers))
    means = [np.mean([row[k][0] for row in rows]) for k in ["before", *args.layers]]
    cover = [np.mean([row[k][1] for row in rows]) for k in ["before", *args.layers]]
    print("| mean | | " + " | ".join(f"{m:.3f} ({100 * c:.0f} % in 2σ)" for m, c in zip(means, cover)) + " |")


def _format_row(row: dict, layers: list[str]) -> str:
    cells = [f"{row[k][0]:.3f} ({100 * row[k][1]:.0f} % in 2σ)" for k in ["before", *layers]]
    best = ", ".join(f"{k} best step {row[f'{k}_best_step']}" for k in layers)
    return f"| {row['room']} | {', '.join(map(str, row['adapt_m']))} | " + " | ".join(cells) + f" |  <!-- {best} -->"


if __name__ == "__main__":
    main()
