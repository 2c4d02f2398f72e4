"""``mono-ssl compare-frontends``: train the Filter-Attention network and SeldNet with one recipe and budget,
then print the paper's Table II comparison (test MAE, parameters, MACs, latency)."""

from __future__ import annotations

import argparse

MODELS = ("filter_attention", "seldnet")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", required=True, help="training config (YAML path or shipped name)")
    parser.add_argument("--out", default=None, help="run directory (default: runs/compare-<config name>)")
    parser.add_argument("--device", default="auto", help="cpu, cuda or auto")
    parser.add_argument("--epochs", type=int, default=None, help="total epochs for both (overrides the config)")
    parser.add_argument("--resume", action="store_true", help="continue both runs from their last.pt")
    parser.add_argument("--quiet", action="store_true", help="no progress bars")


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from mono_ssl.paths import find_config, prepare_output_dir
    from mono_ssl.training import (
        load_train_config,
        network_cost,
        network_from_checkpoint,
        read_checkpoint,
        train,
        write_json,
    )

    path = find_config(args.config, "train")
    base = load_train_config(path)
    out = prepare_output_dir(args.out if args.out else Path("runs") / f"compare-{path.stem}")
    rows = []
    for name in MODELS:
        cfg = dict(base, model=name, model_args=base["model_args"] if name == base["model"] else {})
        result = train(cfg, out / name, resume=args.resume, device=args.device, epochs=args.epochs,
                       progress=not args.quiet)
        ckpt = read_checkpoint(result.best)
        test = (ckpt.get("metrics") or {}).get("test", {}).get(cfg["dataset"], {})
        cost = network_cost(network_from_checkpoint(ckpt), cfg["segment_seconds"])
        rows.append({"model": name, "test_mae": test.get("mae"), "test_samples": test.get("n"),
                     "epochs": len(result.history), "parameters": cost.parameters, "macs": cost.macs,
                     "latency_ms": cost.latency_ms})
    print(f"Table II comparison on {base['dataset']} (same recipe: {path.name}; paper: Proposed 0.179 m, 43k, "
          f"17.4M; SeldNet 0.134 m, 649k, 93.6M)")
    print(f"{'model':<18} {'test MAE (m)':>12} {'params':>10} {'MACs':>10} {'latency (ms)':>13} {'epochs':>7}")
    for r in rows:
        mae = f"{r['test_mae']:.3f}" if r["test_mae"] is not None else "n/a"
        print(f"{r['model']:<18} {mae:>12} {r['parameters']:>10,} {r['macs'] / 1e6:>9.1f}M "
              f"{r['latency_ms']:>13.2f} {r['epochs']:>7}")
    write_json(out / "comparison.json", {"config": str(path), "rows": rows})
    return 0
