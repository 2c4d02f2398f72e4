"""``mono-ssl train``: train a neural range front-end from a training config (paper Section III-B).

Run it under ``torchrun --nproc_per_node N -m mono_ssl train ...`` for DistributedDataParallel training.
"""

from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", required=True,
                        help="training config: a YAML path or a shipped name (paper, cpu, shipped, tiny)")
    parser.add_argument("--out", default=None, help="run directory for checkpoints (default: runs/<config name>)")
    parser.add_argument("--resume", action="store_true",
                        help="continue from OUT/last.pt, at the batch where it stopped (also one copied from "
                             "another machine)")
    parser.add_argument("--device", default="auto", help="cpu, cuda, cuda:N or auto (default)")
    parser.add_argument("--epochs", type=int, default=None, help="total epochs (overrides the config)")
    parser.add_argument("--steps", type=int, default=None,
                        help="stop after this many optimiser steps in all (also when resuming), last.pt written")
    parser.add_argument("--minutes", type=float, default=None,
                        help="stop this run after this many minutes, at a batch, last.pt written (resume goes on)")
    parser.add_argument("--no-finalize", action="store_true",
                        help="skip the sigma calibration and test metrics after training")
    parser.add_argument("--ship", default=None, metavar="PATH",
                        help="afterwards, write the best model to PATH (.pt, weights only) and PATH's .json")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    import os
    from pathlib import Path

    from mono_ssl.paths import find_config, prepare_output_dir
    from mono_ssl.training import load_train_config, ship_model, train

    path = find_config(args.config, "train")
    cfg = load_train_config(path)
    out = prepare_output_dir(args.out if args.out else Path("runs") / path.stem)
    result = train(cfg, out, resume=args.resume, device=args.device, epochs=args.epochs, steps=args.steps,
                   minutes=args.minutes, progress=not args.quiet, finalize_after=not args.no_finalize)
    if int(os.environ.get("RANK", "0")) != 0:  # under torchrun only the first process reports and ships
        return 0
    if result.history:
        best = min(result.history, key=lambda h: h.get("target_mae", h["val_mae"]))  # as best.pt was chosen
        to_teachers = f" ({best['target_mae']:.4f} m to the teachers)" if "target_mae" in best else ""
        print(f"best validation MAE {best['val_mae']:.4f} m{to_teachers} at epoch {best['epoch']}; checkpoints "
              f"in {out}")
    if args.ship:
        pt, js = ship_model(result.best, args.ship)
        print(f"shipped {pt} and {js}")
    return 0
