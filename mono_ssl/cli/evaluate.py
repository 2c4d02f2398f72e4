"""``mono-ssl evaluate``: distance-estimation metrics of a trained front-end on a simulated split."""

from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--checkpoint", required=True, help="a checkpoint written by mono-ssl train")
    parser.add_argument("--dataset", required=True, help="data set name (sim1..sim4, or synthetic)")
    parser.add_argument("--split", default="test", choices=("train", "val", "test"), help="split (default test)")
    parser.add_argument("--limit", type=int, default=None, help="evaluate only the first N segments")
    parser.add_argument("--calibrate-t60", default="config", choices=("config", "false", "true", "mix"),
                        help="RIR mode of the evaluation data (default: the training config's)")
    parser.add_argument("--out", default=None, help="directory for metrics.json and error_distribution.png")
    parser.add_argument("--device", default="cpu", help="cpu, cuda or auto")
    parser.add_argument("--num-workers", type=int, default=0, help="DataLoader workers (default 0)")


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from mono_ssl.errors import UserError
    from mono_ssl.evaluation import SigmaCalibration, distance_metrics, format_metrics, plot_error_distribution
    from mono_ssl.training import (
        evaluate_network,
        network_from_checkpoint,
        read_checkpoint,
        resolve_device,
        write_json,
    )

    if args.limit is not None and args.limit <= 0:
        raise UserError(f"--limit must be > 0, got {args.limit}")
    if args.num_workers < 0:
        raise UserError(f"--num-workers must be >= 0, got {args.num_workers}")
    device = resolve_device(args.device)
    ckpt = read_checkpoint(args.checkpoint)
    cfg = dict(ckpt.get("train_config") or {})
    model = network_from_checkpoint(ckpt).to(device)
    mode = {"config": "config", "false": False, "true": True, "mix": "mix"}[args.calibrate_t60]
    pred, truth = evaluate_network(model, cfg, args.dataset, args.split, args.limit, device, args.num_workers, mode)
    if pred.size == 0:
        raise UserError(f"split {args.split!r} of {args.dataset!r} has no segments")
    calib = ckpt.get("sigma_calibration")
    sigma = SigmaCalibration.from_dict(calib).sigma(pred) if calib else None
    metrics = distance_metrics(pred, truth, sigma)
    title = f"{Path(args.checkpoint).name} on {args.dataset} {args.split}"
    print(format_metrics(metrics, title))
    if sigma is None:
        print("(the checkpoint has no sigma calibration: no coverage figures)")
    if args.out:
        out = Path(args.out)
        write_json(out / "metrics.json", {"checkpoint": str(args.checkpoint), "dataset": args.dataset,
                                          "split": args.split, "limit": args.limit, **metrics.summary()})
        png = plot_error_distribution(metrics, out / "error_distribution.png", f"{args.dataset} {args.split}")
        print(f"wrote {out / 'metrics.json'} and {png}")
    return 0
